"""Whole-system IK solvers: put each fingertip contact link on its contact, pad facing in.

Each solver works per side (the arms share no joint) on a :class:`SideProblem`
(18 DOF: arm 6 + thumb, index, middle) and yields candidate configurations that meet
the tolerance by its own kinematics; the IK stage verifies every candidate with
PyBullet's forward kinematics and collision queries and asks for the next one when it
fails (restarts).  Registered strategies:

* ``transpose`` — Jacobian transpose (the paper's method), Buss's step length.
* ``dls`` — damped least squares with joint-limit clamping and random restarts.
* ``pybullet`` — PyBullet's ``calculateInverseKinematics2`` on the six contact links.
* ``analytic`` — palm pose fitted to the contacts (Kabsch on a hand pre-shape), the
  eight analytic UR5 solutions for it (``ur-analytic-ik``), then Levenberg-Marquardt
  on all 18 joints from each: few iterations from a near start.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from pydantic import Field

from ..errors import ConfigError
from .families import IK
from ..linalg import damped_step, pose, skew
from ..registry import Strategy, StrategyConfig
from ..tolerances import IK_CLEARANCE_TOL_M
from .description import FINGERS
from .kinematics import JointOrder, Kinematics, SideTargets, joint_permutation
from .ur5 import ur_frames, wrap_all


class IKConfig(StrategyConfig):
    tolerance_m: float = Field(0.003, gt=0, le=0.005, description="solve each fingertip to within this distance")
    max_pad_angle_deg: float = Field(50.0, gt=0, le=90, description="pad normal vs inward surface normal")
    orientation_weight_m: float = Field(0.02, ge=0, description="metres of residual per radian of pad misalignment")
    max_restarts: int = Field(30, ge=1, description="starts per side")
    time_budget_s: float = Field(2.0, gt=0, description="per side and query")
    avoid_collisions: bool = Field(
        True, description="keep the hand and wrist out of the object and the table while solving (spheres on a distance grid)"
    )
    clearance_m: float = Field(0.004, ge=0, le=0.05, description="gap those spheres keep (the PyBullet check keeps 3 mm)")
    give_up_after: int = Field(
        0, ge=0, description="after this many starts without a solution, stop when no start came within give_up_error_m "
        "(0: never; every start up to max_restarts is tried)"
    )
    give_up_error_m: float = Field(0.01, gt=0, description="worst fingertip error of a start that is worth going on for")


@dataclass
class SideProblem:
    kin: Kinematics
    targets: SideTargets
    q_base: np.ndarray  # full configuration the side's joints are written into (ring tucked)
    w_ori: float
    clearance: object = None  # toolkit.robot.clearance.Clearance: keep the hand out of the object and table
    iterations: int = 0
    best_x: np.ndarray | None = None  # lowest worst-fingertip error seen (for failure reports)
    best_err: float = np.inf

    def __post_init__(self):
        self.side = self.targets.side
        self.dofs = self.kin.side_dofs[self.side]
        self.fids = [self.kin.frames[(self.side, f)] for f in FINGERS]
        self.inward = -self.targets.normals / np.linalg.norm(self.targets.normals, axis=1, keepdims=True)
        self.lo = self.kin.lower[self.dofs]
        self.hi = self.kin.upper[self.dofs]
        self._errors_of: tuple = (None, None)  # (x.tobytes(), errors(x)) of the last call

    def full(self, x: np.ndarray) -> np.ndarray:
        q = self.q_base.copy()
        q[self.dofs] = x
        return q

    def residual(self, x: np.ndarray, jac: bool = True):
        """r (18,) = [p_i - t_i (9); w (z_i - d_i) (9)] and J (18, 18) over the side's joints."""
        kin = self.kin
        kin.update(self.full(x), jacobians=jac)
        self.iterations += 1
        oMf = kin.data.oMf
        M = np.array([oMf[f].homogeneous for f in self.fids])  # (3, 4, 4)
        Z = M[:, :3, 2]
        # pad error z - d: zero only when the pad faces into the surface (z x d would also
        # vanish with the pad facing out, a spurious minimum the solvers would fall into)
        r = np.empty(18)
        r[:9] = (M[:, :3, 3] - self.targets.points).ravel()
        r[9:] = (self.w_ori * (Z - self.inward)).ravel()
        rc, Jc = self.clearance.residual(self.dofs, jac) if self.clearance is not None else (None, None)
        if rc is not None and len(rc):
            r = np.concatenate([r, rc])
        if not jac:
            return r, None
        Jf = np.array([kin.frame_jacobian(fid) for fid in self.fids])[:, :, self.dofs]  # (3 fingers, 6, n)
        J = np.empty((18, len(self.dofs)))
        J[:9] = Jf[:, :3].reshape(9, -1)
        # d/dt (z - d) = w x z = -[z]x w: per finger, -w_ori [z]x Jw
        J[9:] = (skew((-self.w_ori) * Z) @ Jf[:, 3:]).reshape(9, -1)
        if Jc is not None and len(Jc):
            J = np.vstack([J, Jc])
        return r, J

    def clear(self, r: np.ndarray) -> bool:
        """No clearance row of the residual ``r`` is violated by more than 1.5 mm."""
        return len(r) <= 18 or float(r[18:].max()) < IK_CLEARANCE_TOL_M * (self.clearance.weight if self.clearance else 1.0)

    def errors(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(position error per finger (3,) m, pad angle per finger (3,) degrees).  The last
        answer is kept: a solver's convergence test, :meth:`note` and :meth:`ok` ask for the
        same x in turn."""
        key = x.tobytes()
        if key == self._errors_of[0]:
            return self._errors_of[1]
        self._errors_of = (key, self._errors(x))
        return self._errors_of[1]

    def _errors(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        self.kin.update(self.full(x))
        oMf = self.kin.data.oMf
        M = np.array([oMf[f].homogeneous for f in self.fids])  # (3, 4, 4)
        P, Z = M[:, :3, 3], M[:, :3, 2]
        pe = np.sqrt(((P - self.targets.points) ** 2).sum(axis=1))
        return pe, np.degrees(np.arccos(np.clip((Z * self.inward).sum(axis=1), -1.0, 1.0)))

    def note(self, x: np.ndarray) -> None:
        e = float(self.errors(x)[0].max())
        if e < self.best_err:
            self.best_err, self.best_x = e, x.copy()

    def ok(self, x: np.ndarray, cfg: IKConfig) -> bool:
        pe, ang = self.errors(x)
        return bool(pe.max() <= cfg.tolerance_m and ang.max() <= cfg.max_pad_angle_deg)


@dataclass
class IKWorld(JointOrder):
    """What a solver may use of the simulator: the PyBullet world, the robot model, and the
    mapping between the model's joint order (World, JSON) and the kinematics' order."""

    world: object  # toolkit.robot.world.World
    model: object  # toolkit.robot.urdf.RobotModel
    perm: np.ndarray  # model joint i is kinematics index perm[i]
    _arm_pairs: dict = field(default_factory=dict, repr=False)  # arm dofs -> world self-pair indices

    @classmethod
    def create(cls, world, model, kin: Kinematics) -> "IKWorld":
        return cls(world, model, joint_permutation(kin, model.joint_names))

    def arm_collides(self, pb: "SideProblem", x: np.ndarray) -> bool:
        """Self-collision of the robot with the side's arm joints at ``x[:6]`` and its fingers
        as in ``pb.q_base`` (PyBullet): the arm folding onto itself or the other arm.  Only the
        pairs those six joints move are checked (not those inside the hand, or of the other arm)."""
        q = pb.q_base.copy()
        q[pb.dofs[:6]] = x[:6]
        self.world.set_q(self.to_model(q))
        return bool(self.world.self_collisions(0.0, first=True, pairs=self.arm_pairs(pb.dofs[:6])))

    def arm_pairs(self, arm_dofs: np.ndarray) -> np.ndarray:
        """Indices into the world's self pairs moved by the kinematics joints ``arm_dofs``."""
        key = tuple(int(i) for i in arm_dofs)
        if key not in self._arm_pairs:
            self._arm_pairs[key] = self.world.moving_pairs(np.flatnonzero(np.isin(self.perm, arm_dofs)))
        return self._arm_pairs[key]


class _Solver(Strategy):
    """Restarts over :meth:`starts`, each descended by :meth:`descend`."""

    def starts(self, pb: SideProblem, x_home: np.ndarray, rng: np.random.Generator, world=None) -> Iterator[np.ndarray]:
        """Home first, then random perturbations of it (arm) and random finger joints."""
        yield x_home.copy()
        span = pb.hi - pb.lo
        while True:
            x = x_home.copy()
            x[:6] += rng.normal(scale=0.6, size=6)
            x[6:] = pb.lo[6:] + rng.uniform(0.1, 0.6, size=len(x) - 6) * span[6:]
            yield np.clip(x, pb.lo, pb.hi)

    def solve(self, pb: SideProblem, x_home: np.ndarray, rng: np.random.Generator, world=None) -> Iterator[np.ndarray]:
        """Candidates meeting the tolerance by the solver's kinematics, one per successful start.
        ``world`` (the robot stages) is there for solvers that need the simulator."""
        cfg = self.config
        deadline = time.perf_counter() + cfg.time_budget_s
        n_starts = self.max_starts()
        for k, x0 in enumerate(self.starts(pb, x_home, rng, world)):
            if k >= n_starts or time.perf_counter() > deadline:
                return
            if cfg.give_up_after and k >= cfg.give_up_after and pb.best_err > cfg.give_up_error_m:
                return  # the starts so far all ended far off: the contacts are out of reach
            x = self.descend(pb, x0, deadline)
            if x is None:
                continue
            pb.note(x)
            if pb.ok(x, self.config):
                yield x

    def max_starts(self) -> int:
        return self.config.max_restarts

    def descend(self, pb: SideProblem, x0: np.ndarray, deadline: float) -> np.ndarray | None:
        raise NotImplementedError


@IK.register("transpose")
class JacobianTranspose(_Solver):
    """The paper's Jacobian transpose: dq = alpha J^T e, alpha = <e, JJ^T e> / |JJ^T e|^2 (Buss)."""

    class Config(IKConfig):
        name: Literal["transpose"] = "transpose"
        max_iterations: int = Field(3000, ge=1)
        max_restarts: int = Field(5, ge=1, description="starts per side")
        time_budget_s: float = Field(5.0, gt=0, description="per side and query")

    def descend(self, pb, x0, deadline):
        x = x0.copy()
        tol = 0.5 * self.config.tolerance_m
        for it in range(self.config.max_iterations):
            r, J = pb.residual(x)
            if np.abs(r[:9]).max() < tol / np.sqrt(3) and it % 10 == 0 and pb.clear(r) and pb.ok(x, self.config):
                return x
            g = J.T @ r
            Jg = J @ g
            den = Jg @ Jg
            if den < 1e-16:
                break
            alpha = (r @ Jg) / den
            step = alpha * g
            n = np.abs(step).max()
            if n > 0.2:
                step *= 0.2 / n
            x = np.clip(x - step, pb.lo, pb.hi)
            if it % 50 == 0 and time.perf_counter() > deadline:
                break
        return x


def _dls_descend(pb: SideProblem, x0, deadline, iters: int, lam0: float, cfg, lm: bool):
    """Damped least squares (fixed damping) or Levenberg-Marquardt (adaptive damping); stops
    at the first iterate that meets the tolerance with the clearance kept (the clearance rows
    and the contacts pull against each other near the surface, so the fingertip error rarely
    falls far below the tolerance: going on would spend the iterations for a millimetre)."""
    x = x0.copy()
    lam = lam0
    r, J = pb.residual(x)
    cost = r @ r
    cost_before = np.inf  # the cost PROGRESS_WINDOW iterations ago
    best = np.empty(iters + 1)  # best[k]: the lowest worst-fingertip error of the first k + 1 evaluations
    best[0] = _tip_error(r)
    for it in range(iters):
        # every coordinate within the tolerance is necessary for the distance to be: cheap to test first
        if np.abs(r[:9]).max() <= cfg.tolerance_m and pb.clear(r) and pb.ok(x, cfg):
            return x
        xn = np.clip(x - damped_step(J, r, lam), pb.lo, pb.hi)
        rn, Jn = pb.residual(xn)
        cn = rn @ rn
        best[it + 1] = min(best[it], _tip_error(rn))
        if not lm or cn < cost:
            x, r, J, cost = xn, rn, Jn, cn
            if lm:
                lam = max(lam * 0.5, 1e-4)
        else:
            lam = min(lam * 4.0, 10.0)
        if it % 20 == 0 and time.perf_counter() > deadline:
            break
        if it == STALL_ITERATIONS and np.abs(r[:9]).max() > STALL_ERROR_M:
            break  # far off after this many steps: a new start pays more than going on
        if it % PROGRESS_WINDOW == PROGRESS_WINDOW - 1:
            if cost > PROGRESS_RATIO * cost_before:
                break  # a local minimum (limits, clearance): it would use up its iterations there
            cost_before = cost
        k = it + 1
        if k >= TIP_WINDOW and best[k] > cfg.tolerance_m and best[k] > TIP_RATIO * best[k - TIP_WINDOW]:
            break  # the fingertips stopped closing in: the clearance or the limits hold them off
    return x


def _tip_error(r: np.ndarray) -> float:
    """The worst fingertip's distance from its contact, from a residual's first nine rows."""
    e = r[:9]
    return float(np.sqrt(max(e[0] ** 2 + e[1] ** 2 + e[2] ** 2, e[3] ** 2 + e[4] ** 2 + e[5] ** 2, e[6] ** 2 + e[7] ** 2 + e[8] ** 2)))


STALL_ITERATIONS = 25
STALL_ERROR_M = 0.02
#: a descent whose cost fell by less than 2% over the last 15 iterations stops
PROGRESS_WINDOW = 15
PROGRESS_RATIO = 0.98
#: a descent whose best fingertip error fell by less than 2% over its last 8 evaluations stops
TIP_WINDOW = 8
TIP_RATIO = 0.98


class _NumericStarts(_Solver):
    """Starts for the numerical solvers: for each pre-shape, the arm is first moved by damped
    least squares (arm joints only, 6-D pose task) to the fitted palm pose; then random
    restarts around home."""

    def starts(self, pb, x_home, rng, world=None):
        for fingers, goal in palm_goals(pb):
            x = x_home.copy()
            x[6:] = fingers
            yield _arm_to_pose(pb, x, goal, self.config.damping)
        yield from super().starts(pb, x_home, rng, world)


def _arm_to_pose(pb: SideProblem, x: np.ndarray, goal: np.ndarray, lam: float, iters: int = 60) -> np.ndarray:
    kin = pb.kin
    fid = kin.wrist_frames[pb.side]
    arm = kin.arm_dofs[pb.side]
    x = x.copy()
    for _ in range(iters):
        kin.update(pb.full(x), jacobians=True)
        pb.iterations += 1
        p, R = kin.frame_pose(fid)
        e_p = p - goal[:3, 3]
        Re = R @ goal[:3, :3].T  # rotation from goal to current
        e_o = 0.5 * np.array([Re[2, 1] - Re[1, 2], Re[0, 2] - Re[2, 0], Re[1, 0] - Re[0, 1]])
        e = np.concatenate([e_p, e_o])
        if np.abs(e_p).max() < 1e-3 and np.abs(e_o).max() < 1e-2:
            break
        J = kin.frame_jacobian(fid)[:, arm]
        x[:6] = np.clip(x[:6] - damped_step(J, e, lam), pb.lo[:6], pb.hi[:6])
    return x


@IK.register("dls")
class DampedLeastSquares(_NumericStarts):
    """Damped least squares dq = J^T (J J^T + lambda^2 I)^-1 e, joints clamped to their limits;
    starts from the palm pose fitted to the contacts (reached numerically), then random restarts."""

    class Config(IKConfig):
        name: Literal["dls"] = "dls"
        damping: float = Field(0.05, gt=0)
        max_iterations: int = Field(150, ge=1)

    def descend(self, pb, x0, deadline):
        return _dls_descend(pb, x0, deadline, self.config.max_iterations, self.config.damping, self.config, lm=False)


@IK.register("lm")
class LevenbergMarquardt(_NumericStarts):
    """Levenberg-Marquardt (adaptive damping, a step is kept only if it lowers the residual),
    joints clamped; the same starts as dls."""

    class Config(IKConfig):
        name: Literal["lm"] = "lm"
        damping: float = Field(0.05, gt=0, description="initial damping")
        max_iterations: int = Field(100, ge=1)

    def descend(self, pb, x0, deadline):
        return _dls_descend(pb, x0, deadline, self.config.max_iterations, self.config.damping, self.config, lm=True)


# Hand pre-shapes for the palm fit: (thumb j12..15, index j0..3, middle j4..7), radians
def _preshape_grid() -> tuple:
    """Hand pre-shapes for the palm fit: (thumb j12..15, index j0..3, middle j4..7), radians.

    A small grid over thumb opposition (j12), thumb flexion and finger flexion, index and
    middle spread a little apart; every query fits all of them and tries the best-fitting first."""
    out = []
    for j12 in (0.7, 1.05, 1.4):
        for tf in (0.2, 0.6):
            for ff in (0.2, 0.5, 0.8):
                thumb = (j12, tf, tf + 0.1, tf + 0.2)
                out.append((thumb, (0.1, ff, ff + 0.1, ff), (-0.1, ff, ff + 0.1, ff)))
    return tuple(out)


PRESHAPES = _preshape_grid()
PAD_LEVER_M = 0.03  # pad normals enter the palm fit as points this far along them


def kabsch(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """R, t minimising sum |R a_i + t - b_i|^2 (proper rotation)."""
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    H = (a - ca).T @ (b - cb)
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    return R, cb - R @ ca


@IK.register("analytic")
class AnalyticPalmLM(_Solver):
    """Palm pose fitted to the three contacts (Kabsch on a hand pre-shape, pads included),
    the 8 analytic UR5 solutions for that palm pose (ur-analytic-ik), then Levenberg-Marquardt
    on all 18 joints from each, nearest to home first."""

    class Config(IKConfig):
        name: Literal["analytic"] = "analytic"
        damping: float = Field(0.02, gt=0, description="initial LM damping")
        max_iterations: int = Field(60, ge=1, description="LM iterations per start")
        database_matches: int = Field(
            16, ge=0, description="hand shapes from the fingertip-triangle database tried first (0: the pre-shape grid only)"
        )
        arm_solutions: int = Field(2, ge=1, le=8, description="analytic arm solutions tried per palm pose, nearest home first")
        arm_precheck: Literal["always", "after_first", "never"] = Field(
            "after_first",
            description="skip analytic arm solutions that fold onto themselves before LM (a PyBullet self-collision query "
            "per start): for every start, for all but a side's first (most often the answer; the stage's "
            "check of the candidate catches a folded one, and it is not counted in max_restarts), or never",
        )
        max_restarts: int = Field(10, ge=1, description="starts per side")
        time_budget_s: float = Field(1.0, gt=0, description="per side and query")
        # Most solutions come from the first starts (the best-fitting palm goals); a side whose
        # first three starts all end more than 1 cm off rarely has one further down the list
        give_up_after: int = Field(3, ge=0, description=IKConfig.model_fields["give_up_after"].description)

    def starts(self, pb: SideProblem, x_home: np.ndarray, rng: np.random.Generator, world=None) -> Iterator[np.ndarray]:
        import ur_analytic_ik

        Xi, Yi = ur_frames(pb.kin, pb.side, inverse=True)
        check = world is not None and self.config.arm_precheck != "never"
        first = self.config.arm_precheck == "after_first"  # the first start goes unchecked
        for fingers, T_w3_goal in hand_goals(pb, self.config.database_matches):
            sols = ur_analytic_ik.ur5.inverse_kinematics(Xi @ T_w3_goal @ Yi)
            if len(sols) == 0:
                continue
            cands = wrap_all(np.asarray(sols, float).reshape(-1, 6), pb.lo[:6], pb.hi[:6], x_home[:6])
            cands = cands[np.argsort(np.abs(cands - x_home[:6]).sum(axis=1), kind="stable")]
            n = 0
            for qa in cands:
                x = np.concatenate([qa, fingers])
                if check and not first and world.arm_collides(pb, x):
                    continue  # the arm folds onto itself: LM would not undo that
                first = False
                yield x
                n += 1
                if n >= self.config.arm_solutions:
                    break

    def max_starts(self) -> int:
        # an unchecked first start is extra: the checked starts that follow are as many as
        # with every start checked, so no start that 'always' would try is lost
        return self.config.max_restarts + (self.config.arm_precheck == "after_first")

    def descend(self, pb, x0, deadline):
        return _dls_descend(pb, x0, deadline, self.config.max_iterations, self.config.damping, self.config, lm=True)


def hand_goals(pb: SideProblem, k: int) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """Palm goals from the ``k`` database shapes nearest to the contacts and from the
    pre-shape grid, as (finger joints (12,), wrist_3 pose (4,4)), best first: by the Kabsch
    residual plus how deep the palm and wrist would sit in the object or table."""
    from .handdb import hand_database

    db = hand_database(pb.kin.urdf, pb.side)
    _, ix = db.nearest(pb.targets.points, pb.inward, k) if k > 0 else (None, [])
    palm_to_w3 = _palm_to_wrist3(pb.kin, pb.side)
    b = np.vstack([pb.targets.points, pb.targets.points + PAD_LEVER_M * pb.inward])
    pre_fingers, pre_points = _preshape_arrays(pb.kin, pb.side)
    fingers = np.concatenate([db.fingers[ix], pre_fingers])
    A = np.concatenate([np.concatenate([db.points[ix], db.points[ix] + PAD_LEVER_M * db.pads[ix]], axis=1), pre_points])
    R, t = kabsch_batch(A, b)  # (m, 3, 3), (m, 3): palm poses in the world
    fitted = np.matmul(A, R.transpose(0, 2, 1)) + t[:, None]
    score = ((fitted - b) ** 2).sum(axis=(1, 2))
    if pb.clearance is not None:
        score = score + PENETRATION_WEIGHT * pb.clearance.rigid_penetration_batch(R, t) ** 2
    for n in np.lexsort((np.arange(len(A)), score)):
        yield np.clip(fingers[n], pb.lo[6:], pb.hi[6:]), pose(t[n], R[n]) @ palm_to_w3


def _horn_maps() -> tuple[np.ndarray, np.ndarray]:
    """Constant linear maps of Horn's quaternion method: the cross-covariance H (9,) to the
    symmetric 4 x 4 matrix N (16,) whose top eigenvector is the rotation's unit quaternion
    (w, x, y, z), and that quaternion's outer product q q^T (16,) to the rotation matrix (9,)."""
    N = np.zeros((9, 16))
    h = lambda i, j: 3 * i + j  # noqa: E731  H[i, j] = sum_k a_ki b_kj
    terms = {  # N[r, c] = sum of sign * H[i, j]
        (0, 0): ((1, 0, 0), (1, 1, 1), (1, 2, 2)), (1, 1): ((1, 0, 0), (-1, 1, 1), (-1, 2, 2)),
        (2, 2): ((-1, 0, 0), (1, 1, 1), (-1, 2, 2)), (3, 3): ((-1, 0, 0), (-1, 1, 1), (1, 2, 2)),
        (0, 1): ((1, 1, 2), (-1, 2, 1)), (0, 2): ((1, 2, 0), (-1, 0, 2)), (0, 3): ((1, 0, 1), (-1, 1, 0)),
        (1, 2): ((1, 0, 1), (1, 1, 0)), (1, 3): ((1, 2, 0), (1, 0, 2)), (2, 3): ((1, 1, 2), (1, 2, 1)),
    }
    for (r, c), ts in terms.items():
        for sign, i, j in ts:
            N[h(i, j), 4 * r + c] += sign
            if r != c:
                N[h(i, j), 4 * c + r] += sign
    Q = np.zeros((16, 9))
    w, x, y, z = range(4)
    rot = {  # R[i, j] = sum of coefficient * q_a q_b
        (0, 0): ((1, w, w), (1, x, x), (-1, y, y), (-1, z, z)), (0, 1): ((2, x, y), (-2, w, z)), (0, 2): ((2, x, z), (2, w, y)),
        (1, 0): ((2, x, y), (2, w, z)), (1, 1): ((1, w, w), (-1, x, x), (1, y, y), (-1, z, z)), (1, 2): ((2, y, z), (-2, w, x)),
        (2, 0): ((2, x, z), (-2, w, y)), (2, 1): ((2, y, z), (2, w, x)), (2, 2): ((1, w, w), (-1, x, x), (-1, y, y), (1, z, z)),
    }
    for (i, j), ts in rot.items():
        for coef, a, b in ts:
            Q[4 * a + b, 3 * i + j] += coef
    return N, Q


_HORN_N, _HORN_R = _horn_maps()


def kabsch_batch(A: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`kabsch` for m point sets ``A`` (m, k, 3) onto the same ``b`` (k, 3).

    By Horn's quaternion method (the best proper rotation, as the SVD with its determinant
    correction gives): one batched 4 x 4 symmetric eigenproblem and two constant linear maps,
    cheaper than the batched SVD on the ~34 sets of an IK query."""
    ca, cb = A.mean(axis=1), b.mean(axis=0)
    H = np.matmul((A - ca[:, None]).transpose(0, 2, 1), b - cb)  # (m, 3, 3)
    q = np.linalg.eigh((H.reshape(-1, 9) @ _HORN_N).reshape(-1, 4, 4))[1][:, :, 3]  # (m, 4)
    R = ((q[:, :, None] * q[:, None, :]).reshape(-1, 16) @ _HORN_R).reshape(-1, 3, 3)
    return R, cb - np.matmul(R, ca[:, :, None])[..., 0]


PENETRATION_WEIGHT = 10.0  # m^2 of fit residual per m^2 of palm penetration when ranking palm goals


def _palm_to_wrist3(kin: Kinematics, side: str) -> np.ndarray:
    return _preshapes(kin, side)[0][2]


def palm_goals(pb: SideProblem) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """Per hand pre-shape, best fit first: (finger joints (12,), wrist_3 pose (4,4) that puts the
    pre-shaped fingertips and pads best onto the contacts (Kabsch))."""
    b = np.vstack([pb.targets.points, pb.targets.points + PAD_LEVER_M * pb.inward])
    fits = []
    for k, (fingers, a, palm_to_w3) in enumerate(_preshapes(pb.kin, pb.side)):
        R, t = kabsch(a, b)
        residual = float(np.sum((a @ R.T + t - b) ** 2))
        fits.append((residual, k, fingers, pose(t, R) @ palm_to_w3))
    for _, _, fingers, goal in sorted(fits, key=lambda f: (f[0], f[1])):
        yield np.clip(fingers, pb.lo[6:], pb.hi[6:]), goal


_PRESHAPES: dict = {}


def _preshapes(kin: Kinematics, side: str) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Per pre-shape: (finger joints (12,), fit points in the palm frame (6, 3), palm -> wrist_3).

    The fit points are the three contact-link origins and the points PAD_LEVER_M along
    their pad normals; they depend on the finger joints only, so they are computed once."""
    key = (kin.urdf, side)
    if key not in _PRESHAPES:
        out = []
        q = np.zeros(kin.nq)
        for shape in PRESHAPES:
            fingers = np.concatenate(shape)
            for f, vals in zip(FINGERS, shape):
                q[kin.finger_dofs[(side, f)]] = vals
            q = kin.clip(q)
            kin.update(q)
            T_palm = pose(*kin.frame_pose(kin.palm_frames[side]))
            T_w3 = pose(*kin.frame_pose(kin.wrist_frames[side]))
            Ti = np.linalg.inv(T_palm)
            pts, zs = [], []
            for f in FINGERS:
                p, R = kin.frame_pose(kin.frames[(side, f)])
                pts.append(Ti[:3, :3] @ p + Ti[:3, 3])
                zs.append(Ti[:3, :3] @ R[:, 2])
            pts, zs = np.array(pts), np.array(zs)
            out.append((fingers, np.vstack([pts, pts + PAD_LEVER_M * zs]), Ti @ T_w3))
        _PRESHAPES[key] = out
    return _PRESHAPES[key]


def _preshape_arrays(kin: Kinematics, side: str) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_preshapes` as arrays: finger joints (p, 12) and fit points (p, 6, 3)."""
    key = (kin.urdf, side, "arrays")
    if key not in _PRESHAPES:
        pre = _preshapes(kin, side)
        _PRESHAPES[key] = (np.array([f for f, _, _ in pre]), np.array([a for _, a, _ in pre]))
    return _PRESHAPES[key]


@IK.register("pybullet")
class PyBulletIK(_NumericStarts):
    """PyBullet's ``calculateInverseKinematics2`` on the three contact links and, for the pad
    orientation, the three fingertip sphere centres (targets 1.2 cm outside the contacts along
    the surface normals); refined by repeated calls from its own answer; every answer is
    checked by forward kinematics before it counts."""

    class Config(IKConfig):
        name: Literal["pybullet"] = "pybullet"
        max_iterations: int = Field(200, ge=1, description="PyBullet iterations per call")
        refinements: int = Field(20, ge=1, description="calls per start, each from the previous answer")
        tolerance_m: float = Field(0.004, gt=0, le=0.005, description="accept fingertips within this distance")
        residual_threshold: float = Field(1e-5, gt=0)
        pad_radius_m: float = Field(0.012, gt=0, description="contact point to fingertip sphere centre")
        max_restarts: int = Field(10, ge=1, description="starts per side (the same starts as dls)")
        damping: float = Field(0.05, gt=0, description="damping of the arm move to the fitted palm pose")
        null_space: bool = Field(False, description="pass joint limits and rest poses (PyBullet's null-space IK)")

    def solve(self, pb, x_home, rng, world=None):
        if world is None:
            raise ConfigError("ik: pybullet needs the PyBullet world (run it through the IK stage)")
        import pybullet as p

        w = world.world
        k = {"physicsClientId": w.client}
        body = w.robot
        side = pb.side
        contact = [w.link_index(world.model.contact_links[side][f]) for f in FINGERS]
        parent = [p.getJointInfo(body, i, **k)[16] for i in contact]  # the tip link each contact hangs off
        tgt_c = pb.targets.points
        tgt_s = tgt_c - self.config.pad_radius_m * pb.inward  # sphere centres, outside the surface
        links = contact + parent
        targets = [list(map(float, t)) for t in np.vstack([tgt_c, tgt_s])]
        lo, hi = world.model.lower, world.model.upper
        perm = w.dof_permutation
        lo_d, hi_d = np.empty(len(lo)), np.empty(len(hi))
        lo_d[perm], hi_d[perm] = lo, hi
        deadline = time.perf_counter() + self.config.time_budget_s
        for n, x0 in enumerate(self.starts(pb, x_home, rng)):
            if n >= self.config.max_restarts or time.perf_counter() > deadline:
                return
            q_model = world.to_model(pb.full(x0))
            qd = np.empty(len(q_model))
            qd[perm] = q_model
            for _ in range(self.config.refinements):
                w.set_q(world.to_model(world.to_kin(qd[perm])))
                limits = (
                    dict(lowerLimits=lo_d.tolist(), upperLimits=hi_d.tolist(), jointRanges=(hi_d - lo_d).tolist(), restPoses=qd.tolist())
                    if self.config.null_space else {}
                )
                sol = p.calculateInverseKinematics2(
                    body, links, targets, currentPositions=qd.tolist(), **limits,
                    maxNumIterations=self.config.max_iterations, residualThreshold=self.config.residual_threshold, **k,
                )
                qd = np.clip(np.asarray(sol, float), lo_d, hi_d)
                pb.iterations += 1
            x = world.to_kin(qd[perm])[pb.dofs]
            pb.note(x)
            if pb.ok(x, self.config):
                yield x
