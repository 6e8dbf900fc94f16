"""From the home configuration to the grasp: the motion the planners are asked for.

The path of a grasp has four parts (both arms move at once):

1. at home, the fingers change from their home shape to the pre-grasp opening (each used
   finger turned back from its contact by up to ``open_rad``; the ring finger stays tucked);
2. the two arms, fingers held open, from home to the pre-grasp pose: each palm
   ``retreat_m`` back from its contacts.  This is the planner's problem, in the 12 arm
   joints, with every link kept clear of the object, the table and each other.  Its via
   points are the pre-grasp with both palms raised by ``via_lift_m``: planners that try
   straight lines first try home -> raised -> pre-grasp too (the hands come down onto the
   object instead of sweeping the fingers along the table);
3. the final approach, a straight joint-space line to the grasp pose, fingers open;
4. the fingers close onto the contacts.

Only in parts 3 and 4 may the touching phalanges meet the object.  Every segment of the
assembled path is re-checked so that no link moves more than 1 cm between two checks.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from ..failures import Failure
from ..planning.base import PlanProblem
from ..planning.path import path_length, recheck
from ..tolerances import APPROACH_MARGIN_M, TRANSIT_MARGIN_M, TRANSIT_SUPPORT_MARGIN_M
from .description import SIDES
from .kinematics import RobotJoints
from .pregrasp import palm_lift_waypoints, pregrasp_candidates


class MotionConfig(BaseModel):
    """How the grasp is approached (the ``motion:`` parameters of a planner block are not
    these: they belong to the robot stage and have defaults that suit the Allegro hand)."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    retreat_m: float = Field(0.05, ge=0.0, le=0.3, description="pre-grasp palm distance back from the grasp")
    open_rad: float = Field(0.35, ge=0.0, le=1.0, description="fingers turned back from the surface for the approach")
    recheck_step_m: float = Field(0.01, gt=0, description="largest link motion between two checks of the path")
    via_lift_m: tuple[float, ...] = Field(
        (0.2, 0.1), description="via points of the transit: the pre-grasp with both palms raised this much (m), in order"
    )


@dataclass
class MotionOutcome:
    success: bool
    waypoints: np.ndarray  # (k, n) RobotModel order; first = home, last = grasp
    reason: str = ""
    planning_ms: float = 0.0
    n_checks: int = 0
    path_length_rad: float = 0.0
    failure: Failure | None = None


class GraspMotion:
    """Builds and checks the approach of one grasp with a planner strategy (``joints``: the
    kinematics the displacement and the palm poses are computed with)."""

    def __init__(self, world, joints: RobotJoints, planner, config: MotionConfig | None = None):
        self.world, self.joints = world, joints
        self.model, self.kin = joints.model, joints.kin
        model, kin = self.model, self.kin
        self.planner = planner
        self.config = config or MotionConfig()
        self.arm_idx = np.concatenate([model.indices(model.arm_joints[s]) for s in SIDES])
        frames = []
        m = kin.model
        for s in SIDES:
            for n in ("upper_arm_link", "forearm_link", "wrist_1_link", "wrist_2_link", "wrist_3_link", "palm_link"):
                frames.append(m.getFrameId(f"{s}_{n}"))
            for k in (3, 7, 11, 15):
                frames.append(m.getFrameId(f"{s}_link_{k}.0_tip"))
        self._disp_frames = [int(f) for f in frames]
        self._fk_memo: dict[bytes, np.ndarray] = {}
        self._arm_pairs = world.moving_pairs(self.arm_idx)
        self.checks = 0

    # ------------------------------------------------------------------ checks
    def valid_transit(self, q_model: np.ndarray) -> bool:
        self.checks += 1
        return not self.world.in_collision(q_model, margin=TRANSIT_MARGIN_M, support_margin=TRANSIT_SUPPORT_MARGIN_M)

    def valid_approach(self, q_model: np.ndarray) -> bool:
        self.checks += 1
        return not self.world.in_collision(q_model, allowed_object_links=self.world.touch_links, margin=APPROACH_MARGIN_M)

    def _points(self, q_model: np.ndarray) -> np.ndarray:
        """Positions of the displacement frames; the last two configurations are remembered
        (the re-check measures consecutive pairs)."""
        key = np.asarray(q_model, float).tobytes()
        hit = self._fk_memo.get(key)
        if hit is not None:
            return hit
        self.kin.update(self.joints.to_kin(q_model))
        oMf = self.kin.data.oMf
        pts = np.array([oMf[f].translation for f in self._disp_frames])
        if len(self._fk_memo) >= 2:
            self._fk_memo.pop(next(iter(self._fk_memo)))
        self._fk_memo[key] = pts
        return pts

    def displacement(self, qa: np.ndarray, qb: np.ndarray) -> float:
        """Largest motion (m) of the arm links, palms and fingertips between two configurations."""
        return float(np.linalg.norm(self._points(qa) - self._points(qb), axis=1).max())

    # ------------------------------------------------------------------ poses
    def raised(self, q_pre: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, ...]:
        """Arm joints of ``q_pre`` with both palms raised by each of ``via_lift_m`` (orientation
        kept, damped least squares), those within the joint limits."""
        out = []
        for dz in self.config.via_lift_m:
            x = palm_lift_waypoints(self.joints, q_pre, dz, step_m=0.02)[-1][self.arm_idx]
            if np.all((x >= lo) & (x <= hi)):
                out.append(x)
        return tuple(out)

    # ------------------------------------------------------------------ the path
    def plan(self, q_grasp: np.ndarray, seed: int = 0) -> MotionOutcome:
        t0 = time.perf_counter()
        self.checks = 0
        home = self.model.home.copy()
        q_grasp = np.asarray(q_grasp, float)
        q_home_open = home.copy()
        fing = np.setdiff1d(np.arange(len(home)), self.arm_idx)

        def fail(failure: Failure, reason: str, wp=None) -> MotionOutcome:
            return MotionOutcome(False, np.asarray(wp if wp is not None else [home]), reason,
                                 (time.perf_counter() - t0) * 1e3, self.checks, failure=failure)

        # the approach first (cheap, and where most grasps fail): the pre-grasp candidates
        # open the fingers away from the surface (widest first) and back the palms off; the
        # first whose straight final approach and finger opening at home are clear is taken
        step = self.config.recheck_step_m
        q_pre = q_open = None
        failure, reason = Failure.NO_PREGRASP, "no collision-free pre-grasp pose (palm retreat)"
        opens = (self.config.open_rad, 0.5 * self.config.open_rad, 0.0)
        for q_try, q_o in pregrasp_candidates(self.world, self.joints, q_grasp, opens, self.config.retreat_m):
            if not self.valid_transit(q_try):
                continue
            if not recheck(np.stack([q_try, q_o, q_grasp]), self.valid_approach, self.displacement, step).ok:
                failure, reason = Failure.APPROACH_COLLIDES, "the final approach to the grasp collides"
                continue
            q_home_open[fing] = q_o[fing]  # the fingers take the pre-grasp opening at home
            if not recheck(np.stack([home, q_home_open]), self.valid_transit, self.displacement, step).ok:
                failure, reason = Failure.FINGERS_CANNOT_OPEN, "the fingers cannot open at home without a collision"
                continue
            q_pre, q_open = q_try, q_o
            break
        if q_pre is None:
            return fail(failure, reason)
        lo, hi = self.model.lower[self.arm_idx], self.model.upper[self.arm_idx]

        def valid_arms(x: np.ndarray) -> bool:
            # the fingers are held at q_home_open, checked whole above: only the pairs the arm
            # joints move need checking
            q = q_home_open.copy()
            q[self.arm_idx] = x
            self.checks += 1
            return not self.world.in_collision(q, margin=TRANSIT_MARGIN_M, pairs=self._arm_pairs, support_margin=TRANSIT_SUPPORT_MARGIN_M)

        def disp_arms(a: np.ndarray, b: np.ndarray) -> float:
            qa, qb = q_home_open.copy(), q_home_open.copy()
            qa[self.arm_idx], qb[self.arm_idx] = a, b
            return self.displacement(qa, qb)

        problem = PlanProblem(
            start=q_home_open[self.arm_idx], goal=q_pre[self.arm_idx], lower=lo, upper=hi,
            is_valid=valid_arms, seed=int(seed), displacement=disp_arms,
            via=lambda: self.raised(q_pre, lo, hi),  # computed only if the straight line is blocked
        )
        res = self.planner.plan(problem)
        transit = np.repeat(q_home_open[None], len(res.waypoints), axis=0)
        transit[:, self.arm_idx] = res.waypoints
        if not res.success:
            return fail(Failure.NO_TRANSIT, f"transit: {res.reason}", np.vstack([home[None], transit]))
        wp = np.vstack([home[None], transit, q_open[None], q_grasp[None]])
        diffs = np.abs(np.diff(wp, axis=0)).sum(axis=1)
        keep = np.concatenate([[True], diffs > 1e-12])  # drop repeated configurations
        wp = wp[keep]
        length = path_length(wp)
        return MotionOutcome(True, wp, "", (time.perf_counter() - t0) * 1e3, self.checks, length)
