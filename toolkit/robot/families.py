"""The robot's strategy families, IK solvers and execution controllers: their protocols and
registries (read them through :mod:`toolkit.strategies`).  Configurations are radians."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Protocol, runtime_checkable

import numpy as np

from ..registry import Registry


@runtime_checkable
class IKSolver(Protocol):
    def solve(self, problem, x_home: np.ndarray, rng: np.random.Generator, world=None) -> Iterator[np.ndarray]:
        """Candidate joint vectors of one side (a :class:`~toolkit.robot.ik.SideProblem`) that
        meet the tolerance by the solver's own kinematics, one per successful start; the IK
        stage checks each by PyBullet and asks for the next when it fails.  ``world``: the
        :class:`~toolkit.robot.ik.IKWorld`, for solvers that need the simulator."""


@runtime_checkable
class ControllerStrategy(Protocol):
    def execute(self, world, path: np.ndarray, *, mass_kg: float, friction: float, assumed_mu: float, kinematics,
                record: bool = False, rng: np.random.Generator | None = None):
        """Follow ``path`` (k, n) in physics, grip, lift and hold: an
        :class:`~toolkit.robot.physics.ExecutionResult`.  ``friction``: the object's true Coulomb
        coefficient (physics); ``assumed_mu``: the one the grip may plan with; ``kinematics``:
        the query's :class:`~toolkit.robot.kinematics.RobotJoints`."""

    def finger_torque_limit_nm(self) -> float:
        """The most torque the controller asks of a finger joint (the holding screen's limit)."""


IK = Registry("ik", "whole-system inverse kinematics", IKSolver)
CONTROLLER = Registry("controller", "grip, lift and hold in physics", ControllerStrategy)
