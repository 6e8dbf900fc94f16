"""Grasp execution in physics: approach, squeeze, lift 10 cm, hold, and say whether it held.

:func:`execute_grasp` runs one grasp in a :class:`~toolkit.robot.world.World` with gravity:

1. **setup** — the static collision mesh of the object is moved out of the way (and put back at
   the end) and replaced by the dynamic body (:meth:`World.dynamic_object`: the convex
   decomposition with the object's mass) resting on the support, which is left to settle;
2. **approach** — every joint follows ``path`` (waypoints in :class:`RobotModel` order, the last
   one the grasp configuration with the fingertips on the contacts) under ``POSITION_CONTROL``,
   time-parameterised at ``arm_speed_rad_s`` / ``finger_speed_rad_s`` with smooth start and stop
   (target velocities fed forward); the fingers move with little force
   (``finger_approach_torque_nm``), so that fingertips a few mm off their contacts (the IK's
   tolerance) touch down instead of shoving the object;
3. **grip** — the thumb, index and middle fingers of both hands squeeze (:func:`plan_grip`):
   contact forces that carry the object's weight inside friction cones of ``mu / safety``
   (a linear program over the contacts, least finger-joint torque, the largest safety up to
   ``grip_safety`` that the finger torque limit allows), realised per finger by its one joint
   that presses the pad most directly into the surface — force-limited to what that force needs
   (times ``push_margin``), its target ``squeeze_rad`` past the contact — while the finger's other
   joints hold their angles stiffly;
4. **lift** — both palms move ``lift_m`` straight up, orientation kept (arm joint targets from
   damped least squares on the palm frames' Jacobians, Pinocchio), fingers still squeezing;
5. **hold** — ``hold_s`` seconds, optionally with test wrenches on the object (forces and
   torques along +-x, +-y, +-z, one after the other);
6. **verdict** — ``lifted`` when the object rose at least ``lift_m - drop_tolerance_m``, no longer
   touches the support, and never moved more than ``drop_tolerance_m`` relative to the hands.
   The motion relative to the hands is measured at the six fingertip contacts: each contact's
   point on the object, expressed in its hand's palm frame, against where it was when the lift
   began.

Contact model: Bullet multiplies the two bodies' friction coefficients, so the object gets
``mu`` and every robot link and the support get 1.0: every contact involving the object has
friction ``mu`` (0.4, the paper's value).  Fingertips have no rolling or torsional friction (the
paper's point contacts with friction); Bullet's friction anchors are switched on for the object
once it is gripped (without them sticking contacts creep under the load).  The support has a
rolling resistance (``support_rolling_friction_m``, like a mat): on the hard table a ball's
convex decomposition would roll onto a facet, centimetres away from the pose the grasp was
planned for.  Robot self-collision is off in physics (the URDF is loaded without
``URDF_USE_SELF_COLLISION``; the planner checks it); robot-object, robot-support and
object-support contacts are on.

Torques and dynamics: UR5 joint limits (150 Nm shoulder and elbow, 28 Nm wrists); the
Allegro's rated 0.7 Nm per finger joint (``finger_torque_nm``).  That carries the light bulky
objects (a 0.44 kg rugby ball, a 0.6 kg football) with margin, not 2-5 kg ones: six fingertips
at mu 0.4 need a normal force of ``m g / 0.4`` in all, about 50 N for 2 kg.  Two changes to the
vendor model are needed for a stable simulation: the finger joints' URDF damping (10 N m s/rad)
is replaced by ``finger_joint_damping`` (Bullet applies damping explicitly, and on links of 1e-6
kg m^2 that explodes), and finger links get at least ``finger_link_inertia_kgm2`` (the reflected
inertia of the geared motors).  The constraint solver needs many iterations
(``solver_iterations``) for six fingertips squeezing a heavy body between two arms; a 1/120 s
step keeps that within twice real time.

After the call the World holds the robot at its final measured configuration (``set_q``), the
static object back in place for collision queries, and the dynamic body where the execution
left it; gravity, time step and solver iterations are restored (the robot keeps the friction,
damping and inertia changes, which matter only when stepping).  A second call starts over.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pybullet as p
from pydantic import BaseModel, ConfigDict, Field

from ..errors import InputError
from .description import FINGERS, SIDES
from .ik import damped_step
from .kinematics import JointOrder, Kinematics, joint_permutation, load_kinematics
from .urdf import FINGER_JOINT_NUMBERS, ROBOT_URDF, RobotModel

GRAVITY_M_S2 = 9.81
UR5_TORQUE_NM = (150.0, 150.0, 150.0, 28.0, 28.0, 28.0)  # shoulder pan/lift, elbow (size 3), wrists (size 1)
ALLEGRO_TORQUE_NM = 0.7  # rated joint torque of the Allegro hand
REST_GAP_M = 2e-4  # the dynamic body starts this far above the support
HIDDEN_Z_M = -100.0  # the static collision mesh waits here during an execution
LIFT_TOL_M = 0.005  # the lift's arm targets must put the palms this close to their raised poses
SAMPLE_EVERY = 4  # steps between two measurements of the object relative to the hands
#: while settling on its support (settle_s) the object must stay within these of where it was
#: placed (the catalog's objects move 0.6-1.4 mm and at most 0.4 deg; a mask standing upright
#: topples: 20 mm and 7 deg in 0.3 s)
SETTLE_MOVE_TOL_M = 0.005
SETTLE_TURN_TOL_DEG = 3.0
WRENCH_AXES = ("+fx", "-fx", "+fy", "-fy", "+fz", "-fz", "+tx", "-tx", "+ty", "-ty", "+tz", "-tz")


class ExecutionConfig(BaseModel):
    """Parameters of :func:`execute_grasp` (immutable, unknown keys rejected)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    # simulation
    timestep_s: float = Field(1.0 / 120.0, gt=0, le=0.01, description="physics time step")
    solver_iterations: int = Field(
        200, ge=5, le=1000, description="Bullet constraint solver iterations per step (fewer: the fingertip contacts creep)"
    )
    settle_s: float = Field(0.3, ge=0, description="the object settles on the support before the robot moves")
    # approach
    arm_speed_rad_s: float = Field(1.0, gt=0, le=3.15, description="largest arm joint speed along the path (UR5 max pi)")
    finger_speed_rad_s: float = Field(1.5, gt=0, description="largest finger joint speed along the path")
    ramp_s: float = Field(0.3, ge=0, description="speed ramps up and down over this time at both ends of a motion")
    arm_position_gain: float = Field(0.2, gt=0, le=1, description="PyBullet positionGain of the arm motors")
    finger_position_gain: float = Field(0.2, gt=0, le=1, description="PyBullet positionGain of the finger motors")
    arm_torque_nm: tuple[float, float, float, float, float, float] = Field(
        UR5_TORQUE_NM, description="per UR5 joint (shoulder pan, shoulder lift, elbow, wrist 1-3)"
    )
    # grip
    grip: Literal["balanced", "equal"] = Field(
        "balanced",
        description="balanced: contact forces that carry the weight inside friction cones of mu / grip_safety "
        "(linear program); equal: every fingertip pushes min_grip_force_n along the inward surface normal",
    )
    grip_safety: float = Field(2.0, ge=1, description="balanced grip: the forces would hold with friction mu / this")
    # Measured on the 24 queries of the duck, bunny, mask, package, football and rugby ball
    # (seeds 0-3, every stage): 11 lifted with "joints", 12 with "realised" (the bunny's seed 3);
    # on random hands the realisation needs 13% less torque (median) with "realised".
    grip_lp: Literal["joints", "realised"] = Field(
        "realised", description="balanced grip: the forces minimise the largest joint torque |J^T f| (joints) or also "
        "the pushing joint's torque limit the one-joint realisation needs, margin included (realised)",
    )
    min_grip_force_n: float = Field(3.0, gt=0, description="normal force of every fingertip at least this")
    finger_torque_nm: float = Field(
        ALLEGRO_TORQUE_NM, gt=0, description="most torque of a finger joint (Allegro: 0.7); the grip is scaled to it"
    )
    finger_approach_torque_nm: float = Field(
        0.3, gt=0, description="finger motors' limit along the path: compliant where a contact is a few mm off"
    )
    finger_joint_damping: float = Field(
        0.0, ge=0, description="viscous damping of the finger joints (N m s/rad); Bullet applies it explicitly, so "
        "the URDF's 10 (vendor value) makes the light finger links explode: it is replaced by this",
    )
    finger_link_inertia_kgm2: float = Field(
        1e-4, ge=0, description="finger links get at least this rotational inertia (kg m^2): the reflected inertia of "
        "the geared joint motors; with the bare 1e-6 of the links the solver does not converge",
    )
    push_margin: float = Field(1.5, ge=1, description="the pushing joint's torque limit is the planned torque times this")
    squeeze_rad: float = Field(0.3, gt=0, le=1.5, description="finger targets this far past the contact")
    # Measured on the 12 planned grasps of the rugby ball, football and bunny (seeds 0-3): 12 held
    # with 60 deg, 11 with 45 or 75, 10 with 90 (every finger pushes, as before).  At those grasps
    # the thumbs' best joints move their pads 67-84 deg away from the normal.
    push_max_angle_deg: float = Field(
        60.0, gt=0, le=90, description="a finger whose best pushing joint moves its pad further than this from the "
        "inward normal pushes with no joint: it holds every angle with finger_torque_nm (90: every finger pushes)",
    )
    screen_holding: bool = Field(
        True, description="before planning, skip IK solutions at which the fingertips cannot carry the weight with "
        "finger_torque_nm (holding_torque); the search moves on to the next candidate",
    )
    screen_max_skips: int = Field(
        5, ge=0, description="after this many skipped candidates the screen is off: the next IK solution is planned "
        "and executed (its verdict is the physical one)",
    )
    close_s: float = Field(0.4, gt=0, description="finger targets ramp past the contacts over this time")
    grip_settle_s: float = Field(0.3, ge=0, description="wait after closing, before the lift")
    # lift and hold
    lift_m: float = Field(0.10, gt=0, le=0.5, description="both palms rise this much")
    lift_speed_m_s: float = Field(0.10, gt=0, le=1.0, description="palm speed of the lift")
    hold_s: float = Field(2.0, ge=0, description="hold the object this long after the lift")
    # contact model
    mu: float = Field(0.4, gt=0, le=2, description="Coulomb friction of every contact with the object")
    spinning_friction_m: float = Field(0.0, ge=0, description="torsional friction at the object's contacts (Bullet)")
    friction_anchor: bool = Field(
        True, description="Bullet's friction anchors on the object's contacts from the lift on: sticking contacts "
        "do not creep under load",
    )
    support_rolling_friction_m: float = Field(
        0.05, ge=0, description="rolling and torsional resistance (m) of the object on the support"
    )
    # verdict
    drop_tolerance_m: float = Field(
        0.02, gt=0, description="the object moving more than this relative to the hands while held => not lifted"
    )
    stop_on_drop: bool = Field(True, description="stop as soon as the object moved 2x the tolerance relative to the hands")
    # test wrenches
    test_wrenches: bool = Field(False, description="during the hold, push the object along +-x,y,z and twist it about them")
    test_force_fraction: float = Field(0.5, ge=0, description="test force = this times the object's weight")
    test_lever_m: float = Field(0.05, ge=0, description="test torque = test force times this")
    # recording (record=True)
    fps: float = Field(10.0, gt=0, le=60, description="frames per simulated second")
    frame_width: int = Field(320, ge=16, le=1920)
    frame_height: int = Field(240, ge=16, le=1080)
    camera_offset_m: tuple[float, float, float] = Field(
        (0.0, 0.9, 0.25), description="camera position relative to the object's rest position (world axes), looking at it"
    )
    camera_fov_deg: float = Field(55.0, gt=5, lt=170)


@dataclass
class ExecutionResult:
    """Outcome of one execution (see :func:`execute_grasp`).

    ``lifted``: the verdict; ``reason``: why not (empty when lifted); ``lift_height_m``: rise of
    the object's centre of mass at the end; ``object_displacement_m``: largest motion of the
    object relative to the hands (at the contacts, palm frames) from the start of the lift on;
    ``held_s``: simulated time the object stayed within the tolerance from the start of the lift;
    ``shift_before_lift_m``: how far the object moved between settling and the lift (the approach
    and the grip pushing it); ``grip``: ``'balanced'`` or ``'equal'`` (:class:`GripPlan`),
    ``grip_force_min_n`` / ``grip_force_max_n``: the weakest and strongest fingertip force
    commanded, ``grip_scale``: how much the finger torque limit scaled the forces down (1 = not),
    ``grip_safety``: their friction margin (:class:`GripPlan`);
    ``contacts_at_end``: fingertips (of 6) touching the object at the end; ``sim_time_s``,
    ``wall_time_s`` (whole call), ``render_time_s``; ``realtime_factor`` = simulated time / wall
    time without rendering; ``cpu_time_s``: processor time of the call (a machine shared with
    other work stretches the wall time, not this); ``phases``: simulated time at the end of each phase; ``frames``: RGB
    images (only with ``record=True``); ``q_final``: measured joint angles at the end.
    """

    lifted: bool
    reason: str
    lift_height_m: float
    object_displacement_m: float
    held_s: float
    shift_before_lift_m: float
    grip: str
    grip_force_min_n: float
    grip_force_max_n: float
    grip_scale: float
    grip_safety: float
    contacts_at_end: int
    sim_time_s: float
    wall_time_s: float
    render_time_s: float
    realtime_factor: float
    cpu_time_s: float
    phases: dict[str, float] = field(default_factory=dict)
    wrenches: list[str] = field(default_factory=list)
    frames: list[np.ndarray] = field(default_factory=list, repr=False)
    q_final: np.ndarray | None = field(default=None, repr=False)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready summary (no frames, no q)."""
        return {
            "lifted": bool(self.lifted),
            "reason": self.reason,
            "lift_height_m": round(float(self.lift_height_m), 5),
            "object_displacement_m": round(float(self.object_displacement_m), 5),
            "held_s": round(float(self.held_s), 4),
            "shift_before_lift_m": round(float(self.shift_before_lift_m), 5),
            "grip": self.grip,
            "grip_force_min_n": round(float(self.grip_force_min_n), 3),
            "grip_force_max_n": round(float(self.grip_force_max_n), 3),
            "grip_scale": round(float(self.grip_scale), 4),
            "grip_safety": round(float(self.grip_safety), 3),
            "contacts_at_end": int(self.contacts_at_end),
            "sim_time_s": round(float(self.sim_time_s), 4),
            "wall_time_s": round(float(self.wall_time_s), 4),
            "render_time_s": round(float(self.render_time_s), 4),
            "realtime_factor": round(float(self.realtime_factor), 3),
            "cpu_time_s": round(float(self.cpu_time_s), 4),
            "phases": {k: round(float(v), 4) for k, v in self.phases.items()},
            "wrenches": list(self.wrenches),
        }


# ------------------------------------------------------------------------------------ timing
class _Track:
    """Piecewise-linear joint trajectory through ``waypoints`` (k, n), segment ``durations``
    (k-1,) at nominal speed, with the speed ramping linearly from 0 over ``ramp`` seconds at the
    start and back to 0 at the end (total time = sum(durations) + ramp)."""

    def __init__(self, waypoints: np.ndarray, durations: np.ndarray, ramp: float):
        self.w = np.asarray(waypoints, dtype=float)
        d = np.maximum(np.asarray(durations, dtype=float), 1e-9)
        self.knots = np.concatenate([[0.0], np.cumsum(d)])
        self.nominal = float(self.knots[-1]) if len(self.w) > 1 else 0.0
        self.ramp = min(float(ramp), self.nominal)
        self.duration = self.nominal + self.ramp

    def _tau(self, t: float) -> tuple[float, float]:
        """Nominal time and its rate at real time t."""
        r, T = self.ramp, self.nominal
        if t <= 0.0:
            return 0.0, 0.0
        if t >= self.duration:
            return T, 0.0
        if r <= 0.0:
            return t, 1.0
        if t < r:
            return t * t / (2 * r), t / r
        if t > T:  # last ramp, t in (T, T + r)
            u = self.duration - t
            return T - u * u / (2 * r), u / r
        return t - r / 2, 1.0

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Joint positions and velocities at real time t."""
        if len(self.w) == 1:
            return self.w[0].copy(), np.zeros(self.w.shape[1])
        tau, rate = self._tau(t)
        i = int(np.clip(np.searchsorted(self.knots, tau, side="right") - 1, 0, len(self.w) - 2))
        span = self.knots[i + 1] - self.knots[i]
        u = np.clip((tau - self.knots[i]) / span, 0.0, 1.0)
        dq = self.w[i + 1] - self.w[i]
        return self.w[i] + u * dq, dq / span * rate


def path_durations(model: RobotModel, path: np.ndarray, arm_speed: float, finger_speed: float, dt: float) -> np.ndarray:
    """Nominal duration of each path segment: the slowest joint at its speed limit (arm or finger)."""
    arm = np.zeros(model.n, dtype=bool)
    for s in SIDES:
        arm[model.indices(model.arm_joints[s])] = True
    d = np.abs(np.diff(path, axis=0))
    if len(d) == 0:
        return np.zeros(0)
    t_arm = d[:, arm].max(axis=1) / arm_speed
    t_fin = d[:, ~arm].max(axis=1) / finger_speed
    return np.maximum(np.maximum(t_arm, t_fin), dt)


# ------------------------------------------------------------------------------------ kinematics
@dataclass
class _Robot(JointOrder):
    """Index maps between the World's PyBullet body, the RobotModel order and Pinocchio's."""

    model: RobotModel
    kin: Kinematics
    joints: list[int]  # PyBullet joint index of each model joint
    perm: np.ndarray  # model joint i is kinematics index perm[i]
    arm: dict[str, np.ndarray]  # model indices of each arm's joints
    finger: dict[tuple[str, str], np.ndarray]  # model indices of each used finger's joints
    contact_links: list[int]  # PyBullet link index of the six contact frames (right t,i,m, left t,i,m)
    touch_links: list[set[int]]  # per contact: the links of that finger allowed to touch the object
    palm_links: dict[str, int]
    finger_links: list[int]  # PyBullet link index of every finger link (phalanges and tips, both hands)

    @classmethod
    def create(cls, world) -> _Robot:
        model = world.model
        k = {"physicsClientId": world.client}
        by_name = {}
        for i in range(p.getNumJoints(world.robot, **k)):
            by_name[p.getJointInfo(world.robot, i, **k)[1].decode()] = i
        joints = [by_name[j] for j in model.joint_names]
        urdf = None if Path(model.urdf).resolve() == ROBOT_URDF.resolve() else str(model.urdf)
        kin = load_kinematics(urdf)
        perm = joint_permutation(kin, model.joint_names)
        touch = []
        for s in SIDES:
            for f in FINGERS:
                distal = f"{s}_link_{FINGER_JOINT_NUMBERS[f][-1]}.0"
                links = {distal, model.tip_links[s][f], model.contact_links[s][f]}
                touch.append({world.link_index(n) for n in links if n in model.link_names})
        return cls(
            model, kin, joints, perm,
            {s: model.indices(model.arm_joints[s]) for s in SIDES},
            {(s, f): model.indices(model.finger_joints[s][f]) for s in SIDES for f in FINGERS},
            [world.link_index(model.contact_links[s][f]) for s in SIDES for f in FINGERS],
            touch,
            {s: world.link_index(model.palm_links[s]) for s in SIDES},
            [world.link_index(n) for n in model.link_names if any(n.startswith(f"{s}_link_") for s in SIDES)],
        )


def pad_normals(robot: _Robot, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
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


def finger_torques(robot: _Robot, q: np.ndarray, forces: np.ndarray) -> dict[tuple[str, str], np.ndarray]:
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


def _tangents(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a = np.array([1.0, 0.0, 0.0]) if abs(u[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    t1 = np.cross(u, a)
    t1 /= np.linalg.norm(t1)
    return t1, np.cross(u, t1)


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
    cols = []
    for u in inward:
        t1, t2 = _tangents(u)
        for j in range(edges):
            th = 2 * np.pi * j / edges
            cols.append(u + mu * (np.cos(th) * t1 + np.sin(th) * t2))
    E = np.array(cols).T  # (3, k*edges): the force of each edge at unit normal component
    r = np.repeat(np.asarray(points, dtype=float) - com, edges, axis=0)
    n = k * edges
    A_eq = np.vstack([E, np.cross(r, E.T).T])
    b_eq = np.concatenate([load, np.zeros(3)])
    rows, b_ub = [], []
    for i in range(k):  # normal component of contact i >= min_normal
        row = np.zeros(n)
        row[i * edges : (i + 1) * edges] = -1.0
        rows.append(row)
        b_ub.append(-min_normal)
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


def contact_jacobians(robot: _Robot, q: np.ndarray) -> list[np.ndarray]:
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
    fingertip pushes ``min_grip_force_n`` along the inward normal); ``scale``: factor the torque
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


def holding_torque(robot: _Robot, q: np.ndarray, mesh, mass_kg: float, mu: float, min_normal: float) -> float:
    """The least torque (N m) the most loaded finger joint needs for the six fingertips at ``q``
    (model order) to carry the weight of ``mass_kg`` (centre of mass: ``mesh``'s, world frame)
    inside friction cones of ``mu``, each pressing at least ``min_normal`` N
    (:func:`balanced_grip_forces` with the fingers' Jacobians); ``inf`` when no distribution
    exists.  Above the hand's rated torque the grasp cannot hold the object, whatever the
    controller does."""
    pts, pad = pad_normals(robot, q)
    inward = inward_normals(mesh, pts, pad)
    com = np.asarray(mesh.center_mass if mesh.is_volume else mesh.centroid, dtype=float)
    load = np.array([0.0, 0.0, mass_kg * GRAVITY_M_S2])
    out = balanced_grip_forces(pts, inward, com, load, mu, min_normal, contact_jacobians(robot, q))
    return np.inf if out is None else float(out[1])


def plan_grip(robot: _Robot, cfg: ExecutionConfig, q_grasp: np.ndarray, mesh, com: np.ndarray, mass_kg: float,
              base_force: np.ndarray) -> GripPlan:
    """How the fingers squeeze at the grasp ``q_grasp``.

    Contact forces: with ``grip='balanced'``, the distribution of :func:`balanced_grip_forces`
    that carries the weight inside friction cones of ``mu / safety`` (with ``grip_lp='realised'``
    the one whose realisation, below, needs the least torque), the largest safety in
    [1, ``grip_safety``] whose torques fit ``finger_torque_nm`` (bisection); with
    ``grip='equal'`` (or when no distribution exists even at safety 1), ``min_grip_force_n``
    along every inward normal.  Realisation with position motors: per finger, the one joint that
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
        out = balanced_grip_forces(pts, inward, com, load, cfg.mu / safety, cfg.min_grip_force_n, jac,
                                   push=realised if cfg.grip_lp == "realised" else None)
        return None if out is None else out[0]

    forces, mode, safety = None, "equal", 1.0
    if cfg.grip == "balanced":
        forces, safety = solve(cfg.grip_safety), cfg.grip_safety
        if forces is None or needed(forces) > cfg.finger_torque_nm:
            lo_f = solve(1.0)
            if lo_f is not None and needed(lo_f) <= cfg.finger_torque_nm:
                lo, hi = 1.0, cfg.grip_safety  # feasible at lo, not at hi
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
        forces = cfg.min_grip_force_n * inward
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


def palm_lift_waypoints(robot: _Robot, q: np.ndarray, dz: float, step_m: float = 0.005, iters: int = 4) -> np.ndarray:
    """(m, n) model-order waypoints from ``q`` that raise both palms by ``dz`` (m) in steps of
    ``step_m``, orientation kept, arm joints only (damped least squares on the palm frames'
    Jacobians); fingers unchanged."""
    kin = robot.kin
    x = robot.to_kin(np.asarray(q, dtype=float))
    goals = {}
    kin.update(x)
    for s in SIDES:
        goals[s] = kin.frame_pose(kin.palm_frames[s])
    n = max(1, int(np.ceil(abs(dz) / step_m)))
    out = [robot.to_model(x)]
    for k in range(1, n + 1):
        for _ in range(iters):
            kin.update(x, jacobians=True)
            for s in SIDES:
                fid = kin.palm_frames[s]
                p0, R0 = goals[s]
                e = _pose_error(kin.frame_pose(fid), (p0 + [0.0, 0.0, dz * k / n], R0))
                dofs = kin.arm_dofs[s]
                J = kin.frame_jacobian(fid)[:, dofs]
                x[dofs] = np.clip(x[dofs] - damped_step(J, e, 1e-3), kin.lower[dofs], kin.upper[dofs])
        out.append(robot.to_model(x))
    return np.array(out)


def palm_height_error(robot: _Robot, q_start: np.ndarray, q_end: np.ndarray, dz: float) -> float:
    """Largest palm position error (m) of ``q_end`` against ``q_start``'s palms raised by dz."""
    kin = robot.kin
    kin.update(robot.to_kin(q_start))
    start = {s: kin.frame_pose(kin.palm_frames[s])[0] for s in SIDES}
    kin.update(robot.to_kin(q_end))
    return max(float(np.linalg.norm(kin.frame_pose(kin.palm_frames[s])[0] - start[s] - [0, 0, dz])) for s in SIDES)


# ------------------------------------------------------------------------------------ the run
def _rot(quat) -> np.ndarray:
    return np.array(p.getMatrixFromQuaternion(quat)).reshape(3, 3)


def _lowest_point(body: int, k: dict) -> float:
    """World z of the lowest collision-mesh vertex of a body (every link)."""
    low = np.inf
    for li in range(-1, p.getNumJoints(body, **k)):
        n, verts = p.getMeshData(body, li, **k)
        if not n:
            continue
        if li == -1:
            pos, orn = p.getBasePositionAndOrientation(body, **k)
        else:
            st = p.getLinkState(body, li, computeForwardKinematics=True, **k)
            pos, orn = st[4], st[5]
        z = (np.asarray(verts, dtype=float) @ _rot(orn).T)[:, 2] + pos[2]
        low = min(low, float(z.min()))
    return low


class _Session:
    """One execution: physics setup, stepping, measurements, restoring the World."""

    def __init__(self, world, robot: _Robot, cfg: ExecutionConfig, mass_kg: float, record: bool):
        self.w, self.r, self.cfg = world, robot, cfg
        self.k = {"physicsClientId": world.client}
        self.mass = mass_kg
        self.record = record
        self.frames: list[np.ndarray] = []
        self.render_s = 0.0
        self.steps = 0
        self.frame_every = max(1, int(round(1.0 / (cfg.fps * cfg.timestep_s))))
        self.visual: int | None = None
        self.model = world.model
        n = self.model.n
        arm = np.concatenate([robot.arm[s] for s in SIDES])
        self.finger_joints = [i for i in range(n) if i not in set(arm.tolist())]
        self.force = np.empty(n)
        self.gain = np.empty(n)
        for s in SIDES:
            # fingers move with little force until they grip: compliant where the contacts are a
            # few mm off the planned ones
            self.force[self.model.indices(self.model.side_joints(s))] = cfg.finger_approach_torque_nm
            self.gain[self.model.indices(self.model.side_joints(s))] = cfg.finger_position_gain
            self.force[robot.arm[s]] = cfg.arm_torque_nm
            self.gain[robot.arm[s]] = cfg.arm_position_gain

    # -------------------------------------------------------------- setup / teardown
    def setup(self) -> None:
        w, k, cfg = self.w, self.k, self.cfg
        par = p.getPhysicsEngineParameters(**k)
        self.saved = (
            (par["gravityAccelerationX"], par["gravityAccelerationY"], par["gravityAccelerationZ"]),
            par["fixedTimeStep"], par["numSolverIterations"],
        )
        self.static_pose = None
        if w.object_id is not None:
            self.static_pose = p.getBasePositionAndOrientation(w.object_id, **k)
            p.resetBasePositionAndOrientation(w.object_id, [0.0, 0.0, HIDDEN_Z_M], [0, 0, 0, 1], **k)
        p.setGravity(0.0, 0.0, -GRAVITY_M_S2, **k)
        p.setTimeStep(cfg.timestep_s, **k)
        p.setPhysicsEngineParameter(numSolverIterations=cfg.solver_iterations, **k)
        body = self.body = w.dynamic_object(self.mass)
        links = list(range(-1, p.getNumJoints(body, **k)))
        share = self.mass / len(links)
        for li in links:
            info = p.getDynamicsInfo(body, li, **k)
            m0, inertia = info[0], np.asarray(info[2])
            scale = share / m0 if m0 > 0 else 1.0
            p.changeDynamics(body, li, mass=share, localInertiaDiagonal=(inertia * scale).tolist(),
                             lateralFriction=cfg.mu, spinningFriction=cfg.spinning_friction_m, rollingFriction=0.0,
                             linearDamping=0.0, angularDamping=0.0, frictionAnchor=0, **k)
        w.reset_dynamic_object()
        self.rest_com = np.array(p.getBasePositionAndOrientation(body, **k)[0])
        if w.support_top_z is not None:
            # rest the body's lowest point on the support (the decomposition's hulls do not reach
            # exactly as low as the mesh): no drop, no bounce
            pos, orn = p.getBasePositionAndOrientation(body, **k)
            low = _lowest_point(body, k)
            p.resetBasePositionAndOrientation(body, [pos[0], pos[1], pos[2] + w.support_top_z + REST_GAP_M - low], orn, **k)
        for li in range(-1, p.getNumJoints(w.robot, **k)):
            p.changeDynamics(w.robot, li, lateralFriction=1.0, spinningFriction=0.0, rollingFriction=0.0, **k)
        for idx in self.finger_joints:
            p.changeDynamics(w.robot, self.r.joints[idx], jointDamping=cfg.finger_joint_damping, **k)
        for li in self.r.finger_links:
            inertia = np.asarray(p.getDynamicsInfo(w.robot, li, **k)[2])
            p.changeDynamics(w.robot, li, localInertiaDiagonal=np.maximum(inertia, cfg.finger_link_inertia_kgm2).tolist(), **k)
        if w.support_id is not None:
            # Bullet: rolling = a.rolling * b.friction + b.rolling * a.friction, so support.rolling * mu
            r = cfg.support_rolling_friction_m / cfg.mu
            p.changeDynamics(w.support_id, -1, lateralFriction=1.0, rollingFriction=r, spinningFriction=r, **k)
        if self.record:
            mesh = w.object_mesh
            com = np.array(p.getBasePositionAndOrientation(body, **k)[0])
            vis = p.createVisualShape(
                p.GEOM_MESH, vertices=(np.asarray(mesh.vertices) - com).tolist(),
                indices=np.asarray(mesh.faces).ravel().tolist(), rgbaColor=[0.85, 0.55, 0.15, 1.0], **k,
            )
            self.visual = p.createMultiBody(0, -1, vis, basePosition=com.tolist(), **k)

    def teardown(self) -> np.ndarray:
        w, k = self.w, self.k
        q = self.joint_q()
        if self.visual is not None:
            p.removeBody(self.visual, **k)
            self.visual = None
        if self.static_pose is not None and w.object_id is not None:
            p.resetBasePositionAndOrientation(w.object_id, *self.static_pose, **k)
        g, dt, iters = self.saved
        p.setGravity(*g, **k)
        p.setTimeStep(dt, **k)
        p.setPhysicsEngineParameter(numSolverIterations=iters, **k)
        w.set_q(np.clip(q, self.model.lower, self.model.upper))
        return q

    # -------------------------------------------------------------- state
    def joint_q(self) -> np.ndarray:
        return np.array([s[0] for s in p.getJointStates(self.w.robot, self.r.joints, **self.k)])

    def object_pose(self) -> tuple[np.ndarray, np.ndarray]:
        pos, orn = p.getBasePositionAndOrientation(self.body, **self.k)
        return np.array(pos), _rot(orn)

    def palm_poses(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        out = {}
        for s, li in self.r.palm_links.items():
            st = p.getLinkState(self.w.robot, li, computeForwardKinematics=True, **self.k)
            out[s] = (np.array(st[4]), _rot(st[5]))
        return out

    def contact_positions(self) -> np.ndarray:
        sts = p.getLinkStates(self.w.robot, self.r.contact_links, computeForwardKinematics=True, **self.k)
        return np.array([s[4] for s in sts])

    def in_palm_frames(self, obj_points: np.ndarray) -> np.ndarray:
        """(6,3) object-fixed points (object frame) -> their hand's palm frame, now."""
        po, Ro = self.object_pose()
        world_pts = obj_points @ Ro.T + po
        palms = self.palm_poses()
        out = np.empty_like(world_pts)
        for i, s in enumerate(SIDES):
            pp, Rp = palms[s]
            rows = slice(3 * i, 3 * i + 3)
            out[rows] = (world_pts[rows] - pp) @ Rp
        return out

    def touching_fingers(self) -> int:
        links = {c[3] for c in p.getContactPoints(self.w.robot, self.body, **self.k)}
        return sum(1 for t in self.r.touch_links if t & links)

    def touches_support(self) -> bool:
        if self.w.support_id is None:
            return False
        return bool(p.getContactPoints(self.body, self.w.support_id, **self.k))

    # -------------------------------------------------------------- stepping
    def command(self, q: np.ndarray, qd: np.ndarray | None = None, force: np.ndarray | None = None) -> None:
        qd = np.zeros(len(q)) if qd is None else qd
        p.setJointMotorControlArray(
            self.w.robot, self.r.joints, p.POSITION_CONTROL, targetPositions=q.tolist(), targetVelocities=qd.tolist(),
            forces=(self.force if force is None else force).tolist(), positionGains=self.gain.tolist(),
            velocityGains=[1.0] * len(q), **self.k,
        )

    def step(self) -> None:
        p.stepSimulation(**self.k)
        self.w.forget_q()  # the joints have moved: the next set_q writes all of them
        self.steps += 1
        if self.record and self.steps % self.frame_every == 0:
            self.snapshot()

    def snapshot(self) -> None:
        t = time.perf_counter()
        pos, orn = p.getBasePositionAndOrientation(self.body, **self.k)
        if self.visual is not None:
            p.resetBasePositionAndOrientation(self.visual, pos, orn, **self.k)
        target = self.rest_com
        eye = target + np.asarray(self.cfg.camera_offset_m)
        self.frames.append(self.w.render(self.cfg.frame_width, self.cfg.frame_height, eye=tuple(eye),
                                         target=tuple(target), fov=self.cfg.camera_fov_deg))
        self.render_s += time.perf_counter() - t

    @property
    def t(self) -> float:
        return self.steps * self.cfg.timestep_s

    def n_steps(self, seconds: float) -> int:
        return int(round(seconds / self.cfg.timestep_s))


def _wrench_schedule(cfg: ExecutionConfig, mass_kg: float, rng: np.random.Generator | None) -> list[tuple[str, np.ndarray]]:
    order = list(WRENCH_AXES)
    if rng is not None:
        order = [order[i] for i in rng.permutation(len(order))]
    f = cfg.test_force_fraction * mass_kg * GRAVITY_M_S2
    out = []
    for name in order:
        v = np.zeros(6)
        axis = "xyz".index(name[2])
        v[axis + (3 if name[1] == "t" else 0)] = (1.0 if name[0] == "+" else -1.0) * (f * cfg.test_lever_m if name[1] == "t" else f)
        out.append((name, v))
    return out


def execute_grasp(
    world,
    path: np.ndarray,
    *,
    mass_kg: float,
    config: ExecutionConfig | None = None,
    record: bool = False,
    rng: np.random.Generator | None = None,
) -> ExecutionResult:
    """Execute a grasp in ``world`` (a :class:`~toolkit.robot.world.World` with the object loaded
    by ``load_object`` and, normally, its support): follow ``path`` ((k, n) joint waypoints in
    ``world.model.joint_names`` order, k >= 1, the last one the grasp configuration with the
    fingertips on the contacts), squeeze, lift, hold and judge (module docstring).

    ``mass_kg``: the object's mass; ``record``: render frames (``config.fps`` per simulated
    second; load the World with ``visuals=True`` to see the robot's meshes); ``rng``: shuffles
    the order of the test wrenches.  Raises :class:`InputError` for a malformed path or a
    World without object.
    """
    cfg = config or ExecutionConfig()
    t_wall, t_cpu = time.perf_counter(), time.process_time()
    model = world.model
    path = np.atleast_2d(np.asarray(path, dtype=float))
    if path.ndim != 2 or path.shape[1] != model.n or len(path) < 1 or not np.all(np.isfinite(path)):
        raise InputError(f"execute_grasp: path must be (k, {model.n}) finite joint values, got shape {path.shape}")
    if not all(model.within_limits(q, tol=1e-6) for q in path):
        raise InputError("execute_grasp: a path waypoint is outside the joint limits")
    if not (np.isfinite(mass_kg) and mass_kg > 0):
        raise InputError(f"execute_grasp: mass_kg must be positive, got {mass_kg}")
    if world.object_mesh is None:
        raise InputError("execute_grasp: the World has no object (load_object first)")
    robot = _Robot.create(world)
    q_grasp = path[-1].copy()
    lift = palm_lift_waypoints(robot, q_grasp, cfg.lift_m)
    lift_error = palm_height_error(robot, q_grasp, lift[-1], cfg.lift_m)

    s = _Session(world, robot, cfg, mass_kg, record)
    phases: dict[str, float] = {}
    wrench_names: list[str] = []
    try:
        s.setup()
        world.set_q(path[0])
        s.command(path[0])
        placed_pos, placed_rot = s.object_pose()
        for _ in range(s.n_steps(cfg.settle_s)):
            s.step()
        rest_pos, rest_rot = s.object_pose()
        phases["settle"] = s.t
        # an object that does not stay where it was placed (it topples, rolls off) is not the
        # object the grasp was planned on
        settle_move = float(np.linalg.norm(rest_pos - placed_pos))
        settle_turn = float(np.degrees(np.arccos(np.clip((np.trace(placed_rot.T @ rest_rot) - 1.0) / 2.0, -1.0, 1.0))))

        # approach
        track = _Track(path, path_durations(model, path, cfg.arm_speed_rad_s, cfg.finger_speed_rad_s, cfg.timestep_s), cfg.ramp_s)
        t0 = s.t
        for _ in range(s.n_steps(track.duration)):
            q, qd = track.at(s.t - t0)
            s.command(q, qd)
            s.step()
        phases["approach"] = s.t

        # grip: targets ramp past the contacts, force-limited
        grip = plan_grip(robot, cfg, q_grasp, world.object_mesh, s.rest_com, mass_kg, s.force)
        offset, force = grip.offset, grip.force_limit
        # the fingers start from where the approach left them (against the object), arms at the grasp
        start = q_grasp.copy()
        fingers = np.array(s.finger_joints)
        start[fingers] = s.joint_q()[fingers]
        n_close = s.n_steps(cfg.close_s)
        for i in range(n_close + s.n_steps(cfg.grip_settle_s)):
            u = min(1.0, (i + 1) / max(1, n_close))
            s.command(np.clip(start + u * offset, model.lower, model.upper), force=force)
            s.step()
        phases["grip"] = s.t
        squeeze = np.clip(start + offset, model.lower, model.upper)

        if cfg.friction_anchor:  # from now on the grip holds: sticking contacts must not creep
            for li in range(-1, p.getNumJoints(s.body, **s.k)):
                p.changeDynamics(s.body, li, frictionAnchor=1, **s.k)

        # reference: the contacts' points on the object, in each hand's palm frame
        po, Ro = s.object_pose()
        shift = float(np.linalg.norm(po - rest_pos))
        obj_pts = (s.contact_positions() - po) @ Ro
        ref = s.in_palm_frames(obj_pts)
        start_z = rest_pos[2]

        disp, held_until, dropped = 0.0, s.t, False
        t_lift0 = s.t

        def measure() -> bool:
            nonlocal disp, held_until
            d = float(np.linalg.norm(s.in_palm_frames(obj_pts) - ref, axis=1).max())
            disp = max(disp, d)
            if disp <= cfg.drop_tolerance_m:
                held_until = s.t
            return cfg.stop_on_drop and disp > 2 * cfg.drop_tolerance_m

        # lift: arm joints along the palm-raising waypoints, fingers still squeezing
        lift_targets = lift.copy()
        for s_ in SIDES:
            for f in FINGERS:
                idx = robot.finger[(s_, f)]
                lift_targets[:, idx] = squeeze[idx]
        lt = _Track(lift_targets, np.full(len(lift) - 1, cfg.lift_m / cfg.lift_speed_m_s / max(1, len(lift) - 1)), cfg.ramp_s)
        t0 = s.t
        for i in range(s.n_steps(lt.duration)):
            q, qd = lt.at(s.t - t0)
            s.command(q, qd, force=force)
            s.step()
            if i % SAMPLE_EVERY == 0 and measure():
                dropped = True
                break
        phases["lift"] = s.t

        # hold, optionally with test wrenches
        if not dropped:
            q_top = lift_targets[-1]
            s.command(q_top, force=force)
            n_hold = s.n_steps(cfg.hold_s)
            schedule = _wrench_schedule(cfg, mass_kg, rng) if cfg.test_wrenches else []
            per = max(1, n_hold // len(schedule)) if schedule else n_hold + 1
            for i in range(n_hold):
                if schedule and i // per < len(schedule):
                    name, v = schedule[i // per]
                    if i % per == 0:
                        wrench_names.append(name)
                    pos = p.getBasePositionAndOrientation(s.body, **s.k)[0]
                    if np.any(v[:3]):
                        p.applyExternalForce(s.body, -1, v[:3].tolist(), list(pos), p.WORLD_FRAME, **s.k)
                    else:
                        p.applyExternalTorque(s.body, -1, v[3:].tolist(), p.WORLD_FRAME, **s.k)
                s.step()
                if i % SAMPLE_EVERY == 0 and measure():
                    dropped = True
                    break
            phases["hold"] = s.t
        measure()

        end_pos, _ = s.object_pose()
        rise = float(end_pos[2] - start_z)
        on_support = s.touches_support()
        touching = s.touching_fingers()
    finally:
        q_final = s.teardown()

    if settle_move > SETTLE_MOVE_TOL_M or settle_turn > SETTLE_TURN_TOL_DEG:
        reason = (f"the object is not at rest on its support: it moved {settle_move * 1e3:.0f} mm and turned "
                  f"{settle_turn:.0f} deg while settling, before the robot moved (the grasp was planned on its pose)")
    elif lift_error > LIFT_TOL_M:
        reason = f"the arms cannot raise the palms {cfg.lift_m * 1e3:.0f} mm (kinematic error {lift_error * 1e3:.0f} mm)"
    elif disp > cfg.drop_tolerance_m:
        reason = f"object moved {disp * 1e3:.0f} mm relative to the hands (tolerance {cfg.drop_tolerance_m * 1e3:.0f} mm)"
    elif rise < cfg.lift_m - cfg.drop_tolerance_m:
        reason = f"object rose {rise * 1e3:.0f} mm of {cfg.lift_m * 1e3:.0f} mm"
    elif on_support:
        reason = "object still touches the support"
    else:
        reason = ""
    wall = time.perf_counter() - t_wall
    cpu = time.process_time() - t_cpu
    sim = s.t
    return ExecutionResult(
        lifted=not reason,
        reason=reason,
        lift_height_m=rise,
        object_displacement_m=disp,
        held_s=max(0.0, held_until - t_lift0),
        shift_before_lift_m=shift,
        grip=grip.mode,
        grip_force_min_n=grip.normal_range_n[0],
        grip_force_max_n=grip.normal_range_n[1],
        grip_scale=grip.scale,
        grip_safety=grip.safety,
        contacts_at_end=touching,
        sim_time_s=sim,
        wall_time_s=wall,
        render_time_s=s.render_s,
        realtime_factor=sim / max(wall - s.render_s, 1e-9),
        cpu_time_s=cpu,
        phases=phases,
        wrenches=wrench_names,
        frames=s.frames,
        q_final=q_final,
    )


# ------------------------------------------------------------------------------------ paths, media
#: retreat directions of the pre-grasp, in the order tried: ``back`` (palm away from its
#: contacts' centroid), ``up``, both, ``out`` (the contacts' centroid away from the object's
#: centre, not downwards: slides a pinch off the wall it straddles, the fingers on the inner face)
APPROACH_DIRECTIONS = ("back", "up", "back_up", "out")


def approach_path(
    world, q_grasp: np.ndarray, q_start: np.ndarray | None = None, open_rad: tuple[float, ...] = (0.35, 0.6),
    retreat_m: float = 0.08, check: bool = True,
) -> np.ndarray:
    """A simple final approach to a grasp, for tests and demonstrations (not a motion planner):
    the pre-grasp -> the arms at the grasp, fingers still open -> the grasp.  In the pre-grasp
    each palm is ``retreat_m`` away (orientation kept) and the fingers are opened by an angle
    of ``open_rad`` against the joint torques that push the pads outwards.  The palms retreat
    ``back`` (away from their contacts' centroid), ``up``, or both; with ``check`` the first
    direction and opening whose path :func:`path_collisions` finds clean is returned (else the
    first one).  (3, n) model order, or (4, n) with ``q_start`` first (a straight joint-space
    segment from it, not checked: only sensible when a planner has checked it)."""
    q_grasp = np.asarray(q_grasp, dtype=float)
    first = None
    for pre, opened in pregrasp_candidates(world, q_grasp, open_rad, retreat_m):
        way = np.array([pre, opened, q_grasp])
        if first is None:
            first = way
        if not check or not path_collisions(world, way):
            first = way
            break
    way = first
    if q_start is not None:
        way = np.vstack([np.asarray(q_start, dtype=float)[None], way])
    return way


def pregrasp_candidates(world, q_grasp: np.ndarray, open_rad, retreat_m: float):
    """Pre-grasp poses of a grasp, in the order to try them: for each opening in ``open_rad``
    (radians, first the widest) and each retreat direction (APPROACH_DIRECTIONS), yields
    (the arms ``retreat_m`` back with the fingers open, the arms at the grasp with the
    fingers open), both (n,) in model order.  Used by :func:`approach_path` and by the plan
    stage (:mod:`toolkit.robot.motion`), which check them."""
    robot = _Robot.create(world)
    q_grasp = np.asarray(q_grasp, dtype=float)
    for rad in open_rad:
        opened = _opened(robot, q_grasp, rad)
        for direction in APPROACH_DIRECTIONS:
            yield _retreated(world, robot, q_grasp, opened, direction, retreat_m), opened


def _opened(robot: _Robot, q_grasp: np.ndarray, rad: float) -> np.ndarray:
    """q_grasp with each used finger turned back by ``rad`` (largest joint) against the joint
    torques that push its pad outwards."""
    model = robot.model
    opened = q_grasp.copy()
    _, pad = pad_normals(robot, q_grasp)
    for key, tau in finger_torques(robot, q_grasp, pad).items():
        idx = robot.finger[key]
        big = np.abs(tau).max()
        if big > 0:
            opened[idx] = q_grasp[idx] - rad * tau / big
    return np.clip(opened, model.lower, model.upper)


RETREAT_TOL = 1e-9  # m / rad: the pre-grasp palm pose error at which _retreated stops


def _retreated(world, robot: _Robot, q_grasp: np.ndarray, opened: np.ndarray, direction: str, dist: float) -> np.ndarray:
    """``opened`` with the arms moved so that each palm is ``dist`` away from its grasp pose
    along ``direction`` (orientation kept; damped least squares, Pinocchio)."""
    kin = robot.kin
    x = robot.to_kin(opened)
    kin.update(x)
    pts = world.contact_points(q_grasp)
    centre = np.asarray(world.object_mesh.bounds, dtype=float).mean(axis=0) if world.object_mesh is not None else None
    goals = {}
    for s in SIDES:
        palm, R = kin.frame_pose(kin.palm_frames[s])
        mid = np.mean([pts[(s, f)] for f in FINGERS], axis=0)
        back = palm - mid
        back /= max(np.linalg.norm(back), 1e-9)
        if direction == "out":  # never down, towards the support
            d = mid - centre if centre is not None else back.copy()
            d[2] = max(d[2], 0.0)
        else:
            d = {"back": back, "up": np.array([0.0, 0.0, 1.0]), "back_up": back + [0.0, 0.0, 1.0]}[direction]
        goals[s] = (palm + dist * d / np.linalg.norm(d), R)
    for _ in range(60):
        kin.update(x, jacobians=True)
        worst = 0.0
        for s in SIDES:
            fid = kin.palm_frames[s]
            dofs = kin.arm_dofs[s]
            e = _pose_error(kin.frame_pose(fid), goals[s])
            worst = max(worst, float(np.abs(e).max()))
            x[dofs] = np.clip(x[dofs] - damped_step(kin.frame_jacobian(fid)[:, dofs], e, 1e-2), kin.lower[dofs], kin.upper[dofs])
        if worst < RETREAT_TOL:
            break  # converged: the remaining iterations would move the joints by less than that
    return robot.to_model(x)


def path_collisions(world, path: np.ndarray, step_rad: float = 0.02) -> list[tuple[int, float, list]]:
    """Where a path (k, n) runs into the static object or the support: [(segment, fraction,
    offending pairs)], at most one entry per segment, joints sampled every ``step_rad``.  On the
    last segment (the fingers closing onto their contacts) the links allowed to touch the object
    may touch it; on the others nothing may.  Self-collision is not checked (the planner's
    business; execution simulates without it).  The World's robot is left at ``path[-1]``."""
    path = np.asarray(path, dtype=float)
    out = []
    for i in range(len(path) - 1):
        a, b = path[i], path[i + 1]
        last = i == len(path) - 2
        n = max(2, int(np.ceil(np.abs(b - a).max() / step_rad)) + 1)
        for u in np.linspace(0.0, 1.0, n)[1 if i else 0 :]:
            world.set_q(a + u * (b - a))
            hits = world.support_collisions() + world.object_collisions(world.touch_links if last else ())
            if hits:
                out.append((i, float(u), [tuple(h) for h in hits[:4]]))
                break
    world.set_q(path[-1])
    return out


def _pose_error(current: tuple[np.ndarray, np.ndarray], goal: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """(6,) [position error; small-angle rotation error] of a frame against its goal (world)."""
    (pos, R), (p0, R0) = current, goal
    Re = R @ R0.T
    return np.concatenate([pos - p0, 0.5 * np.array([Re[2, 1] - Re[1, 2], Re[0, 2] - Re[2, 0], Re[1, 0] - Re[0, 1]])])


def write_gif(frames, path: str | Path, fps: float = 10.0) -> Path:
    """An animated GIF of ``frames`` ((h, w, 3) uint8 arrays) at ``fps``, looping; parent
    directories are created.  Returns the path."""
    from PIL import Image

    frames = list(frames)
    if not frames:
        raise InputError("write_gif: no frames")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    imgs = [Image.fromarray(np.asarray(f, dtype=np.uint8)) for f in frames]
    imgs[0].save(path, save_all=True, append_images=imgs[1:], duration=max(20, int(round(1000.0 / fps))), loop=0)
    return path


def write_frames(frames, out_dir: str | Path, prefix: str = "frame") -> list[Path]:
    """Each frame as ``<out_dir>/<prefix>_0000.png`` ...; returns the paths."""
    from PIL import Image

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for i, f in enumerate(frames):
        pth = out_dir / f"{prefix}_{i:04d}.png"
        Image.fromarray(np.asarray(f, dtype=np.uint8)).save(pth)
        paths.append(pth)
    return paths
