"""Motion planning in joint space: problems, results, planners and path checks.

Planners see a validity function and joint bounds, never the simulator::

    from toolkit.strategies import PLANNER
    from toolkit.planning import PlanProblem

    planner = PLANNER.build({"name": "rrt_connect", "time_limit_s": 2.0})
    result = planner.plan(PlanProblem(start, goal, lower, upper, is_valid, seed=3,
                                      displacement=link_displacement))
    result.success, result.waypoints, result.reason

The strategies live in :mod:`toolkit.planning.planners` (registered on import by
:mod:`toolkit.strategies`); :mod:`toolkit.planning.path` has the path helpers.
"""

from .base import PlannerConfig, PlanProblem, PlanResult, RECHECK_STEP_M
from .path import RecheckResult, densify, interpolate, path_length, recheck

__all__ = [
    "PlanProblem",
    "PlanResult",
    "PlannerConfig",
    "RECHECK_STEP_M",
    "RecheckResult",
    "densify",
    "interpolate",
    "path_length",
    "recheck",
]
