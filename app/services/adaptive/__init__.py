"""The adaptive condition: each demonstration planned on the server by a pool of solvers."""
