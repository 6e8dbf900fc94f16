"""The robot stages of a query (Algorithm 3 lines 9-11): whole-system IK on each force-closure
candidate, verified by PyBullet forward kinematics and collision queries.

The contact search hands candidates over one at a time (``try_candidate``); a candidate whose
IK fails lets the search go on to the next pair.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from .errors import ConfigError
from .robot.description import FINGERS, SIDES, RobotDescription
from .robot.ik import IKWorld
from .robot.kinematics import Kinematics, SideTargets, load_kinematics
from .robot.urdf import load_robot_model, urdf_relative_path

VERIFY_TOL_M = 0.005  # no IK success is reported with a fingertip further than this from its contact
OBJECT_MARGIN_M = 0.003  # links not allowed to touch stay this far from the object
#: another IK solution of the same contacts differs from those before it by more than this in
#: some joint (rad); LM from nearby starts converges to the same configuration within 1e-3
ALT_DISTINCT_RAD = 0.05
RING_TUCKED = np.array([0.0, 1.45, 1.5, 1.2])  # ring finger curled into the palm, out of the way


_WORLD: dict = {}  # the PyBullet world of this process, kept between queries


def _shared_world(model, mesh, visuals: bool = False):
    """One World per process, with ``mesh`` loaded: building it (the robot URDF, the object's
    concave mesh and interior grid) costs 80-140 ms, about 15% of an experiment trial, so
    queries on the same object reuse it.  Queries only set configurations and read
    collisions; an execution restores what it changes."""
    from .robot.world import World, mesh_hash

    key = (str(model.urdf), mesh_hash(mesh))
    w = _WORLD.get("world")
    if w is None or w.closed or _WORLD.get("model") is not model or (visuals and not _WORLD.get("visuals")):
        if w is not None:
            w.close()
        w = World(model, visuals=visuals)
        _WORLD.update(world=w, model=model, key=None, visuals=visuals)
    if _WORLD.get("key") != key:
        w.load_object(mesh)
        _WORLD["key"] = key
    w.set_q(model.home)
    return w


def close_shared_world() -> None:
    w = _WORLD.pop("world", None)
    if w is not None:
        w.close()
    _WORLD.clear()


@dataclass
class IKOutcome:
    success: bool
    q: np.ndarray  # RobotModel order
    max_error_m: float
    iterations: int
    reason: str = ""
    errors_m: dict = field(default_factory=dict)
    side_solves: int = 0  # sides solved by the solver for this candidate (the rest came from the cache)


@dataclass
class SideOutcome:
    success: bool
    x: np.ndarray  # the side's 18 joints (kinematics order of Kinematics.side_dofs)
    error_m: float  # worst fingertip error of that side by PyBullet FK
    iterations: int
    reason: str = ""


class RobotStages:
    """Owns the PyBullet world of one query and runs the robot stages on candidates."""

    def __init__(self, obj, pipeline, description: RobotDescription, stages: tuple[str, ...], seed: int = 0,
                 record: bool = False):
        self.stages = stages
        self.ik = pipeline.build("ik")
        self.planner = pipeline.build("planner") if "plan" in stages else None
        self.model = load_robot_model()
        self.kin: Kinematics = load_kinematics()
        if obj.mesh is None:
            raise ConfigError(f"{obj.source}: IK needs a mesh for collision checking; point-cloud files support --stages contacts only")
        self.world = _shared_world(self.model, obj.mesh, visuals=record)
        self.record = record
        self.mass_kg = float(getattr(obj, "mass_kg", 1.0) or 1.0)
        self.exec_config = None
        if "execute" in stages:
            from .robot.execution import ExecutionConfig

            self.exec_config = ExecutionConfig(**pipeline.execution)
        self.stop = False  # set once a grasp was executed: the search ends with that verdict
        self.unheld = 0  # IK solutions skipped because the fingers cannot carry the weight there
        self._exec_robot = None
        self._held: tuple[bytes, float] | None = None  # the last holding_torque: (q's bytes, N m)
        self.fallbacks: list = []  # (holding torque, order, grasp, IKOutcome) of each skipped solution
        self.frames: list = []
        self.order = IKWorld.create(self.world, self.model, self.kin)
        self.clearance = {}
        if self.ik.config.avoid_collisions:
            from .robot.clearance import Clearance, SignedDistance

            sdf = SignedDistance.from_mesh(obj.mesh)
            self.clearance = {
                s: Clearance(self.kin, s, sdf, self.world.support_top_z, self.model.touch_links[s], self.ik.config.clearance_m)
                for s in SIDES
            }
        self.home_kin = self.to_kin(self.model.home)
        for s in SIDES:
            self.home_kin[self.kin.ring_dofs[s]] = np.clip(RING_TUCKED, self.kin.lower[self.kin.ring_dofs[s]], self.kin.upper[self.kin.ring_dofs[s]])
        self.seed_rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(3)[2])
        self.side_cache: dict[tuple, SideOutcome] = {}
        self.seed = int(seed)
        self.n_plans = 0
        self.motion = None
        if self.planner is not None:
            from .robot.motion import GraspMotion

            self.motion = GraspMotion(self.world, self.model, self.kin, self.order, self.planner)
        self._failed: dict[str, set] = {s: set() for s in SIDES}  # cloud-index triplets whose IK failed
        self._failed_pts: dict[str, list] = {s: [] for s in SIDES}  # their contact points (9,)
        self.exclusion_radius_m = float(pipeline.search.ik_exclusion_radius_m)
        self.n_alternatives = int(pipeline.search.ik_alternatives)
        self._masks: dict[int, tuple[int, object, np.ndarray]] = {}

    @classmethod
    def create(cls, obj, pipeline, description, stages, seed: int = 0, record: bool = False) -> "RobotStages":
        return cls(obj, pipeline, description, stages, seed, record)

    def close(self) -> None:
        """The world stays open for the next query on the same object (see _shared_world)."""

    def to_kin(self, q_model: np.ndarray) -> np.ndarray:
        return self.order.to_kin(q_model)

    def to_model(self, q_kin: np.ndarray) -> np.ndarray:
        return self.order.to_model(q_kin)

    # ------------------------------------------------------------------ IK
    def verify(self, q_kin: np.ndarray, targets: dict[str, SideTargets], sides=SIDES) -> tuple[float, dict]:
        """Largest fingertip error by PyBullet forward kinematics (independent of the solver's model)."""
        pts = self.world.contact_points(self.to_model(q_kin))
        errs = {}
        for s in sides:
            for k, f in enumerate(FINGERS):
                errs[f"{s}_{f}"] = float(np.linalg.norm(pts[(s, f)] - targets[s].points[k]))
        return max(errs.values()), errs

    def collides(self, q_kin: np.ndarray) -> bool:
        return self.world.in_collision(self.to_model(q_kin), allowed_object_links=self.world.touch_links, margin=OBJECT_MARGIN_M)

    def _side_problem(self, side: str, points: np.ndarray, normals: np.ndarray):
        from .robot.ik import SideProblem

        t = SideTargets(side, points, normals)
        return SideProblem(self.kin, t, self.home_kin.copy(), self.ik.config.orientation_weight_m, self.clearance.get(side)), {side: t}

    def _side_config(self, pb, x: np.ndarray) -> np.ndarray:
        """The whole robot (kinematics order) with one hand's joints ``x``, the other at home."""
        cand = self.home_kin.copy()
        cand[pb.dofs] = x
        return cand

    def _check_side(self, side: str, pb, targets, x: np.ndarray) -> tuple[float, str]:
        """PyBullet's verdict on one hand's candidate ``x`` (the other side at home): its worst
        fingertip error and why it is refused ("" when it is taken)."""
        cand = self._side_config(pb, x)
        err, _ = self.verify(cand, targets, sides=(side,))
        if err > VERIFY_TOL_M:
            return err, f"forward-kinematics check {err * 1e3:.1f} mm"
        return err, "in collision" if self.collides(cand) else ""

    def solve_side(self, side: str, points: np.ndarray, normals: np.ndarray, rng: np.random.Generator) -> SideOutcome:
        """One hand's three contacts (the arms share no joint, so each side is its own problem;
        the other side stays at home).  Each candidate of the solver is checked by PyBullet FK
        and for collisions before it is taken."""
        pb, targets = self._side_problem(side, points, normals)
        best, reason = (np.inf, None), "no solution within the solver's budget"
        for x in self.ik.solve(pb, self.home_kin[pb.dofs], rng, world=self.order):
            err, why = self._check_side(side, pb, targets, x)
            if err < best[0]:
                best = (err, x)
            if not why:
                return SideOutcome(True, x, err, pb.iterations, "")
            reason = why
        if best[1] is None:  # nothing met the tolerance: report where the solver got to
            x = pb.best_x if pb.best_x is not None else self.home_kin[pb.dofs]
            best = (self.verify(self._side_config(pb, x), targets, sides=(side,))[0], x)
        return SideOutcome(False, best[1], best[0], pb.iterations, reason)

    def side_alternatives(self, side: str, points: np.ndarray, normals: np.ndarray, taken: np.ndarray,
                          rng: np.random.Generator) -> Iterator[tuple[np.ndarray, int]]:
        """Further solutions of one hand's contacts, checked as :meth:`solve_side` checks them:
        the solver run again from its starts (the analytic solver's are the same, so its
        first solution comes again and is skipped), each one differing from ``taken`` and the
        ones before it by more than ``ALT_DISTINCT_RAD`` in some joint; with the solver's
        iterations so far."""
        pb, targets = self._side_problem(side, points, normals)
        seen = [np.asarray(taken, float)]
        for x in self.ik.solve(pb, self.home_kin[pb.dofs], rng, world=self.order):
            if min(float(np.abs(x - y).max()) for y in seen) <= ALT_DISTINCT_RAD:
                continue
            if not self._check_side(side, pb, targets, x)[1]:
                seen.append(x)
                yield x, pb.iterations

    def side(self, side: str, grasp, k: int, rng: np.random.Generator) -> tuple[SideOutcome, bool]:
        """The side's outcome for the triplet of ``grasp`` (rows 3k..3k+2), cached by its cloud
        indices: a triplet that failed IK fails in every pair it is part of.  Returns
        (outcome, cached)."""
        key = (side, tuple(int(i) for i in grasp.cloud_indices[3 * k : 3 * k + 3]))
        hit = self.side_cache.get(key)
        if hit is not None:
            return hit, True
        out = self.solve_side(side, grasp.points[3 * k : 3 * k + 3], grasp.normals[3 * k : 3 * k + 3], rng)
        self.side_cache[key] = out
        if not out.success:
            self._failed[side].add(key[1])
            self._failed_pts[side].append(np.asarray(grasp.points[3 * k : 3 * k + 3], float).ravel())
        return out, False

    def new_pass(self) -> None:
        """A new pass of the search (a looser sampler): the triplets that failed stay excluded,
        their neighbourhoods no longer (the looser triplets next to them are what it is for)."""
        self._failed_pts = {s: [] for s in SIDES}
        self._masks.clear()

    def excluded(self, triplets, points: np.ndarray | None = None) -> np.ndarray:
        """Bool mask of the rows of ``triplets`` (one hand, one level) whose IK already failed:
        the search skips every pair they are in.  With the cloud's ``points`` and a positive
        ``search.ik_exclusion_radius_m``, so are the triplets each of whose three contacts lies
        within that radius of the same finger's contact in a failed triplet."""
        failed = self._failed[triplets.side]
        hit = self._masks.get(id(triplets))
        if hit is not None and hit[0] == len(failed) and hit[1] is triplets:
            return hit[2]
        mask = np.zeros(len(triplets), dtype=bool)
        if failed:
            mask = np.fromiter((tuple(int(i) for i in row) in failed for row in triplets.idx), bool, len(triplets))
            r = self.exclusion_radius_m
            if r > 0 and points is not None and len(triplets):
                T = points[triplets.idx].reshape(len(triplets), 3, 3)  # (m, finger, xyz)
                F = np.array(self._failed_pts[triplets.side]).reshape(-1, 3, 3)
                d = np.linalg.norm(T[:, None] - F[None], axis=3).max(axis=2)  # (m, failed)
                mask |= (d <= r).any(axis=1)
        self._masks[id(triplets)] = (len(failed), triplets, mask)
        return mask

    def solve_ik(self, grasp, rng: np.random.Generator) -> IKOutcome:
        """Both hands; a side that fails ends the attempt (its best configuration is reported,
        the other side at its solution or at home)."""
        q = self.home_kin.copy()
        iters, fresh = 0, 0
        for k, s in enumerate(SIDES):
            out, cached = self.side(s, grasp, k, rng)
            fresh += not cached
            iters += 0 if cached else out.iterations
            q[self.kin.side_dofs[s]] = out.x
            if not out.success:
                err, errs = self._errors(q, grasp, sides=(s,))
                return IKOutcome(False, self.to_model(q), err, iters, f"{s}: {out.reason}", errs, fresh)
        err, errs = self._errors(q, grasp)
        ok = err <= VERIFY_TOL_M and not self.collides(q)
        return IKOutcome(ok, self.to_model(q), err, iters, "" if ok else "the two arms collide with each other", errs, fresh)

    def _errors(self, q_kin: np.ndarray, grasp, sides=SIDES) -> tuple[float, dict]:
        targets = {s: SideTargets(s, grasp.points[3 * i : 3 * i + 3], grasp.normals[3 * i : 3 * i + 3]) for i, s in enumerate(SIDES)}
        return self.verify(q_kin, targets, sides=sides)

    def try_candidate(self, grasp, result, timings, counts, prog) -> bool:
        t = time.perf_counter()
        rng = np.random.default_rng(self.seed_rng.integers(2**32))
        out = self.solve_ik(grasp, rng)
        timings.ik += (time.perf_counter() - t) * 1e3
        counts["ik_calls"] += out.side_solves
        prev = result.ik
        if out.success or prev is None or (not prev["success"] and out.max_error_m < prev["max_error_m"]):
            result.ik = self.ik_record(out)
            if out.success:
                result.notes.pop("ik", None)
            else:
                result.notes["ik"] = out.reason
        if not out.success:
            return False
        prog.passed("ik")
        if self.motion is None:
            return True
        if self.skip_unheld(grasp, out, result):
            return False
        return self.plan_candidate(grasp, out, result, timings, prog, counts)

    def plan_candidate(self, grasp, out: IKOutcome, result, timings, prog, counts=None, screen: bool = True) -> bool:
        """Plan (and execute) the IK solution ``out`` of ``grasp``; when no path is found, the
        same contacts' other IK solutions (:meth:`alternatives`) before the search moves on
        (a solution is one of the arm's inverse-kinematics branches and hand shapes: another
        may reach the pre-grasp where the first folds the forearm onto the wrist).  With
        ``screen``, an alternative at which the fingertips cannot carry the weight is skipped
        and kept for the fallback, as in :meth:`try_candidate`."""
        ok = self.plan_and_execute(out, result, timings, prog)
        if ok or self.stop or self.n_alternatives <= 0:
            return ok
        rng = np.random.default_rng(self.seed_rng.integers(2**32))
        alts = self.alternatives(grasp, out, rng)
        while True:
            t = time.perf_counter()
            alt = next(alts, None)
            timings.ik += (time.perf_counter() - t) * 1e3
            if alt is None:
                return False
            if counts is not None:
                counts["ik_calls"] += alt.side_solves
            if screen and self.skip_unheld(grasp, alt, result):
                continue
            result.ik = self.ik_record(alt)
            ok = self.plan_and_execute(alt, result, timings, prog)
            if ok or self.stop:
                return ok

    def alternatives(self, grasp, out: IKOutcome, rng: np.random.Generator) -> Iterator[IKOutcome]:
        """Other IK solutions of ``grasp``'s contacts: one hand changed at a time (right, then
        left), up to ``search.ik_alternatives`` per hand, each whole system checked by PyBullet
        FK and for collisions.  ``side_solves`` is 1 on the first of each hand (the solver ran
        again for it), 0 after; ``iterations`` adds the rerun's to those of ``out``."""
        q0 = self.to_kin(out.q)
        for k, s in enumerate(SIDES):
            rows = slice(3 * k, 3 * k + 3)
            dofs = self.kin.side_dofs[s]
            found = self.side_alternatives(s, grasp.points[rows], grasp.normals[rows], q0[dofs], rng)
            rerun = 1
            for x, iters in itertools.islice(found, self.n_alternatives):
                q = q0.copy()
                q[dofs] = x
                err, errs = self._errors(q, grasp)
                if err <= VERIFY_TOL_M and not self.collides(q):
                    yield IKOutcome(True, self.to_model(q), err, out.iterations + iters, "", errs, rerun)
                    rerun = 0

    def plan_and_execute(self, out: IKOutcome, result, timings, prog) -> bool:
        """Plan from home to the IK solution ``out``; execute the plan when asked for."""
        t = time.perf_counter()
        mo = self.motion.plan(out.q, seed=self.seed * 1000 + self.n_plans)
        timings.planning += (time.perf_counter() - t) * 1e3
        self.n_plans += 1
        if mo.success or result.plan is None or not result.plan["success"]:
            result.plan = self.plan_record(mo)
            result.notes["planning"] = mo.reason or f"path of {len(mo.waypoints)} waypoints, {mo.path_length_rad:.2f} rad"
        if not mo.success:
            return False
        prog.passed("planning")
        if self.exec_config is None:
            return True
        return self.execute(mo.waypoints, result, timings, prog)

    def try_fallback(self, result, timings, prog, counts=None):
        """When the search ended without an execution and the holding screen skipped IK
        solutions: plan them in the order of the finger torque they need, least first, and
        execute the first that has a path (its lift is the physical verdict).  Returns its
        grasp (or, when none has a path, the one needing the least torque), None when there was
        none.  (A rare reachable grasp, like the pan's, is not lost because another one's final
        approach collides.)"""
        if self.stop or not self.fallbacks:
            return None
        kept, self.fallbacks = sorted(self.fallbacks, key=lambda f: f[:2]), []
        for _, _, grasp, out in kept:
            result.ik = self.ik_record(out)
            self.plan_candidate(grasp, out, result, timings, prog, counts, screen=False)
            if self.stop:
                return grasp
        _, _, grasp, out = kept[0]
        result.ik = self.ik_record(out)
        return grasp

    def skip_unheld(self, grasp, out: IKOutcome, result) -> bool:
        """With execution asked for and ``screen_holding`` on: True (skip this candidate) when the
        fingertips at the IK solution ``out`` cannot carry the object's weight with the rated
        finger torque (:func:`~toolkit.robot.execution.holding_torque`), at most
        ``screen_max_skips`` times.  The skipped solutions are kept for :meth:`try_fallback`."""
        cfg = self.exec_config
        if cfg is None or not cfg.screen_holding or self.unheld >= cfg.screen_max_skips:
            return False
        tau = self.holding_torque(out.q)
        if tau <= cfg.finger_torque_nm:
            return False
        self.unheld += 1
        self.fallbacks.append((tau, self.unheld, grasp, out))
        result.notes["holding"] = (
            f"{self.unheld} IK solution(s) skipped: the fingertips cannot carry {self.mass_kg:g} kg with "
            f"{cfg.finger_torque_nm:g} N m per finger joint (least needed {min(f[0] for f in self.fallbacks):.2f} N m)"
        )
        return True

    def holding_torque(self, q_model: np.ndarray) -> float:
        """:func:`~toolkit.robot.execution.holding_torque` at ``q_model`` for this object's
        weight and the execution's friction (no least normal force: a necessary condition).
        The last answer is kept: the screen and the execution of the same solution ask twice."""
        from .robot.execution import _Robot, holding_torque

        key = np.asarray(q_model, dtype=float).tobytes()
        if self._held is not None and self._held[0] == key:
            return self._held[1]
        if self._exec_robot is None:
            self._exec_robot = _Robot.create(self.world)
        tau = holding_torque(self._exec_robot, q_model, self.world.object_mesh, self.mass_kg, self.exec_config.mu, 0.0)
        self._held = (key, tau)
        return tau

    def execute(self, waypoints, result, timings, prog) -> bool:
        """Run the planned grasp in physics once; its verdict ends the search (the lift is the
        test of the planned grasp, not a filter on candidates)."""
        from .robot.execution import execute_grasp

        t = time.perf_counter()
        rng = np.random.default_rng(np.random.SeedSequence(self.seed).spawn(4)[3])
        result.holding_torque_nm = self.holding_torque(np.asarray(waypoints)[-1])
        ex = execute_grasp(self.world, np.asarray(waypoints), mass_kg=self.mass_kg, config=self.exec_config,
                           record=self.record, rng=rng)
        timings.execution += (time.perf_counter() - t) * 1e3
        self.stop = True
        self.frames = list(ex.frames)
        result.realtime_factor = float(ex.realtime_factor)
        result.execution = {
            "lifted": bool(ex.lifted),
            "lift_height_m": float(ex.lift_height_m),
            "object_displacement_m": float(ex.object_displacement_m),
            "held_s": float(ex.held_s),
        }
        result.notes["execution"] = (
            f"{ex.reason or ('held' if ex.lifted else 'dropped')}; grip {ex.grip_force_min_n:.1f}-{ex.grip_force_max_n:.1f} N, "
            f"{ex.realtime_factor:.1f}x real time"
        )
        if ex.lifted:
            prog.passed("execution")
        return bool(ex.lifted)

    def plan_record(self, mo) -> dict:
        return {
            "planner": self.planner.strategy_name,
            "success": bool(mo.success),
            "joint_names": list(self.model.joint_names),
            "waypoints": [[float(v) for v in w] for w in mo.waypoints],
        }

    def ik_record(self, out: IKOutcome) -> dict:
        m = self.model
        return {
            "solver": self.ik.strategy_name,
            "success": bool(out.success),
            "urdf": urdf_relative_path(),
            "joint_names": list(m.joint_names),
            "q": [float(v) for v in out.q],
            "fingertip_links": {f"{s}_{f}": m.contact_links[s][f] for s in SIDES for f in FINGERS},
            "max_error_m": float(out.max_error_m),
            "iterations": int(out.iterations),
        }
