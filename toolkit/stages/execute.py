"""The execute stage: the planned path run in physics by the controller (family ``controller``)
with the object's own mass and friction; passed when the object was lifted and held."""

from __future__ import annotations

import numpy as np

from .outcome import Candidate, ExecuteOutcome
from .session import Session


class ExecuteStage:
    """``controller``: a controller strategy; ``mu``: the friction the query assumes (the grip's
    forces are planned with it; physics uses the object's)."""

    name = "execute"

    def __init__(self, controller, mu: float):
        self.controller = controller
        self.mu = float(mu)

    def __repr__(self) -> str:
        return f"ExecuteStage({self.controller!r})"

    def run(self, candidate: Candidate, session: Session) -> ExecuteOutcome:
        waypoints = np.asarray(candidate.plan.waypoints)
        tau = session.holding_torque(waypoints[-1], self.mu)
        obj = session.obj
        ex = self.controller.execute(session.world, waypoints, mass_kg=obj.mass_kg, friction=obj.friction,
                                     assumed_mu=self.mu, kinematics=session.joints, record=session.query.record)
        return ExecuteOutcome(failure=ex.failure, reason=ex.reason, execution=ex, holding_torque_nm=tau)
