"""What every motion planner sees and returns, and the steps they all share.

A planner never sees the simulator: it gets a :class:`PlanProblem` (start, goal, joint
bounds, a validity function, optionally a link-displacement function) and returns a
:class:`PlanResult`.  :class:`Planner.plan` is the common frame:

1. reject a start or goal outside the bounds or invalid, without planning;
2. ``start == goal``: success with the single waypoint ``[start]``;
3. the planner's own search (:meth:`Planner._search`), with a deadline of ``time_limit_s``;
4. when ``problem.displacement`` is given, the fine re-check of the result
   (:func:`toolkit.planning.path.recheck`, 1 cm of link motion): a path that fails it is
   a failure.  Planners with ``recheck_retries`` (the OMPL ones) first search again, with
   a new seed and half the joint resolution, while time is left: a failed re-check means
   the path grazes an obstacle between two of the search's checks.

Any exception raised while planning (OMPL's, or the validity callback's) becomes a failed
result with the exception named in ``reason``; nothing escapes ``plan`` but
``KeyboardInterrupt``/``SystemExit``.
"""

from __future__ import annotations

import math
import numbers
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from pydantic import Field

from ..errors import InputError
from ..registry import Strategy, StrategyConfig
from ..tolerances import RECHECK_STEP_M  # Cartesian step of the re-check of every result
from .path import describe_position, path_length, recheck

#: a search repeated after a failed re-check uses seed + RETRY_SEED_STRIDE * retry
RETRY_SEED_STRIDE = 1_000_003


@dataclass
class PlanProblem:
    """One query.

    ``is_valid(q)`` is True when ``q`` is collision-free and within the joint limits.
    ``resolution_rad`` is the planning-time edge check: along a straight segment the
    configurations are checked so that no joint moves more than ``resolution_rad``
    between two of them (max-norm, not L2, so the density does not depend on the number
    of joints).  ``displacement(q, q')``, if given, is the largest Cartesian distance (m)
    any robot link moves between two configurations; every result is then re-checked at
    1 cm of link motion.  ``seed`` makes the planners reproducible.  ``via``: configurations
    a path may well pass through (hints, each within the bounds): planners that try the
    straight line first then try ``start -> via -> goal`` for each, in order, before searching.
    It may be a zero-argument callable that returns them: then they are computed (and
    validated) only when the straight line is blocked, by :meth:`via_points`."""

    start: np.ndarray
    goal: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    is_valid: Callable[[np.ndarray], bool]
    seed: int = 0
    resolution_rad: float = 0.02
    displacement: Callable[[np.ndarray, np.ndarray], float] | None = None
    via: tuple[np.ndarray, ...] | Callable[[], Sequence[np.ndarray]] = ()

    def __post_init__(self):
        for name in ("start", "goal", "lower", "upper"):
            v = np.array(getattr(self, name), dtype=float)
            if v.ndim != 1 or len(v) == 0:
                raise InputError(f"PlanProblem.{name}: expected a non-empty (n,) vector, got shape {v.shape}")
            if not np.all(np.isfinite(v)):
                raise InputError(f"PlanProblem.{name}: not finite: {v.tolist()}")
            setattr(self, name, v)
        n = len(self.start)
        for name in ("goal", "lower", "upper"):
            if len(getattr(self, name)) != n:
                raise InputError(f"PlanProblem.{name}: has {len(getattr(self, name))} values, start has {n}")
        bad = np.flatnonzero(self.lower > self.upper)
        if len(bad):
            i = int(bad[0])
            raise InputError(f"PlanProblem: lower[{i}] = {self.lower[i]} is above upper[{i}] = {self.upper[i]}")
        if not callable(self.is_valid):
            raise InputError("PlanProblem.is_valid: expected a callable q -> bool")
        if self.displacement is not None and not callable(self.displacement):
            raise InputError("PlanProblem.displacement: expected a callable (q, q') -> metres, or None")
        r = self.resolution_rad
        if isinstance(r, bool) or not isinstance(r, numbers.Real) or not (math.isfinite(r) and r > 0):
            raise InputError(f"PlanProblem.resolution_rad: expected a positive number, got {self.resolution_rad!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise InputError(f"PlanProblem.seed: expected an integer >= 0, got {self.seed!r}")
        self.seed = int(self.seed)
        if not callable(self.via):
            self.via = self._checked_via(self.via)
        self.resolution_rad = float(self.resolution_rad)

    def _checked_via(self, points) -> tuple[np.ndarray, ...]:
        n, via = len(self.start), []
        for k, v in enumerate(points):
            v = np.array(v, dtype=float)
            if v.shape != (n,) or not np.all(np.isfinite(v)):
                raise InputError(f"PlanProblem.via[{k}]: expected {n} finite values, got {v.tolist()}")
            if np.any((v < self.lower) | (v > self.upper)):
                raise InputError(f"PlanProblem.via[{k}]: outside the joint limits")
            via.append(v)
        return tuple(via)

    def via_points(self) -> tuple[np.ndarray, ...]:
        """The via configurations, validated; a callable ``via`` is called once, here."""
        if callable(self.via):
            self.via = self._checked_via(self.via())
        return self.via

    @property
    def dof(self) -> int:
        return len(self.start)


@dataclass
class PlanResult:
    """A planner's answer.

    ``waypoints`` (k, n): on success the path's vertices, first = start, last = goal
    (simplified vertices, not an interpolation; segments are straight joint-space lines).
    On failure the best partial path the planner had (an approximate OMPL solution, the
    straight line up to the last valid configuration), or just ``[start]``.
    ``planning_time_ms`` is the wall time of the whole ``plan`` call; ``n_checks`` counts
    every call of ``is_valid`` it made (search, simplification and re-check);
    ``path_length_rad`` is the L2 joint-space length of ``waypoints``; ``extras`` holds
    planner details (OMPL status, vertices before simplification, re-check failures)."""

    success: bool
    waypoints: np.ndarray
    planning_time_ms: float
    n_checks: int
    reason: str
    path_length_rad: float
    planner: str = ""
    extras: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready (waypoints as nested lists)."""
        return {
            "success": self.success,
            "planner": self.planner,
            "reason": self.reason,
            "planning_time_ms": round(self.planning_time_ms, 3),
            "n_checks": self.n_checks,
            "path_length_rad": self.path_length_rad,
            "waypoints": np.asarray(self.waypoints).tolist(),
            **({"extras": self.extras} if self.extras else {}),
        }


class PlannerConfig(StrategyConfig):
    """Parameters every planner has."""

    time_limit_s: float = Field(
        5.0, gt=0, description="per query: the search, then the shortcutting (given at least 10% of it)"
    )
    simplify: bool = Field(True, description="shortcut the path found (vertices only, no interpolation stored)")


class CountingCheck:
    """``is_valid`` wrapped: returns a plain ``bool`` and counts the calls."""

    __slots__ = ("fn", "count")

    def __init__(self, fn: Callable[[np.ndarray], bool]):
        self.fn = fn
        self.count = 0

    def __call__(self, q: np.ndarray) -> bool:
        self.count += 1
        return bool(self.fn(q))


@dataclass
class SearchOutcome:
    """What :meth:`Planner._search` reports back to :meth:`Planner.plan`."""

    success: bool
    waypoints: np.ndarray
    reason: str = ""
    extras: dict[str, Any] = field(default_factory=dict)
    #: the search checked this path at the re-check's spacing already (the straight line)
    rechecked: bool = False


class _Query:
    """The clock, the counter and the planner's name of one ``plan`` call."""

    def __init__(self, problem: PlanProblem, name: str):
        self.t0 = time.perf_counter()
        self.check = CountingCheck(problem.is_valid)
        self.name = name

    def result(self, success: bool, waypoints, reason: str, extras: dict | None = None) -> PlanResult:
        w = np.atleast_2d(np.asarray(waypoints, dtype=float))
        return PlanResult(
            success=success,
            waypoints=w,
            planning_time_ms=(time.perf_counter() - self.t0) * 1e3,
            n_checks=self.check.count,
            reason=reason,
            path_length_rad=path_length(w),
            planner=self.name,
            extras=extras or {},
        )


class Planner(Strategy):
    """Base of the registered planners; subclasses implement :meth:`_search`."""

    #: False for planners whose result can vary between runs with the same seed
    deterministic: bool = True

    def _search(self, problem: PlanProblem, check: CountingCheck, deadline: float) -> SearchOutcome:
        """Find a path from ``problem.start`` to ``problem.goal`` (both valid, distinct)
        before ``deadline`` (``time.perf_counter()`` seconds), checking with ``check``."""
        raise NotImplementedError

    def _recheck_retries(self) -> int:
        """Searches repeated after a failed re-check (0: a failed re-check is final)."""
        return 0

    def plan(self, problem: PlanProblem) -> PlanResult:
        """Plan from ``problem.start`` to ``problem.goal``; never raises for a planning failure."""
        query = _Query(problem, getattr(self, "strategy_name", type(self).__name__))
        start, goal = problem.start, problem.goal
        try:
            for label, q in (("start", start), ("goal", goal)):
                out = np.flatnonzero((q < problem.lower) | (q > problem.upper))
                if len(out):
                    i = int(out[0])
                    return query.result(
                        False,
                        start[None],
                        f"{label} is outside the joint limits (joint {i}: {q[i]:.6g} not in "
                        f"[{problem.lower[i]:.6g}, {problem.upper[i]:.6g}])",
                    )
                if not query.check(q):
                    return query.result(False, start[None], f"{label} is in collision")
            if np.array_equal(start, goal):
                return query.result(True, start[None], "start equals goal")
            return self._search_and_recheck(problem, query, query.t0 + self.config.time_limit_s)
        except Exception as exc:  # OMPL errors and validity-callback errors are results, not tracebacks
            return query.result(False, start[None], f"planner error: {type(exc).__name__}: {exc}")

    def _search_and_recheck(self, problem: PlanProblem, query: _Query, deadline: float) -> PlanResult:
        """Search; re-check the path when the problem has a displacement function; on a
        failed re-check search again (:meth:`_recheck_retries` times at most, while time
        is left), each time with a new seed and half the joint resolution."""
        retries = self._recheck_retries()
        attempt, failed = problem, []
        for k in range(retries + 1):
            found = self._search(attempt, query.check, deadline)
            extras = dict(found.extras)
            if failed:
                extras["recheck_failures"] = list(failed)
            w = np.atleast_2d(np.asarray(found.waypoints, dtype=float))
            if not found.success:
                after = f" (searching again after: {failed[-1]})" if failed else ""
                return query.result(False, w, found.reason + after, extras)
            w[0], w[-1] = problem.start, problem.goal  # exact endpoints (planners copy them; guards rounding)
            if problem.displacement is None or found.rechecked:
                return query.result(True, w, found.reason or "ok", extras)
            ok, bad, _ = recheck(w, query.check, problem.displacement, RECHECK_STEP_M)
            if ok:
                return query.result(True, w, found.reason or "ok", extras)
            failed.append(f"path fails the {RECHECK_STEP_M * 100:g} cm re-check at {describe_position(bad)}")
            if time.perf_counter() >= deadline or k == retries:
                break
            attempt = replace(
                problem,
                seed=problem.seed + RETRY_SEED_STRIDE * (k + 1),
                resolution_rad=problem.resolution_rad / 2 ** (k + 1),
            )
        more = f" ({len(failed)} paths tried)" if len(failed) > 1 else ""
        return query.result(False, w, failed[-1] + more, extras)
