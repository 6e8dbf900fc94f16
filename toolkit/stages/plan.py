"""The plan stage (Algorithm 3, line 10): a path for both arms from home to the candidate's IK
solution (:class:`~toolkit.robot.motion.GraspMotion`: the fingers open at home, the planner's
transit to a pre-grasp pose, a straight final approach, the fingers close), every segment
re-checked at 1 cm of link motion."""

from __future__ import annotations

from ..robot.motion import GraspMotion, MotionConfig
from .outcome import Candidate, PlanOutcome
from .session import Session


class PlanStage:
    """``planner``: a planner strategy (family ``planner``)."""

    name = "plan"

    def __init__(self, planner, motion: MotionConfig | None = None):
        self.planner = planner
        self.motion = motion or MotionConfig()

    def __repr__(self) -> str:
        return f"PlanStage({self.planner!r})"

    def run(self, candidate: Candidate, session: Session) -> PlanOutcome:
        mo = GraspMotion(session.world, session.joints, self.planner, self.motion).plan(candidate.ik.q, seed=session.plan_seed())
        return PlanOutcome(failure=mo.failure, reason=mo.reason, waypoints=mo.waypoints, planning_ms=mo.planning_ms,
                           n_checks=mo.n_checks, path_length_rad=mo.path_length_rad)
