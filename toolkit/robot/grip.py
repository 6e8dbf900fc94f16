"""Grip statics with no simulator: where the pads are, what the finger joints must exert, and
which contact forces carry the object's weight with the least joint torque.

Rows of every (6, ...) array are the six contacts: right (thumb, index, middle), then left.
Forces in newtons, torques in N m, world frame; configurations ``q`` in the robot model's joint
order (:class:`~toolkit.robot.kinematics.RobotJoints` maps them to Pinocchio's).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .description import FINGERS, SIDES
from .kinematics import RobotJoints

GRAVITY_M_S2 = 9.81
#: rated joint torque of the Allegro hand (its URDF says 15, the motors give about this)
ALLEGRO_TORQUE_NM = 0.7


def pad_normals(robot: RobotJoints, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(6,3) contact points and (6,3) outward pad normals (contact frames' +z) at ``q``, rows
    right (thumb, index, middle), then left (Pinocchio forward kinematics)."""
    kin = robot.kin
    kin.update(robot.to_kin(q))
    pts, zs = [], []
    for s in SIDES:
        for f in FINGERS:
            pos, R = kin.frame_pose(kin.frames[(s, f)])
            pts.append(pos)
            zs.append(R[:, 2])
    return np.array(pts), np.array(zs)


def finger_torques(robot: RobotJoints, q: np.ndarray, forces: np.ndarray) -> dict[tuple[str, str], np.ndarray]:
    """{(side, finger): (4,) joint torques (the finger's joints, base to tip)} with which each
    fingertip pushes on the object with ``forces[i]`` ((6,3) world, N, rows as
    :func:`pad_normals`) at ``q`` (model order): tau = J^T f."""
    kin = robot.kin
    kin.update(robot.to_kin(q), jacobians=True)
    out = {}
    i = 0
    for s in SIDES:
        for f in FINGERS:
            J = kin.frame_jacobian(kin.frames[(s, f)])[:3, kin.finger_dofs[(s, f)]]
            out[(s, f)] = J.T @ forces[i]
            i += 1
    return out


def inward_normals(mesh, points: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """(k,3) unit inward surface normals of ``mesh`` at its surface points nearest ``points``;
    rows whose nearest face is further than 1 cm keep ``fallback``."""
    closest, dist, tri = mesh.nearest.on_surface(np.asarray(points, dtype=float))
    n = -np.asarray(mesh.face_normals)[tri]
    far = dist > 0.01
    n[far] = fallback[far]
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def mesh_com(mesh) -> np.ndarray:
    """(3,) the centre of mass of ``mesh`` (uniform density), its centroid when it is no volume."""
    return np.asarray(mesh.center_mass if mesh.is_volume else mesh.centroid, dtype=float)


def _tangents(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a = np.array([1.0, 0.0, 0.0]) if abs(u[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    t1 = np.cross(u, a)
    t1 /= np.linalg.norm(t1)
    return t1, np.cross(u, t1)


def cone_edges(inward: np.ndarray, mu: float, edges: int) -> np.ndarray:
    """(3, k*edges): the edges of each contact's friction pyramid (``inward`` (k,3) unit normals,
    coefficient ``mu``), each the force of unit normal component; contact i's are columns
    ``i*edges`` to ``(i+1)*edges``."""
    cols = []
    for u in inward:
        t1, t2 = _tangents(u)
        for j in range(edges):
            th = 2 * np.pi * j / edges
            cols.append(u + mu * (np.cos(th) * t1 + np.sin(th) * t2))
    return np.array(cols).T


def _cone_program(points: np.ndarray, inward: np.ndarray, com: np.ndarray, mu: float, edges: int):
    """What both grip programs are built from, with one weight per edge of each contact's
    friction pyramid as the variables: ``E`` (3, n) the edges (:func:`cone_edges`), ``W`` (6, n)
    each edge's force and torque about ``com``, ``N`` (k, n) each contact's normal component
    (negated: ``N lambda <= -least`` bounds it from below)."""
    E = cone_edges(inward, mu, edges)
    r = np.repeat(np.asarray(points, dtype=float) - com, edges, axis=0)
    W = np.vstack([E, np.cross(r, E.T).T])
    N = -np.kron(np.eye(len(points)), np.ones(edges))
    return E, W, N


def balanced_grip_forces(
    points: np.ndarray, inward: np.ndarray, com: np.ndarray, load: np.ndarray, mu: float, min_normal: float,
    jacobians: list[np.ndarray] | None = None, edges: int = 8,
    push: list[tuple[int, float, float] | None] | None = None,
) -> tuple[np.ndarray, float] | None:
    """Contact forces (k,3) that together exert ``load`` ((3,) N, e.g. the weight upwards) on the
    object with no net torque about ``com``, each inside its friction cone of coefficient ``mu``
    (``edges``-sided pyramid) with a normal component of at least ``min_normal`` (linear program).

    With ``jacobians`` (per contact the (3, m_i) linear Jacobian of the contact point over its
    finger's joints), the distribution needing the least joint torque: the largest
    ``|J_i^T f_i|`` over all joints is minimised (then the sum of normal forces, a little);
    returns (forces, that largest torque in N m).  Without, the smallest sum of normal forces;
    returns (forces, 0).  None when no distribution exists (no force closure with that ``mu``,
    collinear contacts).

    ``push`` (with ``jacobians``): per contact, None or (j, lever, margin) for a finger that
    squeezes with its joint j alone (:func:`plan_grip`): that joint's torque limit must then be
    ``margin`` times the larger of ``|lever|`` times the normal force and the torque the whole
    force needs of it, and the largest of those counts too: the distribution the one-joint
    grip can realise with the least torque."""
    from scipy.optimize import linprog

    k = len(points)
    n = k * edges
    E, A_eq, rows = _cone_program(points, inward, com, mu, edges)
    b_eq = np.concatenate([load, np.zeros(3)])
    b_ub = [-min_normal] * k  # normal component of each contact >= min_normal
    if jacobians is None:
        c = np.ones(n)
        A_ub = np.array(rows)
    else:
        # variables [lambda, t]: +-(J_i^T E_i lambda_i)_j - t <= 0 for every joint j of finger i
        scale = max(1.0, float(np.abs(load).sum()) + k * min_normal)
        c = np.concatenate([np.full(n, 1e-4 / scale), [1.0]])
        A_ub = [np.concatenate([r_, [0.0]]) for r_ in rows]
        for i, J in enumerate(jacobians):
            T = J.T @ E[:, i * edges : (i + 1) * edges]  # (m_i, edges)
            extra = []
            if push is not None and push[i] is not None:
                j, lever, margin = push[i]
                # margin |lever| n_i <= t (n_i = sum of the edge weights) and margin sign J_j . f_i <= t
                extra = [margin * abs(lever) * np.ones(edges), margin * np.sign(lever) * T[j]]
            for g in [sign * T[j] for sign in (1.0, -1.0) for j in range(T.shape[0])] + extra:
                row = np.zeros(n + 1)
                row[i * edges : (i + 1) * edges] = g
                row[-1] = -1.0
                A_ub.append(row)
                b_ub.append(0.0)
        A_ub = np.array(A_ub)
        A_eq = np.hstack([A_eq, np.zeros((6, 1))])
    res = linprog(c, A_ub=A_ub, b_ub=np.array(b_ub), A_eq=A_eq, b_eq=b_eq, bounds=(0, None), method="highs")
    if res.status != 0:
        return None
    lam = res.x[:n].reshape(k, edges)
    forces = np.einsum("ke,kec->kc", lam, E.T.reshape(k, edges, 3))
    return forces, (float(res.x[-1]) if jacobians is not None else 0.0)


def contact_jacobians(robot: RobotJoints, q: np.ndarray) -> list[np.ndarray]:
    """Per contact (rows as :func:`pad_normals`) the (3, 4) linear Jacobian of the contact point
    over its finger's joints (base to tip) at ``q`` (model order), Pinocchio."""
    kin = robot.kin
    kin.update(robot.to_kin(q), jacobians=True)
    return [kin.frame_jacobian(kin.frames[(s, f)])[:3, kin.finger_dofs[(s, f)]] for s in SIDES for f in FINGERS]


@dataclass(frozen=True)
class GripPlan:
    """What the fingers do at the grasp: ``forces`` (6,3) N on the object (rows as
    :func:`pad_normals`) after the torque limit; ``mode``: ``'balanced'`` (the linear program
    found a distribution), ``'equal'`` (asked for, or no balanced distribution exists: every
    fingertip pushes ``min_normal_n`` along the inward normal); ``scale``: factor the torque
    limit imposed (1 = none); ``safety``: the friction margin of the balanced forces (they hold
    with ``mu / safety``); ``offset``: added to the finger angles the approach ended at, the
    squeeze targets (model order, zero but for each finger's pushing joint); ``force_limit``:
    motor force limits (model order)."""

    forces: np.ndarray
    mode: str
    scale: float
    offset: np.ndarray
    force_limit: np.ndarray
    safety: float = 1.0

    @property
    def normal_range_n(self) -> tuple[float, float]:
        f = np.linalg.norm(self.forces, axis=1)
        return float(f.min()), float(f.max())


def holding_torque(robot: RobotJoints, q: np.ndarray, mesh, mass_kg: float, mu: float, min_normal: float) -> float:
    """The least torque (N m) the most loaded finger joint needs for the six fingertips at ``q``
    (model order) to carry the weight of ``mass_kg`` (centre of mass: ``mesh``'s, world frame)
    inside friction cones of ``mu``, each pressing at least ``min_normal`` N
    (:func:`balanced_grip_forces` with the fingers' Jacobians); ``inf`` when no distribution
    exists.  Above the hand's rated torque the grasp cannot hold the object, whatever the
    controller does."""
    pts, pad = pad_normals(robot, q)
    inward = inward_normals(mesh, pts, pad)
    load = np.array([0.0, 0.0, mass_kg * GRAVITY_M_S2])
    out = balanced_grip_forces(pts, inward, mesh_com(mesh), load, mu, min_normal, contact_jacobians(robot, q))
    return np.inf if out is None else float(out[1])


@dataclass(frozen=True)
class GripParams:
    """What :func:`plan_grip` needs to know: ``balanced`` (the linear program's forces) or
    not (``min_normal_n`` along every inward normal); ``mu``, the friction the forces are
    planned with; the rest as the controller configs of :mod:`toolkit.robot.controllers`."""

    balanced: bool
    mu: float
    min_normal_n: float
    finger_torque_nm: float
    push_margin: float
    squeeze_rad: float
    push_max_angle_deg: float
    safety_max: float = 1.0  # grip_safety
    lp: str = "realised"  # grip_lp: "realised" | "joints"


def plan_grip(robot: RobotJoints, cfg: GripParams, q_grasp: np.ndarray, mesh, com: np.ndarray, mass_kg: float,
              base_force: np.ndarray) -> GripPlan:
    """How the fingers squeeze at the grasp ``q_grasp``.

    Contact forces: with ``balanced``, the distribution of :func:`balanced_grip_forces` that
    carries the weight inside friction cones of ``mu / safety`` (with ``lp='realised'`` the one
    whose realisation, below, needs the least torque), the largest safety in
    [1, ``safety_max``] whose torques fit ``finger_torque_nm`` (bisection); otherwise (or when
    no distribution exists even at safety 1), ``min_normal_n`` along every inward normal.  Realisation with position motors: per finger, the one joint that
    moves the pad most directly into the surface (largest ``|J_j . u|``, u the inward normal)
    pushes — force limit ``push_margin`` times what the planned force needs of it, target
    ``squeeze_rad`` past the contact — and the finger's other joints hold their angles stiffly
    (``finger_torque_nm``): the finger works like a one-joint gripper jaw, which stays put when a
    contact slips (a finger whose every joint is force-limited swings away as soon as it loses
    its contact).  A finger none of whose joints moves its pad within ``push_max_angle_deg`` of
    the normal (a thumb pressing along its own length) does not push at all: its force-limited
    joint would let the pad yield sideways, along the surface, where the finger has to carry
    the weight by friction; it holds all its angles, a post the other fingers squeeze against.
    When even the chosen forces need more than ``finger_torque_nm`` somewhere, everything is
    scaled down together (``scale`` < 1): the grip is weaker than planned."""
    pts, pad = pad_normals(robot, q_grasp)
    inward = inward_normals(mesh, pts, pad) if mesh is not None else pad
    jac = contact_jacobians(robot, q_grasp)
    levers = [J.T @ u for J, u in zip(jac, inward)]  # (4,) per finger: pad speed into the surface per joint rate
    push = [int(np.argmax(np.abs(lv))) for lv in levers]
    # which fingers push at all (push_max_angle_deg, see the docstring)
    cos_max = np.cos(np.radians(cfg.push_max_angle_deg))
    pushes = [abs(lv[j]) >= cos_max * np.linalg.norm(J[:, j]) for lv, j, J in zip(levers, push, jac)]

    def push_torques(forces: np.ndarray) -> np.ndarray:
        # what the planned normal force needs of the pushing joint, or what the whole planned force
        # (friction included: loaded by the weight) needs when that is more; times the margin
        normal = np.maximum(np.einsum("ij,ij->i", forces, inward), 0.0)
        return np.array([
            cfg.push_margin * max(n * abs(lv[j]), np.sign(lv[j]) * float(J[:, j] @ f)) if on else 0.0
            for n, lv, j, J, f, on in zip(normal, levers, push, jac, forces, pushes)
        ])

    def needed(forces: np.ndarray) -> float:
        return max(float(push_torques(forces).max()), max(float(np.abs(J.T @ f).max()) for J, f in zip(jac, forces)))

    realised = [(j, float(lv[j]), cfg.push_margin) if on else None for lv, j, on in zip(levers, push, pushes)]

    def solve(safety: float) -> np.ndarray | None:
        load = np.array([0.0, 0.0, mass_kg * GRAVITY_M_S2])
        out = balanced_grip_forces(pts, inward, com, load, cfg.mu / safety, cfg.min_normal_n, jac,
                                   push=realised if cfg.lp == "realised" else None)
        return None if out is None else out[0]

    forces, mode, safety = None, "equal", 1.0
    if cfg.balanced:
        forces, safety = solve(cfg.safety_max), cfg.safety_max
        if forces is None or needed(forces) > cfg.finger_torque_nm:
            lo_f = solve(1.0)
            if lo_f is not None and needed(lo_f) <= cfg.finger_torque_nm:
                lo, hi = 1.0, cfg.safety_max  # feasible at lo, not at hi
                for _ in range(6):
                    mid = 0.5 * (lo + hi)
                    f_mid = solve(mid)
                    if f_mid is not None and needed(f_mid) <= cfg.finger_torque_nm:
                        lo, lo_f = mid, f_mid
                    else:
                        hi = mid
                forces, safety = lo_f, lo
            elif lo_f is not None:
                forces, safety = lo_f, 1.0
            elif forces is None:
                safety = 1.0
        if forces is not None:
            mode = "balanced"
    if forces is None:
        forces = cfg.min_normal_n * inward
    big = needed(forces)
    scale = min(1.0, cfg.finger_torque_nm / big) if big > 0 else 1.0
    torques = push_torques(forces) * scale
    offset = np.zeros(len(q_grasp))
    limit = base_force.copy()
    for i, key in enumerate((s, f) for s in SIDES for f in FINGERS):
        idx = robot.finger[key]
        limit[idx] = cfg.finger_torque_nm
        if not pushes[i]:
            continue
        j = idx[push[i]]
        offset[j] = np.sign(levers[i][push[i]]) * cfg.squeeze_rad
        limit[j] = max(torques[i], 1e-3)
    return GripPlan(forces * scale, mode, scale, offset, limit, safety)


#: the disturbances of the holding margin: unit forces at the centre of mass along the world axes
AXIS_DIRECTIONS: tuple[tuple[str, tuple[float, float, float]], ...] = (
    ("+x", (1.0, 0.0, 0.0)), ("-x", (-1.0, 0.0, 0.0)), ("+y", (0.0, 1.0, 0.0)),
    ("-y", (0.0, -1.0, 0.0)), ("+z", (0.0, 0.0, 1.0)), ("-z", (0.0, 0.0, -1.0)),
)
#: the LP's range of the disturbance, in object weights: below the floor the grasp cannot even
#: carry its weight; above the ceiling the number no longer says anything
MARGIN_FLOOR, MARGIN_CEILING = -1.0, 20.0


@dataclass(frozen=True)
class HoldingMargin:
    """How much the fingertips can resist at one hand configuration (:func:`holding_margin`).

    ``per_direction``: {axis name: the largest force along that axis, in object weights, that
    the contacts resist at the centre of mass on top of the weight}, only ``-z`` when the
    weight alone is too much; ``margin``: the least of them, along ``worst_direction``
    (negative: the weight alone is too much, by that many weights); ``gravity``: the weights
    carried with no disturbance (1 + the ``-z`` value)."""

    margin: float
    worst_direction: str
    per_direction: dict[str, float]
    torque_limit_nm: float
    min_normal_n: float

    @property
    def gravity(self) -> float:
        return 1.0 + self.per_direction["-z"]

    @property
    def worst_vector(self) -> list[float]:
        return list(dict(AXIS_DIRECTIONS)[self.worst_direction])

    def passes(self, gravity_threshold: float, disturbance_threshold: float) -> bool:
        return self.gravity >= gravity_threshold and self.margin >= disturbance_threshold

    def to_json(self) -> dict:
        return {"margin": float(self.margin), "worst_direction": self.worst_vector,
                "torque_limit_nm": float(self.torque_limit_nm), "min_normal_n": float(self.min_normal_n)}


def holding_margin(points: np.ndarray, inward: np.ndarray, com: np.ndarray, mass_kg: float, mu: float,
                   jacobians: list[np.ndarray], torque_limit_nm: float, min_normal_n: float,
                   edges: int = 8) -> HoldingMargin:
    """The holding margin of contacts ``points`` (k,3) with unit ``inward`` normals (k,3) on an
    object of ``mass_kg`` with centre of mass ``com``: per world axis direction d, the largest
    beta such that forces inside the friction cones of ``mu`` (``edges``-sided pyramids), each
    pressing at least ``min_normal_n`` along its normal and needing at most ``torque_limit_nm``
    of every finger joint (``|J_i^T f_i|``, ``jacobians`` as :func:`contact_jacobians`),
    balance the weight plus beta weights along d at the centre of mass (one linear program per
    direction; beta in [MARGIN_FLOOR, MARGIN_CEILING], the floor when none balances).  When the
    weight alone is too much (``-z`` below 0) the margin is that shortfall, along ``-z``."""
    from scipy.linalg import block_diag

    E, W, N = _cone_program(points, inward, com, mu, edges)
    # every finger joint within the limit, both signs: contact i's torques J_i^T E_i lambda_i
    blocks = [np.vstack([T, -T]) for T in (J.T @ E[:, i * edges:(i + 1) * edges] for i, J in enumerate(jacobians))]
    A_lim = block_diag(*blocks) if blocks else np.zeros((0, E.shape[1]))
    return _margins(W, N, mass_kg, min_normal_n, A_lim, np.full(len(A_lim), float(torque_limit_nm)),
                    float(torque_limit_nm))


def contact_holding_bound(points: np.ndarray, inward: np.ndarray, com: np.ndarray, mass_kg: float, mu: float,
                          normal_cap_n: np.ndarray, min_normal_n: float, torque_limit_nm: float,
                          need: tuple[float, float] | None = None, edges: int = 8) -> HoldingMargin:
    """:func:`holding_margin` without a hand configuration: each contact's normal force at most
    ``normal_cap_n[i]`` (N) instead of the finger joints' torque limit, so that it bounds the
    margin at any IK solution whose fingertips cannot press harder than that.  ``need``:
    (gravity, disturbance) thresholds; the programs stop at the first direction that fails
    them (the margin is then that direction's).  ``torque_limit_nm`` is only reported."""
    k = len(points)
    E, W, N = _cone_program(points, inward, com, mu, edges)
    return _margins(W, N, mass_kg, min_normal_n, -N, np.asarray(normal_cap_n, dtype=float).reshape(k),
                    float(torque_limit_nm), need)


def _margins(W: np.ndarray, N: np.ndarray, mass_kg: float, min_normal_n: float, A_lim: np.ndarray,
             b_lim: np.ndarray, torque_limit_nm: float, need: tuple[float, float] | None = None) -> HoldingMargin:
    """The per-direction programs of :func:`holding_margin` over the cone-edge weights of
    :func:`_cone_program` (``W``, ``N``), with the limits ``A_lim lambda <= b_lim``."""
    from scipy.optimize import linprog

    k, n = N.shape
    weight = mass_kg * GRAVITY_M_S2
    # variables [lambda (n), beta]: wrench W lambda + beta * weight * d = weight * z (no net torque)
    A_eq = np.zeros((6, n + 1))
    A_eq[:, :n] = W
    b_eq = np.array([0.0, 0.0, weight, 0.0, 0.0, 0.0])
    A_ub = np.zeros((k + len(A_lim), n + 1))
    A_ub[:k, :n] = N  # normal component >= min_normal_n
    A_ub[k:, :n] = A_lim
    b_ub = np.concatenate([np.full(k, -float(min_normal_n)), b_lim])
    c = np.zeros(n + 1)
    c[-1] = -1.0
    bounds = [(0, None)] * n + [(MARGIN_FLOOR, MARGIN_CEILING)]
    per = {}
    # gravity first: when the weight alone is too much, the margin is that and nothing else counts
    for name, d in sorted(AXIS_DIRECTIONS, key=lambda a: a[0] != "-z"):
        A_eq[:3, -1] = weight * np.asarray(d)
        res = linprog(c, A_ub=A_ub, b_ub=b_ub, A_eq=A_eq, b_eq=b_eq, bounds=bounds, method="highs")
        per[name] = float(res.x[-1]) if res.status == 0 else MARGIN_FLOOR
        if per["-z"] < 0:
            return HoldingMargin(per["-z"], "-z", per, torque_limit_nm, float(min_normal_n))
        if need is not None and (1.0 + per["-z"] < need[0] or per[name] < need[1]):
            return HoldingMargin(per[name], name, per, torque_limit_nm, float(min_normal_n))
    per = {name: per[name] for name, _ in AXIS_DIRECTIONS}
    worst = min(per, key=per.get)
    return HoldingMargin(per[worst], worst, per, torque_limit_nm, float(min_normal_n))


def grasp_holding_margin(robot: RobotJoints, q: np.ndarray, mesh, mass_kg: float, mu: float, torque_limit_nm: float,
                         min_normal_n: float) -> HoldingMargin:
    """:func:`holding_margin` of the six fingertips at ``q`` (model order) on ``mesh`` (world
    frame, its centre of mass)."""
    pts, pad = pad_normals(robot, q)
    inward = inward_normals(mesh, pts, pad)
    return holding_margin(pts, inward, mesh_com(mesh), mass_kg, mu, contact_jacobians(robot, q), torque_limit_nm,
                          min_normal_n)


def plan_squeeze_offset(robot: RobotJoints, q_grasp: np.ndarray, mesh, squeeze_m: float, torque_nm: float,
                        base_force: np.ndarray, damping_m: float = 0.01, raise_m: float = 0.0) -> GripPlan:
    """The squeeze-offset grip of common dexterous-grasp benchmarks: every finger joint's target
    is the grasp pose moved so that the pad goes ``squeeze_m`` further into the surface along
    the inward normal (damped least squares on the contact Jacobian, ``damping_m``), every
    finger joint under position control with ``torque_nm``.  Blocked by the object, the joints
    press with up to that torque; a finger that loses its contact moves ``squeeze_m`` and
    stops.  ``forces``: the fingertip forces of the joints' full torque along their offsets
    (an estimate: what they exert depends on how far the object lets them move)."""
    pts, pad = pad_normals(robot, q_grasp)
    inward = inward_normals(mesh, pts, pad) if mesh is not None else pad
    jac = contact_jacobians(robot, q_grasp)
    offset = np.zeros(len(q_grasp))
    limit = base_force.copy()
    forces = np.zeros((len(jac), 3))
    for i, key in enumerate((s, f) for s in SIDES for f in FINGERS):
        J = jac[i]
        damped = J @ J.T + damping_m**2 * np.eye(3)
        dq = J.T @ np.linalg.solve(damped, squeeze_m * inward[i] + raise_m * np.array([0.0, 0.0, 1.0]))
        idx = robot.finger[key]
        offset[idx] = dq
        limit[idx] = torque_nm
        big = float(np.abs(dq).max())
        if big > 0:  # f with J^T f = the torques (damped as the offset)
            forces[i] = np.linalg.solve(damped, J @ (torque_nm * dq / big))
    return GripPlan(forces, "offset", 1.0, offset, limit, 1.0)
