"""Arm poses around a grasp, with no simulator of their own: the pre-grasp (fingers opened,
palms backed off) the plan stage approaches from, and the palm lift the execution follows.

Configurations are (n,) in the robot model's joint order; the palms' poses are solved by damped
least squares on their Jacobians (Pinocchio).  ``world`` is the query's
:class:`~toolkit.robot.world.World`: its forward kinematics places the fingertips and its
collision queries check a path.
"""

from __future__ import annotations

import numpy as np

from ..linalg import damped_step, pose_error
from ..tolerances import PALM_POSE_TOL
from .description import FINGERS, SIDES
from .grip import finger_torques, pad_normals
from .kinematics import RobotJoints, load_kinematics


def palm_lift_waypoints(robot: RobotJoints, q: np.ndarray, dz: float, step_m: float = 0.005, iters: int = 4) -> np.ndarray:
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
                e = pose_error(kin.frame_pose(fid), (p0 + [0.0, 0.0, dz * k / n], R0))
                dofs = kin.arm_dofs[s]
                J = kin.frame_jacobian(fid)[:, dofs]
                x[dofs] = np.clip(x[dofs] - damped_step(J, e, 1e-3), kin.lower[dofs], kin.upper[dofs])
        out.append(robot.to_model(x))
    return np.array(out)


def palm_height_error(robot: RobotJoints, q_start: np.ndarray, q_end: np.ndarray, dz: float) -> float:
    """Largest palm position error (m) of ``q_end`` against ``q_start``'s palms raised by dz."""
    kin = robot.kin
    kin.update(robot.to_kin(q_start))
    start = {s: kin.frame_pose(kin.palm_frames[s])[0] for s in SIDES}
    kin.update(robot.to_kin(q_end))
    return max(float(np.linalg.norm(kin.frame_pose(kin.palm_frames[s])[0] - start[s] - [0, 0, dz])) for s in SIDES)



#: retreat directions of the pre-grasp, in the order tried: ``back`` (palm away from its
#: contacts' centroid), ``up``, both, ``out`` (the contacts' centroid away from the object's
#: centre, not downwards: slides a pinch off the wall it straddles, the fingers on the inner face)
APPROACH_DIRECTIONS = ("back", "up", "back_up", "out")


def approach_path(
    world, q_grasp: np.ndarray, q_start: np.ndarray | None = None, open_rad: tuple[float, ...] = (0.35, 0.6),
    retreat_m: float = 0.08, check: bool = True, joints: RobotJoints | None = None,
) -> np.ndarray:
    """A simple final approach to a grasp, for tests and demonstrations (not a motion planner):
    the pre-grasp -> the arms at the grasp, fingers still open -> the grasp.  In the pre-grasp
    each palm is ``retreat_m`` away (orientation kept) and the fingers are opened by an angle
    of ``open_rad`` against the joint torques that push the pads outwards.  The palms retreat
    ``back`` (away from their contacts' centroid), ``up``, or both; with ``check`` the first
    direction and opening whose path :func:`path_collisions` finds clean is returned (else the
    first one).  (3, n) model order, or (4, n) with ``q_start`` first (a straight joint-space
    segment from it, not checked: only sensible when a planner has checked it).  ``joints``:
    the kinematics to solve the palm poses with (default: a new one of the world's model)."""
    q_grasp = np.asarray(q_grasp, dtype=float)
    joints = joints or RobotJoints.create(world.model, load_kinematics())
    first = None
    for pre, opened in pregrasp_candidates(world, joints, q_grasp, open_rad, retreat_m):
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


def pregrasp_candidates(world, robot: RobotJoints, q_grasp: np.ndarray, open_rad, retreat_m: float):
    """Pre-grasp poses of a grasp, in the order to try them: for each opening in ``open_rad``
    (radians, first the widest) and each retreat direction (APPROACH_DIRECTIONS), yields
    (the arms ``retreat_m`` back with the fingers open, the arms at the grasp with the
    fingers open), both (n,) in model order.  Used by :func:`approach_path` and by the plan
    stage (:mod:`toolkit.robot.motion`), which check them."""
    q_grasp = np.asarray(q_grasp, dtype=float)
    for rad in open_rad:
        opened = _opened(robot, q_grasp, rad)
        for direction in APPROACH_DIRECTIONS:
            yield _retreated(world, robot, q_grasp, opened, direction, retreat_m), opened


def _opened(robot: RobotJoints, q_grasp: np.ndarray, rad: float) -> np.ndarray:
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


def _retreated(world, robot: RobotJoints, q_grasp: np.ndarray, opened: np.ndarray, direction: str, dist: float) -> np.ndarray:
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
            e = pose_error(kin.frame_pose(fid), goals[s])
            worst = max(worst, float(np.abs(e).max()))
            x[dofs] = np.clip(x[dofs] - damped_step(kin.frame_jacobian(fid)[:, dofs], e, 1e-2), kin.lower[dofs], kin.upper[dofs])
        if worst < PALM_POSE_TOL:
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
