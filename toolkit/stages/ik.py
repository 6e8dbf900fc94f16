"""The IK stage (Algorithm 3, line 9): whole-system inverse kinematics of a candidate's six
contacts, every answer checked by PyBullet's forward kinematics and collision queries.

The arms share no joint, so each hand is its own problem (the other at home); a hand whose
triplet failed fails in every pair it is part of (the query's cache).  Each candidate the solver
yields is checked before it is taken: its fingertips within :data:`FK_CHECK_TOL_M` by PyBullet,
no link closer than :data:`OBJECT_MARGIN_M` to the object but the touching phalanges, nothing
in collision.  :meth:`IKStage.alternatives` gives further solutions of the same contacts, for a
candidate whose plan failed.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator

import numpy as np

from ..failures import Failure
from ..robot.description import FINGERS, SIDES
from ..robot.ik import SideProblem
from ..robot.kinematics import SideTargets
from ..tolerances import ALT_DISTINCT_RAD, FK_CHECK_TOL_M, OBJECT_MARGIN_M
from .outcome import Candidate, IKOutcome, SideOutcome
from .session import Session


class IKStage:
    """``solver``: an IK strategy (family ``ik``)."""

    name = "ik"

    def __init__(self, solver):
        self.solver = solver

    def __repr__(self) -> str:
        return f"IKStage({self.solver!r})"

    # ------------------------------------------------------------------ checks
    def verify(self, session: Session, q_kin: np.ndarray, targets: dict[str, SideTargets], sides=SIDES) -> tuple[float, dict]:
        """Largest fingertip error by PyBullet forward kinematics (independent of the solver's model)."""
        pts = session.world.contact_points(session.to_model(q_kin))
        errs = {}
        for s in sides:
            for k, f in enumerate(FINGERS):
                errs[f"{s}_{f}"] = float(np.linalg.norm(pts[(s, f)] - targets[s].points[k]))
        return max(errs.values()), errs

    def collides(self, session: Session, q_kin: np.ndarray) -> bool:
        w = session.world
        return w.in_collision(session.to_model(q_kin), allowed_object_links=w.touch_links, margin=OBJECT_MARGIN_M)

    def _errors(self, session: Session, q_kin: np.ndarray, grasp, sides=SIDES) -> tuple[float, dict]:
        targets = {s: SideTargets(s, grasp.points[3 * i : 3 * i + 3], grasp.normals[3 * i : 3 * i + 3]) for i, s in enumerate(SIDES)}
        return self.verify(session, q_kin, targets, sides=sides)

    def warm_up(self, session: Session) -> None:
        """Solve each hand onto its own fingertips at home, once per session and solver, before
        the query's stages run: a fresh process loads the solver's tables and compiled kernels
        (the hand databases, numba's cached code; about 2 s) here and not inside the first IK
        call's time budget, so that a cold query gives the same answer as a warm one."""
        name = type(self.solver).__name__
        if name in session.warmed:
            return
        kin = session.kin
        kin.update(session.home_kin)
        for side in SIDES:
            poses = [kin.frame_pose(kin.frames[(side, f)]) for f in FINGERS]
            points = np.array([p for p, _ in poses])
            normals = -np.array([R[:, 2] for _, R in poses])  # the pads press against these
            self.solve_side(session, side, points, normals, np.random.default_rng(0))
        session.world.set_q(session.model.home)
        session.warmed.add(name)

    # ------------------------------------------------------------------ one hand
    def _problem(self, session: Session, side: str, points: np.ndarray, normals: np.ndarray):
        cfg = self.solver.config
        t = SideTargets(side, points, normals)
        clearance = session.clearance(cfg.clearance_m).get(side) if cfg.avoid_collisions else None
        return SideProblem(session.kin, t, session.home_kin.copy(), cfg.orientation_weight_m, clearance), {side: t}

    def _side_config(self, session: Session, pb, x: np.ndarray) -> np.ndarray:
        """The whole robot (kinematics order) with one hand's joints ``x``, the other at home."""
        cand = session.home_kin.copy()
        cand[pb.dofs] = x
        return cand

    def _check_side(self, session: Session, side: str, pb, targets, x: np.ndarray) -> tuple[float, Failure | None, str]:
        """PyBullet's verdict on one hand's candidate ``x`` (the other side at home): its worst
        fingertip error, and why it is refused (None when it is taken)."""
        cand = self._side_config(session, pb, x)
        err, _ = self.verify(session, cand, targets, sides=(side,))
        if err > FK_CHECK_TOL_M:
            return err, Failure.IK_FK_CHECK, f"forward-kinematics check {err * 1e3:.1f} mm"
        if self.collides(session, cand):
            return err, Failure.IK_COLLISION, "in collision"
        return err, None, ""

    def solve_side(self, session: Session, side: str, points: np.ndarray, normals: np.ndarray,
                   rng: np.random.Generator) -> SideOutcome:
        """One hand's three contacts: the solver's candidates in turn until one passes the check."""
        pb, targets = self._problem(session, side, points, normals)
        best = (np.inf, None)
        failure, reason = Failure.IK_NO_SOLUTION, "no solution within the solver's budget"
        home = session.home_kin[pb.dofs]
        for x in self.solver.solve(pb, home, rng, world=session.ik_world):
            err, why, text = self._check_side(session, side, pb, targets, x)
            if err < best[0]:
                best = (err, x)
            if why is None:
                return SideOutcome(x=x, error_m=err, iterations=pb.iterations)
            failure, reason = why, text
        if best[1] is None:  # nothing met the tolerance: report where the solver got to
            x = pb.best_x if pb.best_x is not None else home
            best = (self.verify(session, self._side_config(session, pb, x), targets, sides=(side,))[0], x)
        return SideOutcome(failure=failure, reason=reason, x=best[1], error_m=best[0], iterations=pb.iterations)

    def side(self, session: Session, side: str, grasp, k: int, rng: np.random.Generator) -> tuple[SideOutcome, bool]:
        """The side's outcome for the triplet of ``grasp`` (rows 3k..3k+2), from the query's
        cache when that triplet was solved before; (outcome, cached)."""
        key = (side, tuple(int(i) for i in grasp.cloud_indices[3 * k : 3 * k + 3]))
        cache = session.query.side_cache
        hit = cache.get(key)
        if hit is not None:
            return hit, True
        out = cache[key] = self.solve_side(session, side, grasp.points[3 * k : 3 * k + 3], grasp.normals[3 * k : 3 * k + 3], rng)
        return out, False

    # ------------------------------------------------------------------ the stage
    def run(self, candidate: Candidate, session: Session) -> IKOutcome:
        """Both hands; a side that fails ends the attempt (its best configuration is reported,
        the other side at its solution or at home)."""
        grasp = candidate.grasp
        rng = session.ik_rng()
        q = session.home_kin.copy()
        iters, fresh = 0, 0
        for k, s in enumerate(SIDES):
            out, cached = self.side(session, s, grasp, k, rng)
            fresh += not cached
            iters += 0 if cached else out.iterations
            q[session.kin.side_dofs[s]] = out.x
            if not out.ok:
                err, errs = self._errors(session, q, grasp, sides=(s,))
                return IKOutcome(failure=out.failure, reason=f"{s}: {out.reason}", q=session.to_model(q), max_error_m=err,
                                 iterations=iters, errors_m=errs, side_solves=fresh, failed_side=s, failed_fresh=not cached)
        err, errs = self._errors(session, q, grasp)
        if err > FK_CHECK_TOL_M or self.collides(session, q):
            return IKOutcome(failure=Failure.IK_ARMS_COLLIDE, reason="the two arms collide with each other",
                             q=session.to_model(q), max_error_m=err, iterations=iters, errors_m=errs, side_solves=fresh)
        return IKOutcome(q=session.to_model(q), max_error_m=err, iterations=iters, errors_m=errs, side_solves=fresh)

    # ------------------------------------------------------------------ more solutions
    def side_alternatives(self, session: Session, side: str, points: np.ndarray, normals: np.ndarray, taken: np.ndarray,
                          rng: np.random.Generator) -> Iterator[tuple[np.ndarray, int]]:
        """Further solutions of one hand's contacts, checked as :meth:`solve_side` checks them:
        the solver run again from its starts (the analytic solver's are the same, so its first
        solution comes again and is skipped), each differing from ``taken`` and the ones before
        it by more than ``ALT_DISTINCT_RAD`` in some joint; with the solver's iterations so far."""
        pb, targets = self._problem(session, side, points, normals)
        seen = [np.asarray(taken, float)]
        for x in self.solver.solve(pb, session.home_kin[pb.dofs], rng, world=session.ik_world):
            if min(float(np.abs(x - y).max()) for y in seen) <= ALT_DISTINCT_RAD:
                continue
            if self._check_side(session, side, pb, targets, x)[1] is None:
                seen.append(x)
                yield x, pb.iterations

    def alternatives(self, candidate: Candidate, session: Session, per_hand: int) -> Iterator[IKOutcome]:
        """Other IK solutions of the candidate's contacts (its ``ik`` the one taken): one hand
        changed at a time (right, then left), up to ``per_hand`` each, the whole system checked
        by PyBullet FK and for collisions.  ``side_solves`` is 1 on the first of each hand (the
        solver ran again for it), 0 after; ``iterations`` adds the rerun's to the first's."""
        rng = session.ik_rng()  # drawn now, in the query's order
        return self._alternatives(candidate, session, per_hand, rng)

    def _alternatives(self, candidate: Candidate, session: Session, per_hand: int, rng) -> Iterator[IKOutcome]:
        grasp, first = candidate.grasp, candidate.ik
        q0 = session.to_kin(first.q)
        for k, s in enumerate(SIDES):
            rows = slice(3 * k, 3 * k + 3)
            dofs = session.kin.side_dofs[s]
            found = self.side_alternatives(session, s, grasp.points[rows], grasp.normals[rows], q0[dofs], rng)
            rerun = 1
            for x, iters in itertools.islice(found, per_hand):
                q = q0.copy()
                q[dofs] = x
                err, errs = self._errors(session, q, grasp)
                if err <= FK_CHECK_TOL_M and not self.collides(session, q):
                    yield IKOutcome(q=session.to_model(q), max_error_m=err, iterations=first.iterations + iters,
                                    errors_m=errs, side_solves=rerun)
                    rerun = 0
