"""Grasp execution in physics: approach, squeeze, lift 10 cm, hold, and say whether it held.

The one module of the execution that steps the simulator.  The controllers
(:mod:`toolkit.robot.controllers`) call :func:`execute_grasp` with their config and their grip
plan; the grip statics are in :mod:`toolkit.robot.grip`, the lift's poses in
:mod:`toolkit.robot.pregrasp`.  :func:`execute_grasp` runs one grasp in a
:class:`~toolkit.robot.world.World` with gravity:

1. **setup** — the static collision mesh of the object is moved out of the way (and put back at
   the end) and replaced by the dynamic body (:meth:`World.dynamic_object`: the convex
   decomposition with the object's mass) resting on the support, which is left to settle;
2. **approach** — every joint follows ``path`` (waypoints in :class:`RobotModel` order, the last
   one the grasp configuration with the fingertips on the contacts) under ``POSITION_CONTROL``,
   time-parameterised at ``arm_speed_rad_s`` / ``finger_speed_rad_s`` with smooth start and stop
   (target velocities fed forward); the fingers move with little force
   (``finger_approach_torque_nm``), so that fingertips a few mm off their contacts (the IK's
   tolerance) touch down instead of shoving the object;
3. **grip** — the thumb, index and middle fingers of both hands squeeze as the controller's
   grip plan says (:func:`~toolkit.robot.grip.plan_grip`): per finger, the one joint that
   presses the pad most directly into the surface is force-limited to what the planned force
   needs (times ``push_margin``), its target ``squeeze_rad`` past the contact, while the
   finger's other joints hold their angles stiffly;
4. **lift** — both palms move ``lift_m`` straight up, orientation kept (arm joint targets from
   damped least squares on the palm frames' Jacobians, Pinocchio), fingers still squeezing;
5. **hold** — ``hold_s`` seconds;
6. **verdict** — ``lifted`` when, at the end of the lift, the object had risen at least
   ``lift_m - drop_tolerance_m``, no longer touched the support and had never moved more than
   ``drop_tolerance_m`` relative to the hands; ``held`` when that was still so at the end of
   the hold (the execution's success).  The motion relative to the hands is measured at the six
   fingertip contacts: each contact's point on the object, expressed in its hand's palm frame,
   against where it was when the lift began;
7. **disturbance** — of a held object: a force of ``disturbance_fraction`` times its weight at
   its centre of mass along +x, -x, +y, -y, +z, -z in turn, ``disturbance_s`` each; a
   direction is held when the object moved at most ``drop_tolerance_m`` relative to the hands
   during its push (from where it was when that push began).  It does not change the
   verdict; the test stops at the first direction that loses the object (2x the tolerance).

Contact model: Bullet multiplies the two bodies' friction coefficients, so the object gets
its own friction (the object's ``friction``, 0.4 in the catalog as in the paper) and every
robot link and the support get 1.0: every contact involving the object has the object's
friction.  Fingertips have no rolling or torsional friction (the
paper's point contacts with friction); Bullet's friction anchors are switched on for the object
once it is gripped (without them sticking contacts creep under the load).  The support has a
rolling resistance (``support_rolling_friction_m``, like a mat): on the hard table a ball's
convex decomposition would roll onto a facet, centimetres away from the pose the grasp was
planned for.  Robot self-collision is off in physics (the URDF is loaded without
``URDF_USE_SELF_COLLISION``; the planner checks it); robot-object, robot-support and
object-support contacts are on.

The object's dynamics: its mass, its centre of mass and the diagonal of its inertia tensor
(world axes, uniform density) are the mesh's (:func:`object_inertia`), whatever the convex
decomposition's parts; only their shapes collide.

Torques and dynamics: UR5 joint limits (150 Nm shoulder and elbow, 28 Nm wrists); the
Allegro's rated 0.7 Nm per finger joint (``finger_torque_nm``): six fingertips at mu 0.4 need a
normal force of ``m g / 0.4`` in all, about 50 N for 2 kg, so fingertips carry the light bulky
objects, not the 2-5 kg ones.  Two changes to the
vendor model are needed for a stable simulation: the finger joints' URDF damping (10 N m s/rad)
is replaced by ``finger_joint_damping`` (Bullet applies damping explicitly, and on links of 1e-6
kg m^2 that explodes), and finger links get at least ``finger_link_inertia_kgm2`` (the reflected
inertia of the geared motors).  The constraint solver needs many iterations
(``solver_iterations``) for six fingertips squeezing a heavy body between two arms; a 1/120 s
step, twice Bullet's default 1/240 s, halves their cost per simulated second.

After the call the World holds the robot at its final measured configuration (``set_q``), the
static object back in place for collision queries, and the dynamic body where the execution
left it; gravity, time step and solver iterations are restored (the robot keeps the friction,
damping and inertia changes, which matter only when stepping).  A second call starts over.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pybullet as p

from ..errors import InputError
from ..failures import Failure
from ..tolerances import LIFT_TOL_M, SETTLE_MOVE_TOL_M, SETTLE_TURN_TOL_DEG
from .description import FINGERS, SIDES
from .grip import AXIS_DIRECTIONS, GRAVITY_M_S2, GripPlan
from .kinematics import RobotJoints
from .pregrasp import palm_height_error, palm_lift_waypoints
from .urdf import FINGER_JOINT_NUMBERS, RobotModel

REST_GAP_M = 2e-4  # the dynamic body starts this far above the support
HIDDEN_Z_M = -100.0  # the static collision mesh waits here during an execution
SAMPLE_EVERY = 4  # steps between two measurements of the object relative to the hands

@dataclass
class ExecutionResult:
    """Outcome of one execution (see :func:`execute_grasp`).

    ``lifted``: the verdict; ``failure``, ``reason``: why not (None and empty when lifted);
    ``held``: the hold phase ran its whole length with the object within the tolerance;
    ``lift_height_m``: rise of
    the object's centre of mass at the end; ``object_displacement_m``: largest motion of the
    object relative to the hands (at the contacts, palm frames) from the start of the lift on;
    ``held_s``: simulated time the object stayed within the tolerance from the start of the lift;
    ``shift_before_lift_m``: how far the object moved between settling and the lift (the approach
    and the grip pushing it); ``grip``: ``'balanced'`` or ``'equal'`` (:class:`GripPlan`),
    ``grip_force_min_n`` / ``grip_force_max_n``: the weakest and strongest fingertip force
    commanded, ``grip_scale``: how much the finger torque limit scaled the forces down (1 = not),
    ``grip_safety``: their friction margin (:class:`GripPlan`);
    ``contacts_at_end``: fingertips (of 6) touching the object at the end; ``disturbance``:
    None when the test did not run (off, or the object was not held), else {``fraction_of_weight``,
    ``directions_held``, ``directions``, ``max_slip_m``, ``slip_m``: {axis: slip}}; ``sim_time_s``,
    ``wall_time_s`` (whole call), ``render_time_s``; ``realtime_factor`` = simulated time / wall
    time without rendering; ``cpu_time_s``: processor time of the call (a machine shared with
    other work stretches the wall time, not this); ``phases``: simulated time at the end of each phase; ``frames``: RGB
    images (only with ``record=True``); ``q_final``: measured joint angles at the end;
    ``frame_times``: the simulated time of each frame; ``replay``: the measured joint angles and
    object pose over the run (:class:`Replay`).
    """

    lifted: bool
    reason: str
    held: bool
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
    disturbance: dict[str, Any] | None = None
    frames: list[np.ndarray] = field(default_factory=list, repr=False)
    q_final: np.ndarray | None = field(default=None, repr=False)
    failure: Failure | None = None
    replay: "Replay | None" = field(default=None, repr=False)
    frame_times: list[float] = field(default_factory=list, repr=False)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready summary (no frames, no q)."""
        return {
            "lifted": bool(self.lifted),
            "held": bool(self.held),
            "failure": None if self.failure is None else self.failure.value,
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
            "disturbance": self.disturbance,
        }


@dataclass(frozen=True)
class Replay:
    """What physics measured during one execution, :data:`REPLAY_HZ` samples per simulated
    second (for replaying it, e.g. in ``toolkit view``).

    ``t``: (k,) simulated seconds; ``q``: (k, n) joint angles (``model.joint_names`` order);
    ``object_motion``: (k, 4, 4) rigid motions of the object relative to where it was loaded (a
    point ``x`` of the world-placed mesh is at ``T[:3, :3] @ x + T[:3, 3]`` at sample i);
    ``phases``: simulated time at the end of each phase (as ``ExecutionResult.phases``)."""

    t: np.ndarray
    q: np.ndarray
    object_motion: np.ndarray
    phases: dict[str, float]

    def phase_at(self, t: float) -> str:
        """The phase simulated time ``t`` is in (the last one past its end)."""
        for name, end in self.phases.items():
            if t <= end + 1e-9:
                return name
        return next(reversed(self.phases), "")


#: samples of the replay per simulated second
REPLAY_HZ = 30.0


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



# ------------------------------------------------------------------------------------ the run
def _rot(quat) -> np.ndarray:
    return np.array(p.getMatrixFromQuaternion(quat)).reshape(3, 3)


def object_inertia(mesh, mass_kg: float) -> np.ndarray:
    """(3,) the diagonal of ``mesh``'s inertia tensor about its centre of mass, world axes, for
    ``mass_kg`` (uniform density; a mesh that is not a closed volume: its convex hull's)."""
    body = mesh if mesh.is_volume else mesh.convex_hull
    return np.diag(np.asarray(body.moment_inertia, dtype=float)) * (mass_kg / float(body.mass))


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


@dataclass(frozen=True)
class _Links:
    """PyBullet indices of the robot body the execution drives and measures."""

    joints: list[int]  # PyBullet joint index of each model joint
    contact_links: list[int]  # the six contact frames (right t, i, m, left t, i, m)
    touch_links: list[set[int]]  # per contact: the links of that finger allowed to touch the object
    palm_links: dict[str, int]
    finger_links: list[int]  # every finger link (phalanges and tips, both hands)

    @classmethod
    def of(cls, world) -> "_Links":
        model = world.model
        touch = []
        for s in SIDES:
            for f in FINGERS:
                distal = f"{s}_link_{FINGER_JOINT_NUMBERS[f][-1]}.0"
                links = {distal, model.tip_links[s][f], model.contact_links[s][f]}
                touch.append({world.link_index(n) for n in links if n in model.link_names})
        return cls(
            world.joint_indices,
            [world.link_index(model.contact_links[s][f]) for s in SIDES for f in FINGERS],
            touch,
            {s: world.link_index(model.palm_links[s]) for s in SIDES},
            [world.link_index(n) for n in model.link_names if any(n.startswith(f"{s}_link_") for s in SIDES)],
        )


class PhysicsRun:
    """One execution: physics setup, stepping, measurements, restoring the World.

    ``cfg``: the controller's config (:mod:`toolkit.robot.controllers`); ``friction``: the
    object's Coulomb coefficient."""

    def __init__(self, world, joints: RobotJoints, cfg, mass_kg: float, friction: float, record: bool):
        self.w, self.cfg = world, cfg
        self.r = _Links.of(world)
        self.k = {"physicsClientId": world.client}
        self.mass = mass_kg
        self.mu = float(friction)
        self.record = record
        self.frames: list[np.ndarray] = []
        self.frame_t: list[float] = []  # simulated time of each frame
        self.samples: list[tuple[float, np.ndarray, np.ndarray]] = []  # (t, q, object motion)
        self.sample_every = max(1, int(round(1.0 / (REPLAY_HZ * cfg.timestep_s))))
        self.render_s = 0.0
        self.steps = 0
        self.realtime = bool(getattr(world, "gui", False))  # PyBullet's window: paced to the wall clock
        self.wall0: float | None = None
        self.frame_every = max(1, int(round(1.0 / (cfg.fps * cfg.timestep_s))))
        self.visual: int | None = None
        self.model = world.model
        n = self.model.n
        arm = np.concatenate([joints.arm[s] for s in SIDES])
        self.finger_joints = [i for i in range(n) if i not in set(arm.tolist())]
        self.force = np.empty(n)
        self.gain = np.empty(n)
        for s in SIDES:
            # fingers move with little force until they grip: compliant where the contacts are a
            # few mm off the planned ones
            self.force[self.model.indices(self.model.side_joints(s))] = cfg.finger_approach_torque_nm
            self.gain[self.model.indices(self.model.side_joints(s))] = cfg.finger_position_gain
            self.force[joints.arm[s]] = cfg.arm_torque_nm
            self.gain[joints.arm[s]] = cfg.arm_position_gain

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
        # every part's inertial frame is the body's centre of mass with world axes: equal shares
        # of the mass and of the mesh's own inertia there sum to the object's
        share = self.mass / len(links)
        inertia = object_inertia(w.object_mesh, self.mass) / len(links)
        for li in links:
            p.changeDynamics(body, li, mass=share, localInertiaDiagonal=inertia.tolist(),
                             lateralFriction=self.mu, spinningFriction=cfg.spinning_friction_m, rollingFriction=0.0,
                             linearDamping=0.0, angularDamping=0.0, frictionAnchor=0, **k)
        w.reset_dynamic_object()
        self.rest_com = np.array(p.getBasePositionAndOrientation(body, **k)[0])
        # the mesh as loaded is where the body is now: motions are taken relative to this pose
        self.loaded_pose = self.object_pose()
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
            r = cfg.support_rolling_friction_m / self.mu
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
        if self.realtime:  # someone is watching: no faster than real time
            if self.wall0 is None:
                self.wall0 = time.perf_counter()
            ahead = self.t - (time.perf_counter() - self.wall0)
            if ahead > 0:
                time.sleep(ahead)
        p.stepSimulation(**self.k)
        self.w.forget_q()  # the joints have moved: the next set_q writes all of them
        self.steps += 1
        if self.steps % self.sample_every == 0:
            self.sample()
        if self.record and self.steps % self.frame_every == 0:
            self.snapshot()

    def sample(self) -> None:
        pos, R = self.object_pose()
        p0, R0 = self.loaded_pose
        T = np.eye(4)
        T[:3, :3] = R @ R0.T
        T[:3, 3] = pos - T[:3, :3] @ p0
        self.samples.append((self.t, self.joint_q(), T))

    def replay(self, phases: dict[str, float]) -> Replay:
        if not self.samples:
            n = self.model.n
            return Replay(np.zeros(0), np.zeros((0, n)), np.zeros((0, 4, 4)), dict(phases))
        t, q, T = zip(*self.samples)
        return Replay(np.array(t), np.array(q), np.array(T), dict(phases))

    def snapshot(self) -> None:
        t = time.perf_counter()
        pos, orn = p.getBasePositionAndOrientation(self.body, **self.k)
        if self.visual is not None:
            p.resetBasePositionAndOrientation(self.visual, pos, orn, **self.k)
        target = self.rest_com
        eye = target + np.asarray(self.cfg.camera_offset_m)
        self.frame_t.append(self.t)
        self.frames.append(self.w.render(self.cfg.frame_width, self.cfg.frame_height, eye=tuple(eye),
                                         target=tuple(target), fov=self.cfg.camera_fov_deg))
        self.render_s += time.perf_counter() - t

    @property
    def t(self) -> float:
        return self.steps * self.cfg.timestep_s

    def n_steps(self, seconds: float) -> int:
        return int(round(seconds / self.cfg.timestep_s))


def _verdict(cfg, settle_move: float, settle_turn: float, lift_error: float, disp: float, rise: float,
             on_support: bool, lift_ok: bool) -> tuple[Failure | None, str]:
    """(failure, reason) of an execution (module docstring, step 6): None and "" when held."""
    failure = None
    if settle_move > SETTLE_MOVE_TOL_M or settle_turn > SETTLE_TURN_TOL_DEG:
        failure = Failure.NOT_AT_REST
        reason = (f"the object is not at rest on its support: it moved {settle_move * 1e3:.0f} mm and turned "
                  f"{settle_turn:.0f} deg while settling, before the robot moved (the grasp was planned on its pose)")
    elif lift_error > LIFT_TOL_M:
        failure = Failure.PALMS_CANNOT_LIFT
        reason = f"the arms cannot raise the palms {cfg.lift_m * 1e3:.0f} mm (kinematic error {lift_error * 1e3:.0f} mm)"
    elif disp > cfg.drop_tolerance_m:
        failure = Failure.SLIPPED
        reason = f"object moved {disp * 1e3:.0f} mm relative to the hands (tolerance {cfg.drop_tolerance_m * 1e3:.0f} mm)"
    elif rise < cfg.lift_m - cfg.drop_tolerance_m:
        failure = Failure.NOT_RAISED
        reason = f"object rose {rise * 1e3:.0f} mm of {cfg.lift_m * 1e3:.0f} mm"
    elif on_support:
        failure = Failure.ON_SUPPORT
        reason = "object still touches the support"
    elif not lift_ok:
        failure = Failure.NOT_RAISED
        reason = "the object was not clear of the support, within the tolerance, when the lift ended"
    else:
        reason = ""
    return failure, reason


def _disturb(s, cfg, mass_kg: float, where: Callable[[], np.ndarray]) -> dict[str, Any]:
    """The disturbance test of a held object (module docstring, step 7): each axis force in turn,
    the slip of each push measured from where the object was in the hands when it began
    (``where()``: the contacts' points on the object in the palm frames, (6, 3))."""
    force = cfg.disturbance_fraction * mass_kg * GRAVITY_M_S2
    n = max(1, s.n_steps(cfg.disturbance_s))
    slips: dict[str, float] = {}
    for name, d in AXIS_DIRECTIONS:
        start = where()
        slip = 0.0
        for i in range(n):
            pos = p.getBasePositionAndOrientation(s.body, **s.k)[0]
            p.applyExternalForce(s.body, -1, (force * np.asarray(d)).tolist(), list(pos), p.WORLD_FRAME, **s.k)
            s.step()
            if i % SAMPLE_EVERY == 0 or i == n - 1:
                slip = max(slip, float(np.linalg.norm(where() - start, axis=1).max()))
                if slip > 2 * cfg.drop_tolerance_m:
                    break
        slips[name] = slip
        if slip > 2 * cfg.drop_tolerance_m:
            break  # the object is lost: the directions not tried are not held
    held = sum(v <= cfg.drop_tolerance_m for v in slips.values())
    return {"fraction_of_weight": float(cfg.disturbance_fraction), "directions_held": int(held),
            "directions": len(AXIS_DIRECTIONS), "max_slip_m": float(max(slips.values())),
            "slip_m": {k: float(v) for k, v in slips.items()}}


GripFn = Callable[[np.ndarray, Any, np.ndarray, float, np.ndarray], GripPlan]


def execute_grasp(
    world,
    path: np.ndarray,
    *,
    joints: RobotJoints,
    config,
    grip: GripFn,
    mass_kg: float,
    friction: float,
    record: bool = False,
) -> ExecutionResult:
    """Execute a grasp in ``world`` (a :class:`~toolkit.robot.world.World` with the object loaded
    by ``load_object`` and, normally, its support): follow ``path`` ((k, n) joint waypoints in
    ``world.model.joint_names`` order, k >= 1, the last one the grasp configuration with the
    fingertips on the contacts), squeeze, lift, hold and judge (module docstring).

    ``joints``: the kinematics of the palm lift; ``config``: the controller's config;
    ``grip(q_grasp, mesh, com, mass_kg, base_force)``: the controller's :class:`GripPlan` at the
    grasp; ``mass_kg``, ``friction``: the object's mass and Coulomb coefficient; ``record``:
    render frames (``config.fps`` per simulated second; load the World with ``visuals=True`` to
    see the robot's meshes).  Raises
    :class:`InputError` for a malformed path or a World without object.
    """
    cfg = config
    t_wall, t_cpu = time.perf_counter(), time.process_time()
    model = world.model
    path = np.atleast_2d(np.asarray(path, dtype=float))
    if path.ndim != 2 or path.shape[1] != model.n or len(path) < 1 or not np.all(np.isfinite(path)):
        raise InputError(f"execute_grasp: path must be (k, {model.n}) finite joint values, got shape {path.shape}")
    if not all(model.within_limits(q, tol=1e-6) for q in path):
        raise InputError("execute_grasp: a path waypoint is outside the joint limits")
    if not (np.isfinite(mass_kg) and mass_kg > 0):
        raise InputError(f"execute_grasp: mass_kg must be positive, got {mass_kg}")
    if not (np.isfinite(friction) and friction > 0):
        raise InputError(f"execute_grasp: friction must be positive, got {friction}")
    if world.object_mesh is None:
        raise InputError("execute_grasp: the World has no object (load_object first)")
    q_grasp = path[-1].copy()
    lift = palm_lift_waypoints(joints, q_grasp, cfg.lift_m)
    lift_error = palm_height_error(joints, q_grasp, lift[-1], cfg.lift_m)

    s = PhysicsRun(world, joints, cfg, mass_kg, friction, record)
    phases: dict[str, float] = {}
    disturbance = None
    lift_ok = False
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
        plan = grip(q_grasp, world.object_mesh, s.rest_com, mass_kg, s.force)
        offset, force = plan.offset, plan.force_limit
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

        def where() -> np.ndarray:
            return s.in_palm_frames(obj_pts)

        def measure() -> bool:
            nonlocal disp, held_until
            disp = max(disp, float(np.linalg.norm(where() - ref, axis=1).max()))
            if disp <= cfg.drop_tolerance_m:
                held_until = s.t
            return cfg.stop_on_drop and disp > 2 * cfg.drop_tolerance_m

        # lift: arm joints along the palm-raising waypoints, fingers still squeezing
        lift_targets = lift.copy()
        for s_ in SIDES:
            for f in FINGERS:
                idx = joints.finger[(s_, f)]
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
        if not dropped:
            measure()
            lift_ok = (disp <= cfg.drop_tolerance_m and s.object_pose()[0][2] - start_z >= cfg.lift_m - cfg.drop_tolerance_m
                       and not s.touches_support())

        # hold
        if not dropped:
            q_top = lift_targets[-1]
            s.command(q_top, force=force)
            for i in range(s.n_steps(cfg.hold_s)):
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
        failure, reason = _verdict(cfg, settle_move, settle_turn, lift_error, disp, rise, on_support, lift_ok)

        # disturbance: the held object pushed along each axis in turn
        if failure is None and cfg.disturbance_fraction > 0:
            disturbance = _disturb(s, cfg, mass_kg, where)
            phases["disturbance"] = s.t
    finally:
        q_final = s.teardown()

    wall = time.perf_counter() - t_wall
    cpu = time.process_time() - t_cpu
    sim = s.t
    return ExecutionResult(
        lifted=lift_ok and failure is not Failure.NOT_AT_REST,
        reason=reason,
        held=failure is None,
        lift_height_m=rise,
        object_displacement_m=disp,
        held_s=max(0.0, held_until - t_lift0),
        shift_before_lift_m=shift,
        grip=plan.mode,
        grip_force_min_n=plan.normal_range_n[0],
        grip_force_max_n=plan.normal_range_n[1],
        grip_scale=plan.scale,
        grip_safety=plan.safety,
        contacts_at_end=touching,
        sim_time_s=sim,
        wall_time_s=wall,
        render_time_s=s.render_s,
        realtime_factor=sim / max(wall - s.render_s, 1e-9),
        cpu_time_s=cpu,
        phases=phases,
        disturbance=disturbance,
        frames=s.frames,
        q_final=q_final,
        failure=failure,
        replay=s.replay(phases),
        frame_times=s.frame_t,
    )
