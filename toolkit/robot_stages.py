"""The robot stages of a query (Algorithm 3 lines 9-11): whole-system IK on each force-closure
candidate, verified by PyBullet forward kinematics and collision queries.

The contact search hands candidates over one at a time (``try_candidate``); a candidate whose
IK fails lets the search go on to the next pair.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .errors import ConfigError
from .robot.description import FINGERS, SIDES, RobotDescription
from .robot.ik import IKWorld
from .robot.kinematics import Kinematics, SideTargets, load_kinematics
from .robot.urdf import load_robot_model, urdf_relative_path

VERIFY_TOL_M = 0.005  # no IK success is reported with a fingertip further than this from its contact
OBJECT_MARGIN_M = 0.003  # links not allowed to touch stay this far from the object
RING_TUCKED = np.array([0.0, 1.45, 1.5, 1.2])  # ring finger curled into the palm, out of the way


@dataclass
class IKOutcome:
    success: bool
    q: np.ndarray  # RobotModel order
    max_error_m: float
    iterations: int
    reason: str = ""
    errors_m: dict = field(default_factory=dict)


class RobotStages:
    """Owns the PyBullet world of one query and runs the robot stages on candidates."""

    def __init__(self, obj, pipeline, description: RobotDescription, stages: tuple[str, ...], seed: int = 0):
        from .robot.world import World

        for st in stages[2:]:
            raise ConfigError(f"stage {st!r} (motion planning / execution) is not available in this version; use --stages ik")
        self.stages = stages
        self.ik = pipeline.build("ik")
        self.model = load_robot_model()
        self.kin: Kinematics = load_kinematics()
        self.world = World(self.model)
        self.order = IKWorld.create(self.world, self.model, self.kin)
        if obj.mesh is None:
            raise ConfigError(f"{obj.source}: IK needs a mesh for collision checking; point-cloud files support --stages contacts only")
        self.world.load_object(obj.mesh)
        self.home_kin = self.to_kin(self.model.home)
        for s in SIDES:
            self.home_kin[self.kin.ring_dofs[s]] = np.clip(RING_TUCKED, self.kin.lower[self.kin.ring_dofs[s]], self.kin.upper[self.kin.ring_dofs[s]])
        self.seed_rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(3)[2])

    @classmethod
    def create(cls, obj, pipeline, description, stages, seed: int = 0) -> "RobotStages":
        return cls(obj, pipeline, description, stages, seed)

    def close(self) -> None:
        self.world.close()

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

    def solve_ik(self, grasp, rng: np.random.Generator) -> IKOutcome:
        """Both hands, one after the other (the arms share no joint); each candidate of the solver
        is checked by PyBullet FK and for collisions before it is taken."""
        from .robot.ik import SideProblem

        targets = {
            s: SideTargets(s, grasp.points[3 * i : 3 * i + 3], grasp.normals[3 * i : 3 * i + 3]) for i, s in enumerate(SIDES)
        }
        q = self.home_kin.copy()
        iters = 0
        for s in SIDES:
            pb = SideProblem(self.kin, targets[s], q.copy(), self.ik.config.orientation_weight_m)
            best, reason, found = (np.inf, None), f"{s}: no solution within the solver's budget", False
            for x in self.ik.solve(pb, self.home_kin[pb.dofs], rng, world=self.order):
                cand = q.copy()
                cand[pb.dofs] = x
                err, _ = self.verify(cand, targets, sides=(s,))
                if err < best[0]:
                    best = (err, x)
                if err > VERIFY_TOL_M:
                    reason = f"{s}: forward-kinematics check {err * 1e3:.1f} mm"
                elif self.collides(cand):
                    reason = f"{s}: in collision"
                else:
                    q, found = cand, True
                    break
            iters += pb.iterations
            if not found:
                if best[1] is None:  # nothing met the tolerance: report where the solver got to
                    best = (None, pb.best_x if pb.best_x is not None else self.home_kin[pb.dofs])
                q[pb.dofs] = best[1]
                err, errs = self.verify(q, targets)
                return IKOutcome(False, self.to_model(q), err, iters, reason, errs)
        err, errs = self.verify(q, targets)
        ok = err <= VERIFY_TOL_M and not self.collides(q)
        return IKOutcome(ok, self.to_model(q), err, iters, "" if ok else "the two arms collide with each other", errs)

    def try_candidate(self, grasp, result, timings, counts, prog) -> bool:
        t = time.perf_counter()
        rng = np.random.default_rng(self.seed_rng.integers(2**32))
        out = self.solve_ik(grasp, rng)
        timings.ik += (time.perf_counter() - t) * 1e3
        counts["ik_calls"] += 1
        prev = result.ik
        if out.success or prev is None or (not prev["success"] and out.max_error_m < prev["max_error_m"]):
            result.ik = self.ik_record(out)
        if out.success:
            prog.passed("ik")
        return out.success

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
