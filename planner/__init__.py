"""REMP planner: reachability-expressive motion planning and its baselines.

A pure library (robots, reachability, belief model, REMP, task planning,
animation, stimulus bundle) with a command line in :mod:`planner.cli`.
It never imports the web application.
"""

__version__ = "0.5.0"


class PlannerError(Exception):
    """The one exception type the planner raises for planning failures."""


__all__ = ["PlannerError", "__version__"]
