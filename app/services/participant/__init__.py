"""The participant's path: arrival, assignment, the steps, the answers, tokens, debug links."""
