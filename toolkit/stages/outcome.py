"""What the stages hand over and what they answer: a candidate, and one typed outcome per stage.

A :class:`Candidate` grows as it passes the stages (the contacts, then its IK solution, then its
path); every outcome says whether it passed (``ok``), and when not, the :class:`Failure` kind
and a reason with numbers.  Configurations are (n,) in the robot model's joint order, radians.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Protocol

import numpy as np

from ..failures import Failure

if TYPE_CHECKING:  # pragma: no cover
    from ..contacts.types import Grasp
    from ..robot.physics import ExecutionResult
    from .session import Session


@dataclass(frozen=True, kw_only=True)
class Outcome:
    """Passed when ``failure`` is None; ``reason`` says why not."""

    failure: Failure | None = None
    reason: str = ""

    @property
    def ok(self) -> bool:
        return self.failure is None


@dataclass(frozen=True, kw_only=True)
class SideOutcome(Outcome):
    """One hand's IK: its 18 joints (kinematics order of ``Kinematics.side_dofs``) and its worst
    fingertip error by PyBullet's forward kinematics."""

    x: np.ndarray
    error_m: float
    iterations: int


@dataclass(frozen=True, kw_only=True)
class IKOutcome(Outcome):
    """Both hands' IK (``q``: the whole robot, the side that failed at its best configuration).

    ``side_solves``: the hands the solver ran for (the others came from the query's cache);
    ``failed_side``: the hand that failed, ``failed_fresh``: its solver ran for it just now (a
    new failure the search learns about)."""

    q: np.ndarray
    max_error_m: float
    iterations: int
    errors_m: dict = field(default_factory=dict)
    side_solves: int = 0
    failed_side: str | None = None
    failed_fresh: bool = False


@dataclass(frozen=True, kw_only=True)
class HoldOutcome(Outcome):
    """The holding margin at the IK solution (:class:`~toolkit.robot.grip.HoldingMargin`)."""

    margin: object


@dataclass(frozen=True, kw_only=True)
class PlanOutcome(Outcome):
    """The path from home to the grasp (``waypoints`` (k, n), first home, last the IK solution;
    when it failed, as far as it got)."""

    waypoints: np.ndarray
    planning_ms: float = 0.0
    n_checks: int = 0
    path_length_rad: float = 0.0


@dataclass(frozen=True, kw_only=True)
class ExecuteOutcome(Outcome):
    """The physics run of the path: passed when the object was lifted and held."""

    execution: ExecutionResult
    holding_torque_nm: float


@dataclass(frozen=True)
class Candidate:
    """A grasp on its way through the stages: the six contacts, then what IK and planning made
    of them."""

    grasp: Grasp
    ik: IKOutcome | None = None
    plan: PlanOutcome | None = None

    def with_ik(self, ik: IKOutcome) -> "Candidate":
        return replace(self, ik=ik, plan=None)

    def with_plan(self, plan: PlanOutcome) -> "Candidate":
        return replace(self, plan=plan)


class Stage(Protocol):
    """A robot stage: it judges one candidate in the query's session and says how it went.  It
    never calls the next stage; :func:`toolkit.query.run_query` decides what to try next."""

    name: str

    def run(self, candidate: Candidate, session: Session) -> Outcome: ...
