"""The registered motion planners (family ``planner``).

* ``rrt_connect`` — OMPL's RRTConnect, the paper's planner: two trees, greedy connect.
* ``aorrtc`` — OMPL's AORRTC (asymptotically optimal RRT-Connect), stopped at its first
  solution plus ``improve_iterations``.
* ``bit_star`` — OMPL's BIT* (batch informed trees), stopped the same way.
* ``prm`` — OMPL's PRM, which stops at its first solution.  Not reproducible run to run:
  OMPL grows its roadmap in wall-clock slices and looks for the solution in a second
  thread, so the seed fixes the samples but not how many are drawn.
* ``interpolate`` — the straight joint-space line start -> goal, checked at the problem's
  resolution; fails naming the first blocked fraction.

AORRTC and BIT* are asymptotically optimal and would spend their whole time limit
refining; here they stop once they hold a solution and have run ``improve_iterations``
more iterations (default 0: the first solution).  Counting iterations instead of seconds
keeps the result reproducible for a seed.  Every OMPL planner's path is then shortcut
(``simplify``), which recovers much of the length an optimal planner would.

OMPL's RRT* is not registered: unidirectional, it is far too slow to find a first path in
these 18- and 36-joint spaces, where RRTConnect's two trees meet quickly.  The OMPL planners
first try the straight start -> goal line, then the lines through the problem's via points
(``straight_line_first``).
"""

from __future__ import annotations

import time
from typing import Literal

from pydantic import Field

from .family import PLANNER
from . import ompl_backend
from .base import CountingCheck, PlannerConfig, PlanProblem, Planner, SearchOutcome
from .path import joint_steps, lerp, segment_fractions

#: the shortcutting's default budget of state checks: most of the length it would take off
#: with no budget, at a third of the checks (README: planning)
SIMPLIFY_CHECKS = 600
RANGE_DOC = "longest tree extension, rad (L2); 0 = OMPL's default (20% of the joint-space diagonal)"


@PLANNER.register("interpolate")
class Interpolate(Planner):
    """Straight joint-space line start -> goal, checked in path order at the problem's
    resolution; fails naming the first blocked fraction (``simplify`` has no effect)."""

    class Config(PlannerConfig):
        name: Literal["interpolate"] = "interpolate"

    def _search(self, problem: PlanProblem, check: CountingCheck, deadline: float) -> SearchOutcome:
        a, b = problem.start, problem.goal
        k = max(1, joint_steps(a, b, problem.resolution_rad))
        fr = segment_fractions(k)
        states = lerp(a, b, fr)
        for j, q in enumerate(states):
            if j % 64 == 63 and time.perf_counter() >= deadline:
                return SearchOutcome(
                    False,
                    [a, states[j - 1]],
                    f"time limit ({self.config.time_limit_s:g} s) reached after checking {100 * fr[j - 1]:.1f}% of the line",
                )
            if not check(q):
                last = [a] if j == 0 else [a, states[j - 1]]
                return SearchOutcome(
                    False, last, f"the straight line is blocked at fraction {fr[j]:.3f} ({100 * fr[j]:.1f}% of the way)"
                )
        return SearchOutcome(True, [a, b], "ok")


class OmplConfig(PlannerConfig):
    """Parameters every OMPL planner has."""

    straight_line_first: bool = Field(
        True, description="return the straight start-goal line, or the first valid pair of lines through one of the "
        "problem's via points, before searching",
    )
    shortcut_attempts: int = Field(20, ge=1, description="shortcuts tried per simplification round")
    simplify_checks: int = Field(
        SIMPLIFY_CHECKS, ge=1, description="state checks the shortcutting may spend (then it stops: the same path "
        "for a seed on any machine)",
    )
    recheck_retries: int = Field(
        2, ge=0, description="after a failed 1 cm re-check, search again (new seed, half the resolution) this often"
    )


class _OmplPlanner(Planner):
    """An OMPL geometric planner on the bounded joint space."""

    def _recheck_retries(self) -> int:
        return self.config.recheck_retries

    def _make(self, og, si):
        raise NotImplementedError

    def _termination(self):
        return None  # the time left until the deadline

    def _search(self, problem: PlanProblem, check: CountingCheck, deadline: float) -> SearchOutcome:
        return ompl_backend.run(
            problem,
            check,
            deadline,
            self._make,
            time_limit_s=self.config.time_limit_s,
            termination=self._termination(),
            shortcut_attempts=self.config.shortcut_attempts if self.config.simplify else 0,
            simplify_checks=self.config.simplify_checks,
            straight_line_first=self.config.straight_line_first,
        )


@PLANNER.register("rrt_connect")
class RRTConnect(_OmplPlanner):
    """OMPL RRTConnect (the paper's planner): bidirectional RRT with greedy connection."""

    class Config(OmplConfig):
        # 2 rad instead of OMPL's default (20% of the diagonal: 8.7 rad for two UR5 arms): with the
        # shorter range the grasp plans are found faster
        name: Literal["rrt_connect"] = "rrt_connect"
        range: float = Field(2.0, ge=0, description=RANGE_DOC)

    def _make(self, og, si):
        p = og.RRTConnect(si)
        if self.config.range > 0:
            p.setRange(self.config.range)
        return p


@PLANNER.register("aorrtc")
class AORRTC(_OmplPlanner):
    """OMPL AORRTC (asymptotically optimal RRT-Connect), stopped at the first solution
    plus ``improve_iterations`` iterations."""

    class Config(OmplConfig):
        name: Literal["aorrtc"] = "aorrtc"
        range: float = Field(0.0, ge=0, description=RANGE_DOC)
        improve_iterations: int = Field(0, ge=0, description="iterations after the first solution (0: stop at it)")

    def _make(self, og, si):
        p = og.AORRTC(si)
        if self.config.range > 0:
            p.setRange(self.config.range)
        return p

    def _termination(self):
        return ompl_backend.first_solution_termination(self.config.improve_iterations)


@PLANNER.register("bit_star")
class BITStar(_OmplPlanner):
    """OMPL BIT* (batch informed trees), stopped at the first solution plus
    ``improve_iterations`` iterations."""

    class Config(OmplConfig):
        name: Literal["bit_star"] = "bit_star"
        samples_per_batch: int = Field(100, ge=1, description="states sampled per batch")
        rewire_factor: float = Field(1.1, gt=0, description="scales the connection neighbourhood")
        improve_iterations: int = Field(0, ge=0, description="iterations after the first solution (0: stop at it)")

    def _make(self, og, si):
        c = self.config
        p = og.BITstar(si)
        p.setSamplesPerBatch(c.samples_per_batch)
        p.setRewireFactor(c.rewire_factor)
        return p

    def _termination(self):
        return ompl_backend.first_solution_termination(self.config.improve_iterations)


@PLANNER.register("prm")
class PRM(_OmplPlanner):
    """OMPL PRM (probabilistic roadmap), stops at its first solution; not reproducible
    run to run (wall-clock roadmap growth, solution found by a second thread)."""

    deterministic = False

    class Config(OmplConfig):
        name: Literal["prm"] = "prm"
        max_nearest_neighbors: int = Field(10, ge=1, description="roadmap neighbours tried per new milestone")

    def _make(self, og, si):
        p = og.PRM(si)
        p.setMaxNearestNeighbors(self.config.max_nearest_neighbors)
        return p
