"""Grasp execution in physics (the controllers, toolkit.robot.physics, toolkit.robot.grip): a planned
grasp lifts and holds; a grasp below the quality threshold (too little friction, or one hand's
contacts gone) is not reported as lifted when the object slips; GIFs and frames are valid files;
the World is left usable."""

from __future__ import annotations

import numpy as np
import pybullet as p
import pytest
from PIL import Image

from toolkit.contacts.metric import FerrariCanny
from toolkit.errors import ConfigError, InputError
from toolkit.failures import Failure
from toolkit.robot.grip import balanced_grip_forces, holding_torque
from toolkit.robot.kinematics import RobotJoints, load_kinematics
from toolkit.robot.physics import REPLAY_HZ, ExecutionResult, _Track
from toolkit.robot.pregrasp import approach_path
from toolkit.robot.world import World
from toolkit.strategies import CONTROLLER
from toolkit.viz import write_frames, write_gif

SEEDS = (3, 4, 5, 6, 8, 10)  # rugbyball seeds whose grasps the IK solved when this was written


# ------------------------------------------------------------------------------------ no physics
def test_track_starts_and_stops_at_rest():
    w = np.array([[0.0, 0.0], [1.0, 2.0], [1.5, 2.0]])
    tr = _Track(w, np.array([2.0, 0.5]), ramp=0.3)
    assert tr.duration == pytest.approx(2.8)
    q0, v0 = tr.at(0.0)
    q1, v1 = tr.at(tr.duration)
    assert np.allclose(q0, w[0]) and np.allclose(v0, 0.0)
    assert np.allclose(q1, w[-1]) and np.allclose(v1, 0.0)
    ts = np.linspace(0.0, tr.duration, 2001)
    qs = np.array([tr.at(t)[0] for t in ts])
    assert np.all(np.diff(qs[:, 0]) >= -1e-12)  # no overshoot, no going back
    # positions are the integral of the velocities (piecewise linear: the velocity jumps at knots)
    vs = np.array([tr.at(t)[1] for t in ts])
    integral = np.vstack([np.zeros(2), np.cumsum(0.5 * (vs[1:] + vs[:-1]) * np.diff(ts)[:, None], axis=0)])
    assert np.abs(integral - (qs - w[0])).max() < 1e-3
    assert np.abs(vs[:, 1]).max() == pytest.approx(1.0, abs=1e-6)  # nominal speed in the middle


def _opposed_grasp():
    """Three fingertips on each of two opposite faces (x = -+0.1), pressing along +-x; each
    finger's Jacobian 0.1 m per rad on three of its joints: 0.7 N m gives 7 N per axis."""
    pts = np.array([[-0.1, 0, 0.03], [-0.1, 0.03, -0.02], [-0.1, -0.03, -0.02],
                    [0.1, 0, 0.03], [0.1, 0.03, -0.02], [0.1, -0.03, -0.02]])
    inward = np.array([[1.0, 0, 0]] * 3 + [[-1.0, 0, 0]] * 3)
    return pts, inward, [0.1 * np.eye(3, 4) for _ in range(6)]


def test_holding_margin_is_what_the_friction_and_the_torque_allow():
    """Each fingertip presses at most 7 N and carries at most mu times that upwards: six carry
    6 * 0.4 * 7 = 16.8 N, 1.71 weights of 1 kg (margin along -z 0.71), a push upwards adds the
    weight (2.71); the margin scales with 1 / mass and is the shortfall when the weight alone is
    too much; a lower torque limit or friction never resists more."""
    from toolkit.robot.grip import holding_margin

    pts, inward, jac = _opposed_grasp()
    w = 9.81
    h = holding_margin(pts, inward, np.zeros(3), 1.0, 0.4, jac, 0.7, 1.0)
    assert h.per_direction["-z"] == pytest.approx(16.8 / w - 1, rel=1e-6)
    assert h.per_direction["+z"] == pytest.approx(16.8 / w + 1, rel=1e-6)
    assert h.gravity == pytest.approx(16.8 / w, rel=1e-6)
    assert h.margin == min(h.per_direction.values()) and h.worst_direction == min(h.per_direction, key=h.per_direction.get)
    assert h.passes(1.0, 0.5) and not h.passes(2.0, 0.5) and not h.passes(1.0, h.margin + 0.01)
    half = holding_margin(pts, inward, np.zeros(3), 0.5, 0.4, jac, 0.7, 1.0)
    assert half.gravity == pytest.approx(2 * h.gravity, rel=1e-6)
    heavy = holding_margin(pts, inward, np.zeros(3), 2.0, 0.4, jac, 0.7, 1.0)
    assert heavy.worst_direction == "-z" and heavy.margin < 0 and list(heavy.per_direction) == ["-z"]
    assert heavy.margin == pytest.approx(16.8 / (2 * w) - 1, rel=1e-6)
    for weaker in (holding_margin(pts, inward, np.zeros(3), 1.0, 0.2, jac, 0.7, 1.0),
                   holding_margin(pts, inward, np.zeros(3), 1.0, 0.4, jac, 0.35, 1.0)):
        assert weaker.margin <= h.margin + 1e-9
        assert all(weaker.per_direction[d] <= h.per_direction[d] + 1e-9 for d in weaker.per_direction)
    doc = h.to_json()
    assert set(doc) == {"margin", "worst_direction", "torque_limit_nm", "min_normal_n"}
    assert doc["worst_direction"] in ([1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0], [0, -1.0, 0], [0, 0, 1.0], [0, 0, -1.0])


def test_contact_bound_is_the_margin_with_capped_normal_forces():
    """Without a hand configuration each fingertip presses at most its cap: with 7 N everywhere
    the bound is the margin of fingers that give 7 N (the same programs); larger caps never
    resist less; with thresholds it stops at the first direction that fails them."""
    from toolkit.robot.grip import contact_holding_bound, holding_margin

    pts, inward, jac = _opposed_grasp()
    h = holding_margin(pts, inward, np.zeros(3), 1.0, 0.4, jac, 0.7, 1.0)
    b = contact_holding_bound(pts, inward, np.zeros(3), 1.0, 0.4, np.full(6, 7.0), 1.0, 0.7)
    assert b.per_direction == pytest.approx(h.per_direction, rel=1e-6) and b.worst_direction == h.worst_direction
    strong = contact_holding_bound(pts, inward, np.zeros(3), 1.0, 0.4, np.array([14.0, 7, 7] * 2), 1.0, 0.7)
    assert all(strong.per_direction[d] >= b.per_direction[d] - 1e-9 for d in b.per_direction)
    assert strong.per_direction["-z"] == pytest.approx(0.4 * (2 * 14 + 4 * 7) / 9.81 - 1, rel=1e-6)
    passing = contact_holding_bound(pts, inward, np.zeros(3), 1.0, 0.4, np.full(6, 7.0), 1.0, 0.7, need=(1.0, 0.5))
    assert passing.passes(1.0, 0.5) and passing.per_direction == pytest.approx(b.per_direction, rel=1e-9)
    # 1.71 weights carried, 2 asked: the other directions are not tried
    short = contact_holding_bound(pts, inward, np.zeros(3), 1.0, 0.4, np.full(6, 7.0), 1.0, 0.7, need=(2.0, 0.5))
    assert not short.passes(2.0, 0.5) and list(short.per_direction) == ["-z"] and short.margin == b.per_direction["-z"]
    too_heavy = contact_holding_bound(pts, inward, np.zeros(3), 2.0, 0.4, np.full(6, 7.0), 1.0, 0.7, need=(1.0, 0.5))
    assert list(too_heavy.per_direction) == ["-z"] and too_heavy.margin < 0


def test_balanced_forces_carry_the_weight_inside_the_cones():
    # six contacts around the equator of a unit-ish sphere, weight 5 N
    ang = np.linspace(0.0, 2 * np.pi, 7)[:-1]
    pts = np.c_[0.1 * np.cos(ang), 0.1 * np.sin(ang), np.zeros(6)]
    inward = -pts / 0.1
    load = np.array([0.0, 0.0, 5.0])
    forces, _ = balanced_grip_forces(pts, inward, np.zeros(3), load, mu=0.2, min_normal=1.0)
    assert np.allclose(forces.sum(axis=0), load, atol=1e-6)
    assert np.allclose(np.cross(pts, forces).sum(axis=0), 0.0, atol=1e-6)
    normal = np.einsum("ij,ij->i", forces, inward)
    tangential = np.linalg.norm(forces - normal[:, None] * inward, axis=1)
    assert np.all(normal >= 1.0 - 1e-6)
    assert np.all(tangential <= 0.2 * normal + 1e-6)
    assert normal.sum() >= 5.0 / 0.2 - 1e-6  # the friction must carry the whole weight


def test_realised_grip_lp_needs_no_more_torque_of_the_one_joint_grip():
    """With ``push``, the distribution minimises the torque the one-joint realisation needs (the
    pushing joint's limit, margin included): never more than the distribution that minimises
    the joint torques alone needs of it, and it still carries the weight."""
    rng = np.random.default_rng(4)
    ang = np.linspace(0.0, 2 * np.pi, 7)[:-1]
    pts = np.c_[0.1 * np.cos(ang), 0.1 * np.sin(ang), 0.02 * rng.normal(size=6)]
    inward = -pts / np.linalg.norm(pts, axis=1, keepdims=True)
    load = np.array([0.0, 0.0, 6.0])
    better = 0
    for _ in range(10):
        jac = [0.05 * rng.normal(size=(3, 4)) for _ in range(6)]
        push = []
        for J, u in zip(jac, inward):
            lv = J.T @ u
            j = int(np.argmax(np.abs(lv)))
            push.append((j, float(lv[j]), 1.5))

        def realisation(forces):
            out = 0.0
            for (j, lever, m), J, f, u in zip(push, jac, forces, inward):
                out = max(out, m * max(abs(lever) * max(f @ u, 0.0), np.sign(lever) * float(J[:, j] @ f)), np.abs(J.T @ f).max())
            return out

        plain, _ = balanced_grip_forces(pts, inward, np.zeros(3), load, 0.4, 1.0, jac)
        aware, t = balanced_grip_forces(pts, inward, np.zeros(3), load, 0.4, 1.0, jac, push=push)
        assert np.allclose(aware.sum(axis=0), load, atol=1e-6)
        assert t == pytest.approx(realisation(aware), rel=1e-6, abs=1e-9)
        assert realisation(aware) <= realisation(plain) + 1e-9
        better += realisation(aware) < 0.95 * realisation(plain)
    assert better >= 3


def test_no_balanced_forces_without_force_closure():
    # all contacts push the same way: nothing balances them
    pts = np.array([[0.0, 0.0, 0.0], [0.05, 0.0, 0.0], [0.0, 0.05, 0.0]])
    inward = np.tile([1.0, 0.0, 0.0], (3, 1))
    assert balanced_grip_forces(pts, inward, np.zeros(3), np.zeros(3), mu=0.4, min_normal=1.0) is None


def _joints(world) -> RobotJoints:
    return RobotJoints.create(world.model, load_kinematics())


def execute(world, path, mass_kg: float, friction: float = 0.4, controller: str = "balanced_grip",
            record: bool = False, **cfg) -> ExecutionResult:
    """The grasp run by a controller as the execute stage runs it (the grip planned with the
    object's own friction); no disturbance test unless asked for."""
    cfg.setdefault("disturbance_fraction", 0.0)
    c = CONTROLLER.build({"name": controller, **cfg})
    return c.execute(world, np.atleast_2d(path), mass_kg=mass_kg, friction=friction, assumed_mu=friction,
                     kinematics=_joints(world), record=record)


def test_controller_config_is_strict_and_frozen():
    with pytest.raises(ConfigError, match="lift_cm"):
        CONTROLLER.build({"name": "balanced_grip", "lift_cm": 10})
    with pytest.raises(ConfigError, match="grip_safety"):  # the equal grip plans no forces
        CONTROLLER.build({"name": "equal_grip", "grip_safety": 2.0})
    c = CONTROLLER.build("balanced_grip")
    with pytest.raises(ValueError):
        c.config.lift_m = 0.2
    assert c.config.lift_m == 0.10 and c.config.hold_s == 2.0 and c.finger_torque_limit_nm() == 0.7
    assert CONTROLLER.build({"name": "equal_grip", "camera_offset_m": [0, 1, 0.5]}).config.camera_offset_m == [0, 1, 0.5]


def test_write_gif_and_frames(tmp_path):
    frames = [np.full((24, 32, 3), 40 * i, dtype=np.uint8) for i in range(5)]
    out = write_gif(frames, tmp_path / "sub" / "run.gif", fps=5)
    with Image.open(out) as im:
        assert im.format == "GIF" and im.size == (32, 24)
        assert im.n_frames == 5
        assert im.info.get("duration") == 200
    pngs = write_frames(frames, tmp_path / "frames")
    assert [q.name for q in pngs] == [f"frame_{i:04d}.png" for i in range(5)]
    with Image.open(pngs[-1]) as im:
        assert im.size == (32, 24)
    with pytest.raises(InputError):
        write_gif([], tmp_path / "empty.gif")


def test_execute_rejects_bad_input():
    with World() as w:
        q = w.model.home
        with pytest.raises(InputError, match="no object"):
            execute(w, q[None], mass_kg=1.0)
        w.load_object(_box(), support=True, interior=False)
        with pytest.raises(InputError, match="path must be"):
            execute(w, q[:10][None], mass_kg=1.0)
        bad = q.copy()
        bad[0] = w.model.upper[0] + 1.0
        with pytest.raises(InputError, match="joint limits"):
            execute(w, bad[None], mass_kg=1.0)
        with pytest.raises(InputError, match="mass_kg"):
            execute(w, q[None], mass_kg=0.0)
        with pytest.raises(InputError, match="friction"):
            execute(w, q[None], mass_kg=1.0, friction=0.0)


def test_an_object_that_topples_while_settling_is_reported_not_at_rest():
    """A tall thin slab standing on its narrow end, tilted 26 deg (its centre of mass 8 cm past
    the edge it stands on: more than the support's 5 cm rolling resistance holds), falls over
    during the settle: the execution says so (the grasp was planned on the standing pose), and
    a box that rests is not flagged."""
    import trimesh

    slab = trimesh.creation.box([0.3, 0.02, 0.4], transform=_at([0.0, 0.55, 0.3]) @ trimesh.transformations.rotation_matrix(0.45, [1, 0, 0]))
    with World() as w:
        w.load_object(slab, support=True, interior=False)
        ex = execute(w, w.model.home[None], mass_kg=1.0, settle_s=0.5, hold_s=0.0)
        assert not ex.lifted and ex.reason.startswith("the object is not at rest on its support"), ex.reason
        assert ex.failure is Failure.NOT_AT_REST
    with World() as w:
        w.load_object(_box(), support=True, interior=False)
        ex = execute(w, w.model.home[None], mass_kg=1.0, settle_s=0.5, hold_s=0.0)
        assert not ex.lifted and "not at rest" not in ex.reason, ex.reason
        assert ex.failure not in (None, Failure.NOT_AT_REST)


def _box():
    import trimesh

    return trimesh.creation.box([0.3, 0.2, 0.2], transform=_at([0.0, 0.55, 0.3]))


def _at(xyz):
    t = np.eye(4)
    t[:3, 3] = xyz
    return t


# ------------------------------------------------------------------------------------ physics
@pytest.fixture(scope="module")
def planned():
    """An IK-solved rugby-ball grasp, built the way the toolkit builds it (run_query)."""
    from toolkit.objects import load_object
    from toolkit.query import run_query

    obj = load_object("rugbyball")
    for seed in SEEDS:
        res = run_query(obj, seed=seed, stages="ik")
        if res.success and res.ik and res.ik["success"]:
            return obj, res
    pytest.skip("no IK solution for the rugby ball in the seeds tried")


@pytest.fixture(scope="module")
def world(planned):
    obj, _ = planned
    with World() as w:
        w.load_object(obj.mesh)
        yield w


def _run(world, planned, q=None, friction: float = 0.4, **cfg):
    obj, res = planned
    q = np.array(res.ik["q"]) if q is None else q
    path = approach_path(world, q)
    return execute(world, path, mass_kg=obj.mass_kg, friction=friction, **cfg)


def _quality(res, mu: float, rows=slice(None)):
    g = res.grasp
    metric = FerrariCanny(FerrariCanny.Config(mu=mu))
    return metric.evaluate(g.points[rows], g.normals[rows], g.quality.torque_origin, g.quality.torque_scale_m)


def test_holding_torque_grows_with_the_weight_and_falls_with_friction(world, planned):
    """The least finger torque that carries the weight is linear in the mass (no least normal
    force: the optimum scales), never higher with more friction, infinite without friction to
    hold with, and within the Allegro's rated torque for the rugby ball's own 0.44 kg."""
    obj, res = planned
    robot = _joints(world)
    q = np.array(res.ik["q"])
    mesh = world.object_mesh
    t1 = holding_torque(robot, q, mesh, 1.0, 0.4, 0.0)
    assert 0.0 < t1 < np.inf
    assert holding_torque(robot, q, mesh, 3.0, 0.4, 0.0) == pytest.approx(3.0 * t1, rel=1e-3)
    assert holding_torque(robot, q, mesh, 1.0, 0.8, 0.0) <= t1 * (1 + 1e-6)
    assert holding_torque(robot, q, mesh, 1.0, 0.4, 3.0) >= t1 * (1 - 1e-6)  # pressing harder costs torque
    assert holding_torque(robot, q, mesh, 1.0, 1e-4, 0.0) == np.inf
    assert holding_torque(robot, q, mesh, obj.mass_kg, 0.4, 0.0) <= CONTROLLER.build("balanced_grip").finger_torque_limit_nm()


def test_pregrasp_retreats_each_palm_along_its_direction(world, planned):
    """pregrasp_candidates: per opening, one pre-grasp per APPROACH_DIRECTIONS, in that order;
    each palm ends retreat_m from its grasp pose (orientation kept): ``up`` straight up, ``out``
    away from the object's centre and never downwards."""
    from toolkit.robot.pregrasp import APPROACH_DIRECTIONS, pregrasp_candidates

    obj, res = planned
    q = np.array(res.ik["q"])
    robot = _joints(world)
    kin = robot.kin

    def palms(x):
        kin.update(robot.to_kin(x))
        return {s: kin.frame_pose(kin.palm_frames[s]) for s in ("right", "left")}

    at = palms(q)
    centre = np.asarray(world.object_mesh.bounds).mean(axis=0)
    cands = list(pregrasp_candidates(world, robot, q, (0.3, 0.0), 0.08))
    assert len(cands) == 2 * len(APPROACH_DIRECTIONS) and APPROACH_DIRECTIONS[-1] == "out"
    for k, (pre, _) in enumerate(cands):
        direction = APPROACH_DIRECTIONS[k % len(APPROACH_DIRECTIONS)]
        for s, (pos, R) in palms(pre).items():
            move = pos - at[s][0]
            assert np.linalg.norm(move) == pytest.approx(0.08, abs=2e-3)
            assert np.abs(R - at[s][1]).max() < 1e-3
            if direction == "up":
                assert move[2] == pytest.approx(0.08, abs=2e-3)
            if direction == "out":
                assert move[2] >= -1e-3
                horizontal = (at[s][0] - centre)[:2]
                assert move[:2] @ horizontal > 0


def test_fingers_that_cannot_push_into_the_surface_hold_their_angles(world, planned):
    """plan_grip: a finger whose best joint moves its pad more than push_max_angle_deg away from
    the inward normal gets no squeeze offset and every joint at the rated torque (a post); the
    others push with one joint.  At 90 deg every finger pushes, as the angle test never fails."""
    from toolkit.robot.description import FINGERS, SIDES
    from toolkit.robot.grip import contact_jacobians, inward_normals, pad_normals, plan_grip

    obj, res = planned
    robot = _joints(world)
    q = np.array(res.ik["q"])
    pts, pad = pad_normals(robot, q)
    inward = inward_normals(world.object_mesh, pts, pad)
    angles = []
    for J, u in zip(contact_jacobians(robot, q), inward):
        cos = np.abs(J.T @ u) / np.maximum(np.linalg.norm(J, axis=0), 1e-12)
        angles.append(float(np.degrees(np.arccos(min(1.0, cos[np.argmax(np.abs(J.T @ u))])))))
    base = np.full(world.model.n, 5.0)
    com = np.asarray(world.object_mesh.center_mass)
    cut = float(np.median(angles))
    for limit_deg in (cut, 90.0):
        controller = CONTROLLER.build({"name": "balanced_grip", "push_max_angle_deg": limit_deg})
        cfg = controller.config
        grip = plan_grip(robot, controller.grip_params(0.4), q, world.object_mesh, com, obj.mass_kg, base)
        for i, key in enumerate((s, f) for s in SIDES for f in FINGERS):
            idx = robot.finger[key]
            pushing = np.flatnonzero(grip.offset[idx])
            if angles[i] > limit_deg:
                assert len(pushing) == 0 and np.all(grip.force_limit[idx] == cfg.finger_torque_nm), (key, angles[i])
            else:
                assert len(pushing) == 1 and abs(grip.offset[idx][pushing[0]]) == cfg.squeeze_rad, (key, angles[i])
    assert min(angles) <= cut < max(angles)  # both kinds occur at the cut


def _query(obj, pipe, stages, session):
    """The loop of a query on ``obj`` (toolkit.query._Query), not yet searched."""
    import time

    from toolkit.query import _Query
    from toolkit.robot.description import default_description

    return _Query(obj, pipe, 0, stages, default_description(), False, session, time.perf_counter())


def test_holding_screen_refuses_grips_the_fingers_cannot_carry(planned):
    """Before planning, an IK solution whose holding margin fails the thresholds is refused and
    never executed (the default); with search.execute_unholdable at most screen_max_skips times,
    and they are kept for the end of the search, which plans them by margin, largest first,
    and executes the first with a path, unless a grasp was executed.
    The rugby ball's own mass passes; 40 kg does not."""
    import dataclasses

    from toolkit.pipeline import resolve_pipeline
    from toolkit.stages import Candidate, IKOutcome, Session

    obj, res = planned
    q = np.array(res.ik["q"])
    out = IKOutcome(q=q, max_error_m=0.001, iterations=1)
    cand = Candidate(res.grasp).with_ik(out)
    stages = ("contacts", "ik", "plan", "execute")
    # no other IK solutions of the same contacts here: the fallback's order is what is tested
    pipe = resolve_pipeline({"search": {"screen_max_skips": 2, "ik_alternatives": 0, "execute_unholdable": True}})
    with Session() as session:
        light = _query(obj, pipe, stages, session)
        assert not light.skip_unheld(cand)
        assert light.fallbacks == [] and "holding" not in light.result.notes
        never = _query(dataclasses.replace(obj, mass_kg=40.0), resolve_pipeline({"search": {"screen_max_skips": 2}}),
                       stages, session)
        assert all(never.skip_unheld(cand) for _ in range(4))  # the default: refused every time, no cap
        assert never.try_fallback() is None and "none is executed" in never.result.notes["holding"]
        heavy = _query(dataclasses.replace(obj, mass_kg=40.0), pipe, stages, session)
        result = heavy.result
        assert heavy.skip_unheld(cand) and heavy.skip_unheld(cand)
        assert not heavy.skip_unheld(cand)  # the cap: the next solution goes on
        (neg_margin, _, kept), second = heavy.fallbacks
        h = session.holding_margin(q, 0.4, heavy.hold.limit_nm, heavy.hold.req.min_normal_n)
        assert neg_margin == -h.margin and h.margin < 0 and h.worst_direction == "-z"  # the weight alone is too much
        assert kept is cand and kept.grasp is res.grasp
        assert "2 IK solution(s) refused" in result.notes["holding"]
        tau = neg_margin
        # the end of a search with nothing executed: the kept solutions are planned by their margin,
        # largest first, until one has a path, which is executed (here the first has none)
        cand2 = Candidate(res.grasp).with_ik(IKOutcome(q=q + 0.0, max_error_m=0.001, iterations=1))
        heavy.fallbacks = [(tau, 1, cand), (0.5 * tau, 2, cand2)]
        ran = []

        def plan_and_execute(c):
            ran.append(c)
            heavy.stop = len(ran) == 2  # the second one planned: it was executed
            return False

        heavy.plan_and_execute = plan_and_execute
        assert heavy.try_fallback() is res.grasp
        assert ran == [cand2, cand] and heavy.fallbacks == []
        assert heavy.try_fallback() is None and len(ran) == 2
        heavy.stop, ran[:] = False, []
        heavy.fallbacks = [(tau, 1, cand), (2 * tau, 2, cand2)]
        heavy.plan_and_execute = lambda c: ran.append(c) or False  # no path for either
        assert heavy.try_fallback() is res.grasp
        assert ran == [cand, cand2] and result.ik["q"] == [float(v) for v in q]  # reported: the largest margin
        heavy.fallbacks, heavy.stop = [(tau, 1, cand)], True  # something was executed: nothing to do
        assert heavy.try_fallback() is None and len(ran) == 2
        heavy_obj = dataclasses.replace(obj, mass_kg=40.0)
        off = _query(heavy_obj, resolve_pipeline({"search": {"screen_holding": False}}), stages, session)
        assert not off.skip_unheld(cand)
        no_exec = _query(heavy_obj, pipe, stages[:3], session)
        assert not no_exec.skip_unheld(cand)


def test_the_contact_bound_refuses_pairs_no_fingertips_could_hold_before_ik(planned):
    """A 40 kg rugby ball: its force-closure pair is refused before IK (a note says why and how
    many); the ball's own mass passes; there is no pre-screen without the holding screen, with
    contact_screen_levers_m null, or with execute_unholdable (whose refusals may be executed)."""
    import dataclasses

    from toolkit.pipeline import resolve_pipeline
    from toolkit.stages import Session

    obj, res = planned
    heavy_obj = dataclasses.replace(obj, mass_kg=40.0)
    stages = ("contacts", "ik", "plan", "execute")
    screen = {"contact_screen_levers_m": [0.07, 0.035]}
    pipe = resolve_pipeline({"search": screen})
    with Session() as session:
        light = _query(obj, pipe, stages, session)
        assert not light.refuse_before_ik(res.grasp) and "holding_bound" not in light.result.notes
        # the bound is looser than the margin at the IK solution
        h = session.holding_margin(np.array(res.ik["q"]), 0.4, light.hold.limit_nm, light.hold.req.min_normal_n)
        b = light.hold.bound(res.grasp, session, pipe.search.contact_screen_levers_m).margin
        assert b.passes(1.0, 0.5) and b.per_direction["-z"] >= h.per_direction["-z"]
        heavy = _query(heavy_obj, pipe, stages, session)
        heavy.ik.run = lambda cand, s: pytest.fail("IK of a pair the bound refuses")
        assert heavy.refuse_before_ik(res.grasp) and not heavy.try_candidate(res.grasp)
        note = heavy.result.notes["holding_bound"]
        assert note.startswith("2 force-closure pair(s) refused before IK") and "on top of the weight" in note
        assert heavy.counts["ik_calls"] == 0
        for off in (resolve_pipeline(),  # off by default
                    resolve_pipeline({"search": {**screen, "execute_unholdable": True}}),
                    resolve_pipeline({"search": {**screen, "screen_holding": False}})):
            assert not _query(heavy_obj, off, stages, session).refuse_before_ik(res.grasp)
        assert not _query(heavy_obj, pipe, stages[:3], session).refuse_before_ik(res.grasp)



def test_pairs_refused_before_ik_have_their_own_budget(planned):
    """A 40 kg rugby ball: every pair is refused before IK; they do not use up max_candidates,
    max_refused_pairs ends each pass of the search; the query failed at execution, with no IK
    call and nothing executed."""
    import dataclasses

    from toolkit.pipeline import resolve_pipeline
    from toolkit.query import run_query

    obj, res = planned
    heavy = dataclasses.replace(obj, mass_kg=40.0)
    screen = {"contact_screen_levers_m": [0.07, 0.035], "max_candidates": 1, "max_refused_pairs": 2}
    out = run_query(heavy, resolve_pipeline({"search": screen}), seed=res.seed, stages="execute")
    assert out.failed_stage == "execution" and out.execution is None and out.counts["ik_calls"] == 0
    assert out.holding is None and out.grasp is not None
    n = int(out.notes["holding_bound"].split()[0])
    assert 2 < n <= 2 * 3  # more than one candidate's worth, at most 2 in each of the sampler's passes


def test_rank_holdable_plans_the_solutions_that_passed_by_margin(planned):
    """search.rank_holdable k: a solution that passes the holding screen is kept, not planned,
    until k have passed (the search ends); then they are planned largest margin first until
    one is executed, which is the grasp reported."""
    from toolkit.pipeline import resolve_pipeline
    from toolkit.stages import Candidate, IKOutcome, Session

    obj, res = planned
    q = np.array(res.ik["q"])
    stages = ("contacts", "ik", "plan", "execute")
    pipe = resolve_pipeline({"search": {"rank_holdable": 2, "ik_alternatives": 0}})
    with Session() as session:
        query = _query(obj, pipe, stages, session)
        cands = [Candidate(res.grasp).with_ik(IKOutcome(q=q + 0.0, max_error_m=0.001, iterations=1)) for _ in range(3)]
        query.ranked = [(-0.6, 0, cands[0], "ax0", "tr0"), (-1.4, 1, cands[1], "ax1", "tr1"), (-0.9, 2, cands[2], "ax2", "tr2")]
        ran = []

        def plan_and_execute(c):
            ran.append(c)
            query.stop = len(ran) == 2  # the second planned is executed
            return False

        query.plan_and_execute = plan_and_execute
        query.try_ranked()
        assert ran == [cands[1], cands[2]] and query.ranked == []
        assert query.result.approach_axis == "ax2" and query.result.trace == "tr2"
        # one that passes the screen is kept while fewer than k have passed
        query2 = _query(obj, pipe, stages, session)
        query2.plan_candidate = lambda c, screen=True: pytest.fail("planned before k solutions passed")
        query2.ik.run = lambda cand, s: IKOutcome(q=q, max_error_m=0.001, iterations=1)
        assert not query2.try_candidate(res.grasp, "ax", "tr") and len(query2.ranked) == 1 and not query2.enough
        assert query2.ranked[0][3:] == ("ax", "tr")
        assert not query2.try_candidate(res.grasp, "ax", "tr") and query2.enough
        assert query2.ranked[0][0] == -session.holding_margin(q, 0.4, query2.hold.limit_nm, query2.hold.req.min_normal_n).margin


@pytest.mark.slow
def test_a_grasp_too_heavy_for_the_fingers_is_never_executed_unless_asked(planned):
    """A 40 kg rugby ball: every IK solution fails the holding screen.  By default none is
    executed (failed at execution, no execution record, the margin reported); with
    execute_unholdable, after the cap the search goes on, and the grasp executed is reported
    (its grasp, IK and plan) with its verdict."""
    import dataclasses

    from toolkit.pipeline import resolve_pipeline

    from toolkit.query import run_query

    obj, res = planned
    heavy = dataclasses.replace(obj, mass_kg=40.0)
    refused = run_query(heavy, resolve_pipeline({"search": {"max_candidates": 3}}), seed=res.seed, stages="execute")
    assert refused.failed_stage == "execution" and refused.execution is None and refused.timings.execution == 0
    assert "none is executed" in refused.notes["holding"] and refused.holding["margin"] < 0
    out = run_query(heavy, resolve_pipeline({"search": {"screen_max_skips": 1, "execute_unholdable": True}}),
                    seed=res.seed, stages="execute")
    assert "1 IK solution(s) refused" in out.notes["holding"]
    assert out.failed_stage == "execution" and not out.execution["lifted"]
    assert out.holding_torque_nm > CONTROLLER.build("balanced_grip").finger_torque_limit_nm()
    assert out.plan["success"] and np.allclose(out.plan["waypoints"][-1], out.ik["q"])


@pytest.mark.parametrize("name", CONTROLLER.names())
def test_every_controller_executes_a_planned_grasp_reproducibly(world, planned, name):
    """The controllers' conformance: a typed result whose verdict, failure kind and reason agree,
    the grip the controller plans, the same outcome for the same inputs (within 1 mm), a torque limit for the
    holding screen, and the World left as the collision checker it was."""
    from toolkit.robot.grip import plan_grip

    obj, res = planned
    q = np.array(res.ik["q"])
    path = approach_path(world, q)
    static_pose = p.getBasePositionAndOrientation(world.object_id, physicsClientId=world.client)
    runs = [execute(world, path, mass_kg=obj.mass_kg, controller=name, hold_s=0.3) for _ in range(2)]
    for out in runs:
        assert isinstance(out, ExecutionResult)
        assert out.held == (out.failure is None) == (out.reason == "")
        assert out.held <= out.lifted
        assert set(out.phases) >= {"settle", "approach", "grip", "lift"}
        assert p.getBasePositionAndOrientation(world.object_id, physicsClientId=world.client) == static_pose
        assert p.getPhysicsEngineParameters(physicsClientId=world.client)["gravityAccelerationZ"] == 0.0
    a, b = runs  # the same verdict; Bullet's contact caches leave micrometres between two runs
    assert (a.lifted, a.held, a.failure, a.grip) == (b.lifted, b.held, b.failure, b.grip)
    assert abs(a.lift_height_m - b.lift_height_m) < 1e-3 and abs(a.object_displacement_m - b.object_displacement_m) < 1e-3
    controller = CONTROLLER.build(name)
    limit = controller.finger_torque_limit_nm()
    assert 0 < limit <= 15.0  # within the URDF's finger effort
    grip = controller.grip_fn(_joints(world), 0.4)(q, world.object_mesh, np.asarray(world.object_mesh.center_mass),
                                                   obj.mass_kg, np.full(world.model.n, 5.0))
    assert a.grip == grip.mode and np.all(grip.force_limit <= max(limit, 5.0) + 1e-9)
    # the rugby ball's LP is feasible
    expected = {"balanced_grip": "balanced", "equal_grip": "equal", "squeeze_offset": "offset"}.get(name)
    assert expected is None or grip.mode == expected


@pytest.mark.slow
@pytest.mark.ci
def test_planned_grasp_lifts_and_holds(world, planned):
    obj, res = planned
    static_pose = p.getBasePositionAndOrientation(world.object_id, physicsClientId=world.client)
    q = np.array(res.ik["q"])
    before = world.collisions(q, allowed_object_links=world.touch_links, margin=0.003)
    out = _run(world, planned)
    assert isinstance(out, ExecutionResult)
    assert out.lifted and out.held, out.reason
    assert out.reason == "" and out.failure is None
    assert out.lift_height_m == pytest.approx(0.10, abs=0.01)
    assert out.object_displacement_m < 0.01
    assert out.held_s >= 2.0 + 0.10 / 0.10  # the lift and the whole hold
    assert out.contacts_at_end == 6
    assert out.grip == "balanced" and out.grip_scale == pytest.approx(1.0)
    assert set(out.phases) == {"settle", "approach", "grip", "lift", "hold"}
    assert out.sim_time_s == pytest.approx(out.phases["hold"])
    assert out.realtime_factor > 0 and out.cpu_time_s > 0
    assert out.frames == []
    # the World is left as a collision checker: static object back, robot at the final state
    assert p.getBasePositionAndOrientation(world.object_id, physicsClientId=world.client) == static_pose
    assert np.allclose(world.q, np.clip(out.q_final, world.model.lower, world.model.upper))
    par = p.getPhysicsEngineParameters(physicsClientId=world.client)
    assert par["gravityAccelerationZ"] == 0.0
    after = world.collisions(q, allowed_object_links=world.touch_links, margin=0.003)
    assert [(c.a, c.b) for c in after] == [(c.a, c.b) for c in before]
    d = out.as_dict()
    assert d["lifted"] is True and "frames" not in d
    # the replay is what physics measured: joint angles up to the end, the object carried up
    rp = out.replay
    assert np.all(np.diff(rp.t) > 0) and np.diff(rp.t).mean() == pytest.approx(1.0 / REPLAY_HZ, rel=0.05)
    assert rp.q.shape == (len(rp.t), world.model.n) and rp.object_motion.shape == (len(rp.t), 4, 4)
    assert np.allclose(rp.q[-1], out.q_final, atol=0.02)
    R = rp.object_motion[:, :3, :3]
    assert np.allclose(R @ R.transpose(0, 2, 1), np.eye(3), atol=1e-6)
    com = np.asarray(world.object_mesh.center_mass)
    at = rp.object_motion[:, :3, :3] @ com + rp.object_motion[:, :3, 3]
    assert np.linalg.norm(at[0] - com) < 0.01  # where it was loaded (less the rest gap)
    assert at[-1, 2] - at[0, 2] == pytest.approx(out.lift_height_m, abs=0.01)
    assert [rp.phase_at(t) for t in (0.0, out.phases["grip"] - 0.01, out.phases["hold"])] == ["settle", "grip", "hold"]


@pytest.mark.slow
@pytest.mark.ci
def test_grasp_below_threshold_slips_and_is_not_lifted(world, planned):
    """The same contacts on an object of friction 0.1 instead of 0.4: the grasp's quality falls
    below the acceptance threshold, and in physics the object slips out: not reported as lifted."""
    _, res = planned
    low = _quality(res, mu=0.1)
    assert low.value < res.grasp.quality.threshold <= res.grasp.quality.value
    out = _run(world, planned, friction=0.1)
    assert not out.lifted and out.failure in (Failure.SLIPPED, Failure.NOT_RAISED)
    assert out.object_displacement_m > CONTROLLER.build("balanced_grip").config.drop_tolerance_m
    assert "relative to the hands" in out.reason or "rose" in out.reason


@pytest.mark.slow
def test_one_hands_contacts_removed_is_not_lifted(world, planned):
    """The left hand stays back at its pre-grasp pose: the right hand's three contacts alone are
    not force closure (quality 0), and the object is not lifted."""
    _, res = planned
    assert _quality(res, mu=0.4, rows=slice(0, 3)).value < res.grasp.quality.threshold
    q = np.array(res.ik["q"])
    path = approach_path(world, q)
    left = world.model.indices(world.model.side_joints("left"))
    last = path[-1].copy()
    last[left] = path[0][left]
    path = np.vstack([path[:-1], last])
    out = execute(world, path, mass_kg=planned[0].mass_kg)
    assert not out.lifted
    assert out.contacts_at_end <= 3


@pytest.mark.slow
def test_a_grasp_the_holding_margin_proves_unholdable_slips(world, planned):
    """The rugby-ball grasp at its own 0.44 kg resists more than twice its weight along every
    axis and holds through every push; at 3 kg the linear program finds no forces that carry
    the weight with 0.7 N m per finger joint, and in physics the ball slips, whatever the
    controller."""
    from toolkit.robot.grip import grasp_holding_margin

    obj, res = planned
    q = np.array(res.ik["q"])
    robot = _joints(world)
    light = grasp_holding_margin(robot, q, world.object_mesh, obj.mass_kg, 0.4, 0.7, 1.0)
    heavy = grasp_holding_margin(robot, q, world.object_mesh, 3.0, 0.4, 0.7, 1.0)
    assert light.margin > 2.0 and heavy.margin < 0 and heavy.worst_direction == "-z"
    path = approach_path(world, q)
    held = execute(world, path, mass_kg=obj.mass_kg, controller="squeeze_offset", disturbance_fraction=0.5)
    assert held.held and held.disturbance["directions_held"] == 6, held.reason
    for name in CONTROLLER.names():
        out = execute(world, path, mass_kg=3.0, controller=name, hold_s=0.5)
        assert not out.held and out.failure is Failure.SLIPPED, (name, out.reason)


@pytest.mark.slow
def test_the_disturbance_test_pushes_a_held_object_along_each_axis(world, planned):
    """The rugby ball (holding margin near 3 weights) keeps every push of half its weight, and
    loses one of six weights; no test when the fraction is 0."""
    obj, res = planned
    path = approach_path(world, np.array(res.ik["q"]))
    out = execute(world, path, mass_kg=obj.mass_kg, disturbance_fraction=0.5)
    assert out.held, out.reason
    d = out.disturbance
    assert d["directions"] == 6 and d["directions_held"] == 6 and list(d["slip_m"]) == ["+x", "-x", "+y", "-y", "+z", "-z"]
    assert d["max_slip_m"] < 0.02 and d["fraction_of_weight"] == 0.5
    assert out.phases["disturbance"] == pytest.approx(out.phases["hold"] + 6 * 0.5, abs=0.02)
    strong = execute(world, path, mass_kg=obj.mass_kg, disturbance_fraction=6.0)
    assert strong.held and strong.disturbance["directions_held"] < 6 and strong.disturbance["max_slip_m"] > 0.02
    assert execute(world, path, mass_kg=obj.mass_kg, hold_s=0.2).disturbance is None


@pytest.mark.slow
def test_recorded_execution_makes_a_gif(planned, tmp_path):
    obj, res = planned
    with World(visuals=True) as w:
        w.load_object(obj.mesh)
        path = approach_path(w, np.array(res.ik["q"]))
        out = execute(w, path, mass_kg=obj.mass_kg, hold_s=0.5, fps=4, frame_width=96, frame_height=72, record=True)
        n_bodies = p.getNumBodies(physicsClientId=w.client)
    assert out.lifted, out.reason
    assert len(out.frames) == pytest.approx(out.sim_time_s * 4, abs=1.5)
    assert out.frames[0].shape == (72, 96, 3) and out.frames[0].dtype == np.uint8
    assert out.render_time_s > 0
    # the object is drawn (its orange proxy): some pixels are orange in the last frame
    f = out.frames[-1].astype(int)
    assert np.count_nonzero((f[..., 0] > 150) & (f[..., 1] > 70) & (f[..., 1] < 170) & (f[..., 2] < 90)) > 20
    assert n_bodies == 4  # robot, static object, support, dynamic body: the visual proxy is removed
    gif = write_gif(out.frames, tmp_path / "execution.gif", fps=4)
    with Image.open(gif) as im:
        assert im.n_frames == len(out.frames)
