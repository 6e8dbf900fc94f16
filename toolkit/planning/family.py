"""The planner family: its protocol and registry (read it through :mod:`toolkit.strategies`)."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from ..registry import Registry
from .base import PlanProblem, PlanResult


@runtime_checkable
class PlannerStrategy(Protocol):
    def plan(self, problem: PlanProblem) -> PlanResult:
        """A path from ``problem.start`` to ``problem.goal``; never raises for a planning failure."""


PLANNER = Registry("planner", "motion planning from home to the grasp", PlannerStrategy)
