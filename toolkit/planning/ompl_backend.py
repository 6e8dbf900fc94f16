"""The OMPL 2.x (nanobind) side of the planners: setup, edge checks, search, simplification.

* **Logging**: OMPL's log level is set to ``LOG_NONE`` on first use, so nothing of OMPL's
  reaches stdout (the CLI prints pure JSON there).  At interpreter exit nanobind may
  print "leaked ..." lines; those go to stderr.
* **Reproducibility**: ``ompl.util.RNG.setSeed(seed + 1)`` (OMPL refuses 0) right before
  the objects are created.  Every OMPL random generator (planner, samplers, simplifier)
  takes its seed from that sequence in creation order, so the same problem and seed give
  the same path.  A module lock keeps two Python threads from interleaving there.
* **Edge checks**: a Python :class:`ompl.base.MotionValidator` replaces OMPL's discrete
  one: one C++ -> Python call per edge instead of one per intermediate state, the
  intermediate states computed with numpy.  During the search no joint moves more than
  ``problem.resolution_rad`` between two checks (max-norm), end state first and then
  midpoints (bisection order, as OMPL does).  Sampled states go through the state
  validity callback.  Both call the same counting ``is_valid``.  The simplifier's
  shortcuts are checked the same way.
* **Budgets**: the search stops at the planner's deadline (``time_limit_s`` after ``plan``
  was called).  The simplification has a budget of state checks (``simplify_checks``):
  once spent, every further shortcut is refused, so the same seed gives the same path
  whatever the machine's speed; the deadline stays a safety net (it always gets at
  least 10% of the limit after the search).  Only a simplification cut short by that
  net can make two runs with the same seed differ.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .base import RECHECK_STEP_M, CountingCheck, PlanProblem, SearchOutcome
from .path import segment_is_valid, segment_is_valid_fine

_lock = threading.RLock()
_modules = None

#: at most this many rounds of simplification; a round that shortens the path by less
#: than SIMPLIFY_MIN_GAIN (relative) ends it
SIMPLIFY_ROUNDS = 3
SIMPLIFY_MIN_GAIN = 1e-3
#: the simplification stops at the planner's deadline, but is always given at least
#: this fraction of the time limit after the search
SIMPLIFY_MIN_SHARE = 0.1


def ompl():
    """``(ompl.base, ompl.geometric, ompl.util)``, imported and silenced once."""
    global _modules
    if _modules is None:
        from ompl import base as ob, geometric as og, util as ou

        ou.setLogLevel(ou.LOG_NONE)
        _modules = (ob, og, ou)
    return _modules


def ompl_seed(seed: int) -> int:
    """OMPL's seed for ``seed`` (OMPL rejects 0; its generators take 32 bits)."""
    return seed % (2**32 - 1) + 1


def _make_edge_validator(ob, si, n: int, step: float, check: CountingCheck, cutoff: list[float]):
    """The Python motion validator (see the module docstring).  After ``cutoff[0]``
    (``time.perf_counter()`` seconds), or once ``check.count`` reaches ``cutoff[1]``, it
    refuses every edge without checking: that is how the simplifier, whose OMPL calls take
    no budget, is stopped (refusing a shortcut leaves the path as valid as it was)."""

    class EdgeValidator(ob.MotionValidator):
        def checkMotion(self, s1, s2, *last_valid):
            if last_valid:
                raise NotImplementedError(
                    "this OMPL planner needs checkMotion(s1, s2, lastValid), which the toolkit's "
                    "motion validator does not provide"
                )
            if check.count >= cutoff[1] or time.perf_counter() >= cutoff[0]:
                return False
            return segment_is_valid(np.array(s1[0:n]), np.array(s2[0:n]), step, check)

    return EdgeValidator(si)


@dataclass
class OmplContext:
    """A ready SimpleSetup for one query, and what is needed to read its results back."""

    ob: object
    og: object
    ss: object
    si: object
    n: int
    validator: object  # kept referenced for the lifetime of the setup
    cutoff: list[float]  # [time, check count] after which the validator refuses every edge

    def waypoints(self, path) -> np.ndarray:
        n = self.n
        return np.array([s[0:n] for s in path.getStates()], dtype=float).reshape(-1, n)


def make_context(problem: PlanProblem, check: CountingCheck) -> OmplContext:
    """A SimpleSetup over the bounded joint space with the start and goal set.
    Call under :data:`_lock`, after seeding."""
    ob, og, _ = ompl()
    n = problem.dof
    space = ob.RealVectorStateSpace(n)
    bounds = ob.RealVectorBounds(n)
    for i in range(n):
        bounds.setLow(i, float(problem.lower[i]))
        bounds.setHigh(i, float(problem.upper[i]))
    space.setBounds(bounds)
    ss = og.SimpleSetup(space)

    def state_valid(s) -> bool:
        return check(np.array(s[0:n]))

    ss.setStateValidityChecker(state_valid)
    si = ss.getSpaceInformation()
    cutoff = [math.inf, math.inf]
    validator = _make_edge_validator(ob, si, n, problem.resolution_rad, check, cutoff)
    si.setMotionValidator(validator)
    start, goal = space.allocState(), space.allocState()
    start[0:n] = problem.start.tolist()
    goal[0:n] = problem.goal.tolist()
    ss.setStartAndGoalStates(start, goal)
    return OmplContext(ob, og, ss, si, n, validator, cutoff)


def simplify(ctx: OmplContext, path, until: float, attempts: int, check: CountingCheck | None = None,
             max_checks: float = math.inf) -> int:
    """Shortcut ``path`` in place with OMPL's PathSimplifier; returns the rounds run.

    A round is ``reduceVertices`` (join non-adjacent vertices), ``partialShortcutPath``
    (join random points of the path: ``attempts`` tries, stopping after ``attempts // 2``
    in a row without gain; OMPL's default of one try per vertex is too few for the 3-6
    vertex paths the planners return) and ``collapseCloseVertices``.  No B-spline
    smoothing and no interpolation, so the vertices stay few.  At most
    :data:`SIMPLIFY_ROUNDS` rounds, while a round shortens the path by 0.1% or more;
    after ``max_checks`` state checks of ``check`` (the edge being checked is finished), or
    at ``until`` (``time.perf_counter()`` seconds), every further shortcut is refused."""
    ps = ctx.og.PathSimplifier(ctx.si)
    stop_at = check.count + max_checks if check is not None else math.inf
    ctx.cutoff[0], ctx.cutoff[1] = until, stop_at
    rounds = 0
    try:
        while (rounds < SIMPLIFY_ROUNDS and path.getStateCount() >= 3 and time.perf_counter() < until
               and (check is None or check.count < stop_at)):
            before = path.length()
            ps.reduceVertices(path)
            ps.partialShortcutPath(path, attempts, max(1, attempts // 2))
            ps.collapseCloseVertices(path)
            rounds += 1
            if path.length() > before * (1.0 - SIMPLIFY_MIN_GAIN):
                break
    finally:
        ctx.cutoff[0] = ctx.cutoff[1] = math.inf
    return rounds


Termination = Callable[["OmplContext", object, float], object]


def run(
    problem: PlanProblem,
    check: CountingCheck,
    deadline: float,
    make_planner: Callable[[object, object], object],
    *,
    time_limit_s: float,
    termination: Termination | None = None,
    shortcut_attempts: int = 0,
    simplify_checks: float = math.inf,
    straight_line_first: bool = True,
) -> SearchOutcome:
    """Seed, build, solve, simplify, and read back one OMPL query.

    ``make_planner(og, si)`` builds the configured planner; ``termination(ctx, planner,
    deadline)`` its termination condition (default: the time left until ``deadline``).
    ``straight_line_first``: check the straight start -> goal segment first (as OMPL's
    ``ProblemDefinition.isStraightLinePathValid`` does), then the problem's via points
    (:func:`straight_lines`), and return the first valid one.  ``shortcut_attempts``: 0 for
    no simplification, else see :func:`simplify`: at most ``simplify_checks`` state checks,
    and until ``deadline``, or for ``SIMPLIFY_MIN_SHARE * time_limit_s`` after the search if
    that is later."""
    within = f"{time_limit_s:g} s"
    if straight_line_first:
        found = straight_lines(problem, check)
        if found is not None:
            return found
    with _lock:
        ob, og, ou = ompl()
        ou.RNG.setSeed(ompl_seed(problem.seed))
        ctx = make_context(problem, check)
        planner = make_planner(og, ctx.si)
        ctx.ss.setPlanner(planner)
        ctx.ss.setup()
        if termination is None:
            ptc = ob.timedPlannerTerminationCondition(max(deadline - time.perf_counter(), 1e-6))
        else:
            ptc = termination(ctx, planner, deadline)
        status = ctx.ss.solve(ptc).asString()
        extras = {"ompl_status": status}
        path = ctx.ss.getSolutionPath() if ctx.ss.haveSolutionPath() else None
        if path is None or not ctx.ss.haveExactSolutionPath():
            partial = ctx.waypoints(path) if path is not None else problem.start[None]
            if len(partial) < 2:  # some planners report their start alone as an approximate solution
                return SearchOutcome(False, problem.start[None], f"no path found within {within} ({status})", extras)
            gap = float(np.linalg.norm(partial[-1] - problem.goal))
            extras["goal_gap_rad"] = gap
            return SearchOutcome(
                False,
                partial,
                f"no path found within {within}; the best partial path ends {gap:.3g} rad from the goal ({status})",
                extras,
            )
        extras["search_vertices"] = int(path.getStateCount())
        extras["checks_before_simplify"] = check.count
        if shortcut_attempts > 0:
            until = max(deadline, time.perf_counter() + SIMPLIFY_MIN_SHARE * time_limit_s)
            c0 = check.count
            extras["simplify_rounds"] = simplify(ctx, path, until, shortcut_attempts, check, simplify_checks)
            extras["simplify_checks"] = check.count - c0
        return SearchOutcome(True, ctx.waypoints(path), "ok", extras)


def straight_lines(problem: PlanProblem, check: CountingCheck) -> SearchOutcome | None:
    """The straight line start -> goal, then ``start -> v -> goal`` for each via point ``v`` of
    the problem: the first that is valid, or None.  With a displacement function the segments
    are checked at the re-check's spacing (once, not twice: the result is marked re-checked),
    else at the problem's joint resolution; both in bisection order, so a blocked segment
    costs a few checks."""

    def valid(a: np.ndarray, b: np.ndarray) -> bool:
        if problem.displacement is None:
            return segment_is_valid(a, b, problem.resolution_rad, check)
        return segment_is_valid_fine(a, b, check, problem.displacement, RECHECK_STEP_M)

    fine = problem.displacement is not None
    if valid(problem.start, problem.goal):
        return SearchOutcome(True, np.stack([problem.start, problem.goal]), "ok", {"straight_line": True}, rechecked=fine)
    for k, v in enumerate(problem.via_points()):
        if check(v) and valid(problem.start, v) and valid(v, problem.goal):
            return SearchOutcome(
                True, np.stack([problem.start, v, problem.goal]), "ok", {"straight_line": True, "via": k}, rechecked=fine
            )
    return None


def first_solution_termination(improve_iterations: int) -> Termination:
    """For anytime (asymptotically optimal) planners: stop at the deadline, or once the
    planner holds a solution and has run ``improve_iterations`` more iterations.

    The planner's ``bestCost()`` tells whether it holds a solution; the condition is
    evaluated once per planner iteration, so counting evaluations makes the stop
    reproducible (a time budget would not be).  It is a plain (unthreaded)
    PlannerTerminationCondition: it calls Python, so it must run in the planner's thread."""

    def make(ctx: OmplContext, planner, deadline: float):
        left = [improve_iterations]

        def stop() -> bool:
            if time.perf_counter() >= deadline:
                return True
            if planner.bestCost().value() < np.inf:
                left[0] -= 1
                return left[0] < 0
            return False

        return ctx.ob.PlannerTerminationCondition(stop)

    return make
