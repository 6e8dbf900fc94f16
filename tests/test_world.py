"""The PyBullet world: hand-made collision cases, margins, Jacobians, isolation between sessions."""

from __future__ import annotations

import numpy as np
import pybullet as p
import pytest
import trimesh

from toolkit.errors import InputError
from toolkit.robot.description import load_support
from toolkit.robot.world import OBJECT, SUPPORT, World, WorldClosedError


@pytest.fixture(scope="module")
def world():
    with World() as w:
        yield w


@pytest.fixture(autouse=True)
def _clean(world):
    world.remove_object()
    world.remove_support()
    world.set_q(world.model.home)
    yield


def box_at(centre, size, rot=None) -> trimesh.Trimesh:
    """A box mesh centred at ``centre`` (world), axes ``rot`` (3,3) (default: world axes)."""
    t = np.eye(4)
    t[:3, :3] = np.eye(3) if rot is None else rot
    t[:3, 3] = centre
    return trimesh.creation.box(np.broadcast_to(np.asarray(size, float), (3,)), transform=t)


def names(cols) -> set[str]:
    return {c.a for c in cols} | {c.b for c in cols}


def test_home_is_clear(world):
    assert world.self_collisions() == []
    assert not world.in_collision(world.model.home)


def test_box_touching_a_fingertip_pad(world):
    """A 2 cm box pressed 2 mm into the right index pad: a collision unless the touching links
    are allowed."""
    (pos, rot) = world.contact_frames()[("right", "index")]
    n = rot[:, 2]
    world.load_object(box_at(pos + n * (0.01 - 0.002), 0.02, rot), support=False)  # a face normal to n
    hit = world.object_collisions()
    assert "right_link_3.0_tip" in names(hit)
    assert all(c.b == OBJECT for c in hit)
    assert min(c.distance for c in hit) == pytest.approx(-0.002, abs=5e-4)
    assert world.object_collisions(allowed_links=world.touch_links) == []
    assert world.in_collision(world.model.home)
    assert not world.in_collision(world.model.home, allowed_object_links=world.touch_links)
    # allowed only on the right hand's touching links: the left hand's do not excuse it
    assert world.object_collisions(allowed_links=world.model.touch_links["left"]) != []


def test_box_around_a_fingertip(world):
    """The whole tip inside a 4 cm box: the tip touches no triangle (found by the interior grid),
    the distal phalanx crosses the faces; excused only when allowed (and deep enough)."""
    tip, rot = world.link_pose("right_link_3.0_tip")
    world.load_object(box_at(tip + 0.002 * rot[:, 2], 0.032, rot), support=False)  # 4 mm around the pad sphere
    hit = world.object_collisions()
    assert {"right_link_3.0_tip", "right_link_3.0"} <= names(hit)
    inner = [c for c in hit if c.a == "right_link_3.0_tip"]
    assert inner[0].distance == float("-inf")
    assert world.object_collisions(allowed_links=world.touch_links, allowed_depth=0.03) == []
    assert world.object_collisions(allowed_links=world.touch_links, allowed_depth=0.005) != []


def test_link_wholly_inside_the_object(world):
    palm, _ = world.link_pose("right_palm_link")
    centre = palm + world.link_pose("right_palm_link")[1] @ np.array([0.0, 0.0, -0.02])
    world.load_object(box_at(centre, 0.30), support=False)
    hit = world.object_collisions()
    inside = {c.a for c in hit if c.distance == float("-inf")}
    assert "right_palm_link" in inside
    world.load_object(box_at(centre, 0.30), support=False, interior=False)
    assert "right_palm_link" not in {c.a for c in world.object_collisions()}  # why the grid exists


def forearm_midpoint(world):
    elbow, _ = world.link_pose("right_forearm_link")
    wrist, _ = world.link_pose("right_wrist_1_link")
    return elbow, wrist


def test_box_on_the_forearm_then_moved_away(world):
    elbow, wrist = forearm_midpoint(world)
    mid = 0.5 * (elbow + wrist)
    world.load_object(box_at(mid, 0.06), support=False)
    hit = world.object_collisions(allowed_links=world.touch_links)
    assert "right_forearm_link" in names(hit)
    assert world.in_collision(world.model.home, allowed_object_links=world.touch_links)
    # 10 cm away, perpendicular to the forearm and away from the body
    axis = (wrist - elbow) / np.linalg.norm(wrist - elbow)
    out = np.array([1.0, 0.0, 0.0]) - axis[0] * axis
    out /= np.linalg.norm(out)
    world.load_object(box_at(mid + 0.10 * out, 0.06), support=False)
    assert world.object_collisions() == []
    assert not world.in_collision(world.model.home)


def test_margin_on_a_1cm_gap(world):
    """A table 1 cm below the right elbow: clear at margin 0.5 cm, a collision at 1.5 cm."""
    elbow, _ = world.link_pose("right_forearm_link")
    world.add_support(size=(0.3, 0.3, 0.05), xy=elbow[:2], top_z=0.0)
    d = min(c.distance for c in world.support_collisions(margin=5.0))
    world.add_support(size=(0.3, 0.3, 0.05), xy=elbow[:2], top_z=d - 0.01)
    cols = world.support_collisions(margin=5.0)
    assert min(c.distance for c in cols) == pytest.approx(0.01, abs=5e-4)
    assert all(c.b == SUPPORT for c in cols)
    assert world.support_collisions(margin=0.0) == []
    assert world.support_collisions(margin=0.005) == []
    assert names(world.support_collisions(margin=0.015)) - {SUPPORT} <= {"right_upper_arm_link", "right_forearm_link"}
    assert world.support_collisions(margin=0.015) != []
    assert not world.in_collision(world.model.home, margin=0.005)
    assert world.in_collision(world.model.home, margin=0.015)


def test_support_margin_applies_to_the_table_only(world):
    """support_margin is the clearance from the support alone: a table 1 cm below the elbow is
    a collision with support_margin 1.5 cm whatever the margin, and not with 0.5 cm; the
    object and the robot's own links keep ``margin`` (the transit's clearance from the table
    must not forbid the hands nearing the object or the arms passing each other)."""
    elbow, _ = world.link_pose("right_forearm_link")
    world.add_support(size=(0.3, 0.3, 0.05), xy=elbow[:2], top_z=0.0)
    d = min(c.distance for c in world.support_collisions(margin=5.0))
    world.add_support(size=(0.3, 0.3, 0.05), xy=elbow[:2], top_z=d - 0.01)
    home = world.model.home
    assert not world.in_collision(home, margin=0.0, support_margin=0.005)
    assert world.in_collision(home, margin=0.0, support_margin=0.015)
    gap = min(c.distance for c in world.self_collisions(margin=1.0))  # home's closest own links
    world.remove_support()
    assert not world.in_collision(home, margin=0.0, support_margin=gap + 0.01)
    assert world.in_collision(home, margin=gap + 0.001, support_margin=0.0)
    # an object 1 cm from the right palm: the support margin does not reach it
    palm, _ = world.link_pose("right_palm_link")
    world.load_object(box_at(palm + [0.0, 0.0, 0.2], 0.05), support=False)
    d_obj = min(c.distance for c in world.object_collisions(margin=5.0))
    assert not world.in_collision(home, margin=0.0, support_margin=d_obj + 0.01)
    assert world.in_collision(home, margin=d_obj + 0.001, support_margin=0.0)


def test_support_under_the_object(world):
    spec = load_support()
    obj = box_at((0.0, 0.55, 0.30), 0.25)
    world.load_object(obj)
    assert world.support_id is not None
    assert world.support_top_z == pytest.approx(obj.bounds[0, 2] - spec.gap_m)
    aabb = p.getAABB(world.support_id, physicsClientId=world.client)
    assert aabb[1][2] == pytest.approx(world.support_top_z, abs=1e-3)
    assert np.allclose(np.subtract(aabb[1], aabb[0]), spec.size_m, atol=1e-2)
    assert world.collisions(world.model.home) == []


def test_fingertip_into_the_palm(world):
    m = world.model
    q = np.array(m.home)
    q[m.indices(m.finger_joints["right"]["thumb"])] = [1.396, 1.163, 1.644, 1.719]  # thumb curled in
    world.set_q(q)
    hit = world.self_collisions()
    assert ("right_palm_link", "right_link_15.0_tip") in {(c.a, c.b) for c in hit}
    assert world.in_collision(q)
    q = np.array(m.home)
    q[m.indices(m.finger_joints["right"]["index"])] = [0.0, 1.2, 1.4, 1.4]  # flexed but clear
    assert not world.in_collision(q)


def palms_to(world, target, iters=150):
    """Both palms to one point with damped least squares on world.jacobian (position only)."""
    m = world.model
    q = np.array(m.home)
    for _ in range(iters):
        world.set_q(q)
        for side in ("right", "left"):
            arm = m.indices(m.arm_joints[side])
            pos, _ = world.link_pose(f"{side}_palm_link")
            ja = world.jacobian(f"{side}_palm_link")[:3, arm]
            dq = ja.T @ np.linalg.solve(ja @ ja.T + 1e-3 * np.eye(3), target - pos)
            q[arm] += np.clip(dq, -0.2, 0.2)
    world.set_q(q)
    return q


def test_arms_crossed(world):
    q = palms_to(world, np.array([0.0, 0.40, 0.80]))
    assert np.linalg.norm(world.link_pose("right_palm_link")[0] - world.link_pose("left_palm_link")[0]) < 1e-3
    hit = world.self_collisions()
    assert any(c.a.startswith("right_") and c.b.startswith("left_") for c in hit)
    assert world.in_collision(q)
    assert not world.in_collision(world.model.home)


def test_jacobian_matches_finite_differences(world):
    m = world.model
    rng = np.random.default_rng(5)
    q = rng.uniform(np.maximum(m.lower, -np.pi), np.minimum(m.upper, np.pi))
    for link in ("right_index_contact", "left_wrist_3_link", "left_palm_link"):
        j = world.jacobian(link, q)
        assert j.shape == (6, m.n)
        h = 1e-3
        for k in rng.choice(m.n, 12, replace=False):
            poses = []
            for sign in (1, -1):  # central differences
                q2 = q.copy()
                q2[k] += sign * h
                world.set_q(q2)
                poses.append(world.link_pose(link))
            (p1, r1), (p0, r0) = poses
            w = r1 @ r0.T  # small rotation: I + skew(omega) * 2h
            omega = np.array([w[2, 1] - w[1, 2], w[0, 2] - w[2, 0], w[1, 0] - w[0, 1]]) / (4 * h)
            assert np.allclose(j[:3, k], (p1 - p0) / (2 * h), atol=1e-4), (link, m.joint_names[k])
            assert np.allclose(j[3:, k], omega, atol=1e-4), (link, m.joint_names[k])
        # joints of the other arm do not move the link
        other = "left" if link.startswith("right") else "right"
        assert np.allclose(j[:, m.indices(m.side_joints(other))], 0.0)
        world.set_q(q)


def test_two_worlds_do_not_interfere(world):
    elbow, wrist = forearm_midpoint(world)
    with World() as other:
        other.load_object(box_at(0.5 * (elbow + wrist), 0.06), support=False)
        assert other.client != world.client
        assert other.in_collision(world.model.home)
        assert not world.in_collision(world.model.home)
        q = palms_to(other, np.array([0.0, 0.40, 0.80]), iters=60)
        assert not np.allclose(other.link_pose("right_palm_link")[0], world.link_pose("right_palm_link")[0])
        assert world.object_id is None and world.collisions() == []
        assert np.allclose(world.q, world.model.home) and not np.allclose(other.q, world.q)
        del q


def test_close_is_idempotent():
    w = World()
    cid = w.client
    w.close()
    w.close()
    assert w.closed
    with pytest.raises(WorldClosedError):
        w.set_q(w.model.home)
    with pytest.raises(WorldClosedError):
        w.self_collisions()
    with pytest.raises(WorldClosedError):
        w.link_pose("right_palm_link")
    assert p.getConnectionInfo(physicsClientId=cid)["isConnected"] == 0
    with World() as w2:
        assert not w2.closed
    assert w2.closed


def test_bad_input(world):
    with pytest.raises(InputError):
        world.set_q(np.zeros(3))
    with pytest.raises(InputError):
        world.link_pose("no_such_link")
    with pytest.raises(InputError):
        world.load_object(trimesh.Trimesh(vertices=np.zeros((3, 3)), faces=[[0, 1, 2]]))


@pytest.mark.parametrize("margin", [0.0, 0.01])
def test_in_collision_certificate_agrees_with_the_exact_queries(world, margin):
    """in_collision skips the support and object queries where bounding spheres certify the
    links clear; on 400 configurations around a catalog object (a third of them colliding or
    close) it answers exactly as the uncertified queries (collisions())."""
    from toolkit.objects import load_object

    world.load_object(load_object("bunny").mesh)
    m = world.model
    rng = np.random.default_rng(1)
    touch = tuple(world.touch_links)
    n_hit = n_certified = 0
    for i in range(400):
        q = np.clip(m.home + rng.normal(0.0, 0.5 if i % 2 else 0.25, m.n), m.lower, m.upper)
        allowed = touch if i % 3 == 0 else ()
        exact = bool(world.collisions(q, allowed, margin))
        assert world.in_collision(q, allowed, margin) == exact, (i, world.collisions(q, allowed, margin))
        n_hit += exact
        n_certified += all(world._certified(allowed, margin))
    assert 40 < n_hit < 360 and n_certified > 40, (n_hit, n_certified)  # both kinds were met


def test_moving_pairs_decide_the_held_joints_once(world):
    """With the fingers held, the pairs moving_pairs(arm joints) leaves out (inside a hand,
    hand to wrist) keep their distance: checking only the moving pairs gives the full answer."""
    m = world.model
    arm = np.concatenate([m.indices(m.arm_joints[s]) for s in ("right", "left")])
    moving = world.moving_pairs(arm)
    assert 0 < len(moving) < len(world.self_pairs)
    held = set(range(len(world.self_pairs))) - set(moving.tolist())
    assert all(world.self_pairs[i][0].split("_")[0] == world.self_pairs[i][1].split("_")[0] for i in held)
    assert len(world.moving_pairs(range(m.n))) == len(world.self_pairs)
    rng = np.random.default_rng(2)
    ref = m.home.copy()
    d_ref = [p.getClosestPoints(world.robot, world.robot, 1.0, linkIndexA=world.link_index(a), linkIndexB=world.link_index(b), physicsClientId=world.client) for a, b in (world.self_pairs[i] for i in sorted(held)[:10])]
    for _ in range(100):
        q = ref.copy()
        q[arm] = rng.uniform(m.lower[arm], m.upper[arm])
        assert world.in_collision(q, pairs=moving) == bool(world.self_collisions()), q
    world.set_q(q)
    d_now = [p.getClosestPoints(world.robot, world.robot, 1.0, linkIndexA=world.link_index(a), linkIndexB=world.link_index(b), physicsClientId=world.client) for a, b in (world.self_pairs[i] for i in sorted(held)[:10])]
    for r0, r1 in zip(d_ref, d_now):
        assert (min(c[8] for c in r0) if r0 else 1.0) == pytest.approx(min(c[8] for c in r1) if r1 else 1.0, abs=1e-6)


@pytest.mark.parametrize("margin", [0.0, 0.02])
def test_self_collision_prefilter_keeps_every_offending_pair(world, margin):
    """self_collisions queries PyBullet only for pairs whose bounding spheres are near; on 300
    configurations (a third of them self-colliding) it reports exactly the pairs a query of
    every pair finds."""
    m = world.model
    rng = np.random.default_rng(4)
    thr = np.where(world._pair_in_hand, 0.0, margin)
    n_hit = 0
    for i in range(300):
        q = np.clip(m.home + rng.normal(0.0, 0.4 if i % 2 else 1.0, m.n), m.lower, m.upper)
        world.set_q(q)
        got = {(c.a, c.b) for c in world.self_collisions(margin)}
        want = set()
        for n, (a, b) in enumerate(world.self_pairs):
            t = float(thr[n])
            res = p.getClosestPoints(world.robot, world.robot, max(t, 0.0), linkIndexA=world.link_index(a),
                                     linkIndexB=world.link_index(b), physicsClientId=world.client)
            if res and min(r[8] for r in res) < t - 1e-6:
                want.add((a, b))
        assert got == want, (i, got ^ want)
        n_hit += bool(want)
    assert 30 < n_hit < 270, n_hit


def test_set_q_writes_the_joints_that_change_and_ends_where_a_full_write_does(world):
    """set_q writes only the joints that differ from the last write (a transit moves 12 of
    44): after a sequence of partial changes PyBullet holds every joint of q, and the link
    poses equal those of a full write."""
    m = world.model
    rng = np.random.default_rng(3)
    q = np.asarray(m.home, dtype=float).copy()
    links = list(range(p.getNumJoints(world.robot, physicsClientId=world.client)))
    for k in range(6):
        some = rng.choice(m.n, size=int(rng.integers(1, m.n)), replace=False)
        q[some] = np.clip(q[some] + rng.normal(0, 0.2, len(some)), m.lower[some], m.upper[some])
        world.set_q(q)
        held = [s[0] for s in p.getJointStates(world.robot, world._q_index, physicsClientId=world.client)]
        assert np.array_equal(held, q)
        partial = [s[4] + s[5] for s in p.getLinkStates(world.robot, links, physicsClientId=world.client)]
        world.forget_q()
        world.set_q(q)
        full = [s[4] + s[5] for s in p.getLinkStates(world.robot, links, physicsClientId=world.client)]
        assert np.allclose(partial, full, atol=1e-12, rtol=0)


def test_set_q_writes_unless_pybullet_holds_q_already(world):
    """set_q skips the write (30 us) when PyBullet holds q already; after forget_q, which the
    execution calls at every physics step, it writes again whatever q is."""
    q = np.asarray(world.model.home, dtype=float).copy()
    q[0] += 0.3
    world.set_q(q)
    j = world._q_index[0]
    p.resetJointState(world.robot, j, q[0] + 0.5, physicsClientId=world.client)  # moved behind its back
    world.set_q(q)
    assert p.getJointState(world.robot, j, physicsClientId=world.client)[0] == pytest.approx(q[0] + 0.5)
    world.forget_q()
    world.set_q(q)
    assert p.getJointState(world.robot, j, physicsClientId=world.client)[0] == pytest.approx(q[0])
    assert not world.in_collision(world.model.home)


def test_bounding_capsules_hold_their_points_and_segment_distances_are_exact():
    """The capsule prefilter of self_collisions is sound when each link's capsule holds the
    link (every point within the radius of the segment) and the segment distance is exact:
    against a dense sampling of both segments, never above it, and within its spacing."""
    from toolkit.kernels import _segment_distance
    from toolkit.robot.hulls import bounding_capsule as _bounding_capsule

    rng = np.random.default_rng(5)
    for _ in range(20):
        pts = rng.normal(size=(200, 3)) * rng.uniform(0.01, 0.3, 3)
        ends, r = _bounding_capsule(pts)
        a, b = ends
        t = np.clip((pts - a) @ (b - a) / max((b - a) @ (b - a), 1e-300), 0.0, 1.0)
        assert np.linalg.norm(pts - (a + t[:, None] * (b - a)), axis=1).max() <= r + 1e-12
    s = np.linspace(0.0, 1.0, 801)
    for k in range(200):
        p1, q1, p2, q2 = rng.normal(size=(4, 3))
        if k % 4 == 0:
            q2 = p2 + 0.3 * (q1 - p1)  # parallel segments
        if k % 7 == 0:
            q1 = p1.copy()  # a point
        A = p1 + s[:, None] * (q1 - p1)
        B = p2 + s[:, None] * (q2 - p2)
        sampled = np.sqrt(((A[:, None, :] - B[None, :, :]) ** 2).sum(axis=2)).min()
        d = _segment_distance(p1, q1, p2, q2)
        step = (np.linalg.norm(q1 - p1) + np.linalg.norm(q2 - p2)) / 800
        assert d <= sampled + 1e-12 and d >= sampled - step, (k, d, sampled)


def test_link_states_are_pybullets_without_pybullet(world):
    """The compiled forward kinematics (kernels.link_states) gives PyBullet's centre-of-mass
    frames of every link, on 50 random configurations."""
    from toolkit.kernels import link_states

    assert world._fk is not None
    tables, _ = world._fk
    m = world.model
    rng = np.random.default_rng(5)
    n = p.getNumJoints(world.robot, physicsClientId=world.client)
    for _ in range(50):
        q = rng.uniform(m.lower, m.upper)
        out = np.empty((n, 7))
        link_states(q, *tables, out)
        world.set_q(q)
        ref = np.array([s[0] + s[1] for s in p.getLinkStates(world.robot, list(range(n)), physicsClientId=world.client)])
        assert np.abs(out[:, :3] - ref[:, :3]).max() < 1e-12
        same = np.minimum(np.abs(out[:, 3:] - ref[:, 3:]).max(axis=1), np.abs(out[:, 3:] + ref[:, 3:]).max(axis=1))
        assert same.max() < 1e-12


@pytest.mark.parametrize("limit", [0.0, 0.01])
def test_exact_shapes_never_certify_what_pybullet_finds_closer(world, limit):
    """LinkHulls.clear says a pair is at least ``limit`` apart only when PyBullet's distance
    is; and it does say so for most pairs PyBullet finds 3 mm beyond it (the UR5's hulls, the
    hand's boxes and spheres), on 150 random configurations of every self pair."""
    m = world.model
    rng = np.random.default_rng(6)
    pa, pb = world._pair_pa, world._pair_pb
    lim = np.full(len(pa), limit)
    wrong = far = certified_far = 0
    for i in range(150):
        q = np.clip(m.home + rng.normal(0.0, 0.4 if i % 2 else 1.0, m.n), m.lower, m.upper)
        world.set_q(q)
        world._link_centres()  # (the link states)
        ok = world._hulls.clear(world._states, pa, pb, lim)
        for n, (a, b) in enumerate(zip(world._pair_a_list, world._pair_b_list)):
            res = p.getClosestPoints(world.robot, world.robot, limit + 0.02, linkIndexA=a, linkIndexB=b,
                                     physicsClientId=world.client)
            d = min(r[8] for r in res) if res else np.inf
            wrong += bool(ok[n] and d < limit)
            if limit + 0.003 < d < limit + 0.02:
                far += 1
                certified_far += bool(ok[n])
    assert wrong == 0
    assert far > 100 and certified_far > 0.9 * far, (far, certified_far)


def test_support_is_certified_by_exact_shapes_only_when_pybullet_agrees(world):
    """LinkHulls.clear_of_box against the table top: never clear when PyBullet finds a link
    within the limit; clear for most configurations PyBullet finds 3 mm beyond it."""
    world.add_support(top_z=0.35)
    c, h = world._support_box
    m = world.model
    rng = np.random.default_rng(7)
    rows = np.arange(len(world._col_links))
    wrong = far = certified = 0
    for i in range(200):
        q = np.clip(m.home + rng.normal(0.0, 0.8, m.n), m.lower, m.upper)
        world.set_q(q)
        world._link_centres()
        ok = world._hulls.clear_of_box(world._states, rows, c, h, 0.01)
        res = p.getClosestPoints(world.robot, world.support_id, 0.05, physicsClientId=world.client)
        d = min(r[8] for r in res) if res else np.inf
        wrong += bool(ok and d < 0.01)
        if d > 0.013:
            far += 1
            certified += bool(ok)
    assert wrong == 0
    assert far > 30 and certified > 0.9 * far, (far, certified)


def test_in_collision_writes_into_pybullet_only_when_asked(world):
    """A state check the bounding volumes and exact shapes decide leaves PyBullet's joints
    alone; the next use of the body id (``robot``, ``client``) writes them, so PyBullet's own
    answers are of the checked configuration."""
    m = world.model
    q = np.asarray(m.home, dtype=float).copy()
    q[0] += 0.2
    j = world._q_index[0]
    arm = np.concatenate([m.indices(m.arm_joints[s]) for s in ("right", "left")])
    assert not world.in_collision(q, pairs=world.moving_pairs(arm))  # (as a transit checks)
    assert world._pending is not None  # not written yet
    held = p.getJointState(world._body, j, physicsClientId=world._cid)[0]
    assert held == pytest.approx(m.home[0])
    tips = world.contact_points()  # PyBullet's forward kinematics: written first
    assert p.getJointState(world.robot, j, physicsClientId=world.client)[0] == pytest.approx(q[0])
    assert np.allclose(tips[("right", "thumb")], world.contact_points(q)[("right", "thumb")])


def test_without_the_compiled_kinematics_the_answers_are_the_same(world):
    """A world whose joints the compiled forward kinematics cannot follow reads PyBullet's link
    states instead (written first); its state checks answer as the compiled ones, on 100
    configurations around the home pose."""
    m = world.model
    rng = np.random.default_rng(9)
    with World() as plain:
        plain._fk = None
        for _ in range(100):
            q = np.clip(m.home + rng.normal(0.0, 0.6, m.n), m.lower, m.upper)
            assert plain.in_collision(q) == world.in_collision(q)
            assert plain.in_collision(q, margin=0.02) == world.in_collision(q, margin=0.02)
