"""The stages of a query, one file each, and the session they share.

* :mod:`~toolkit.stages.contacts` — the contact search, the candidates' generator (pure geometry);
* :mod:`~toolkit.stages.ik` — whole-system IK, every answer checked by PyBullet;
* :mod:`~toolkit.stages.holding` — can the fingertips carry the weight at that solution;
* :mod:`~toolkit.stages.plan` — a checked path from home to the grasp;
* :mod:`~toolkit.stages.execute` — the controller runs the path in physics.

A robot stage is ``run(candidate, session) -> outcome`` (:class:`Stage`); outcomes are typed
(:mod:`~toolkit.stages.outcome`) with a :class:`~toolkit.failures.Failure` kind and a reason.
A stage never calls the next one: :func:`toolkit.query.run_query` owns Algorithm 3's loop and is
the only writer of the result.  The :class:`Session` is the one mutable thing, passed explicitly.
"""

from ..failures import Failure
from .outcome import Candidate, ExecuteOutcome, HoldOutcome, IKOutcome, Outcome, PlanOutcome, SideOutcome, Stage
from .session import Session

__all__ = [
    "Candidate", "ExecuteOutcome", "Failure", "HoldOutcome", "IKOutcome", "Outcome", "PlanOutcome", "Session",
    "SideOutcome", "Stage",
]
