"""The ADARS URDF: it loads everywhere, matches the vendor files and the authors' layout, and its
forward kinematics agree with an independent UR5 DH computation."""

from __future__ import annotations

import importlib.util
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pybullet as p
import pytest
import trimesh

from toolkit.errors import InputError
from toolkit.robot.description import SIDES, default_description, load_fingertips
from toolkit.robot.urdf import (
    ROBOT_URDF,
    USED_FINGERS,
    example_robot_data_dir,
    load_robot_model,
    resolved_urdf,
    urdf_relative_path,
)
from toolkit.robot.world import World

# standard UR5 DH table (Universal Robots), independent of the URDF
UR5_D = (0.089159, 0.0, 0.0, 0.10915, 0.09465, 0.0823)
UR5_A = (0.0, -0.425, -0.39225, 0.0, 0.0, 0.0)
UR5_ALPHA = (np.pi / 2, 0.0, 0.0, np.pi / 2, -np.pi / 2, 0.0)
PAN_YAW = 0.785398  # the authors' shoulder-pan origin yaw


def dh_fk(q) -> np.ndarray:
    """(4,4) UR 'base' frame -> tool flange for the 6 arm angles."""
    t = np.eye(4)
    for th, d, a, al in zip(q, UR5_D, UR5_A, UR5_ALPHA):
        ct, st, ca, sa = np.cos(th), np.sin(th), np.cos(al), np.sin(al)
        t = t @ np.array([[ct, -st * ca, st * sa, a * ct], [st, ct * ca, -ct * sa, a * st], [0, sa, ca, d], [0, 0, 0, 1]])
    return t


def rot_z(a: float) -> np.ndarray:
    t = np.eye(4)
    t[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    return t


@pytest.fixture(scope="module")
def model():
    return load_robot_model()


@pytest.fixture(scope="module")
def world():
    with World() as w:
        yield w


def vendor(rel: str) -> ET.Element:
    return ET.parse(example_robot_data_dir() / "robots" / rel).getroot()


def test_paths():
    assert urdf_relative_path() == "urdf/adars.urdf"
    assert ROBOT_URDF.is_file()
    text = ROBOT_URDF.read_text()
    assert "package://example-robot-data/robots/" in text  # portable in the repository
    res = resolved_urdf()
    assert res == resolved_urdf()  # cached
    assert "package://" not in res.read_text()
    meshes = [el.get("filename") for el in ET.parse(res).getroot().iter("mesh")]
    assert all(Path(f).is_absolute() and Path(f).is_file() for f in meshes)  # urdf/meshes/... too
    assert any(f.endswith("ur5_forearm_vhacd.obj") for f in meshes)


def test_decomposed_forearm_clears_wrist_2_where_its_hull_did_not(model):
    """The forearm's convex hull touched wrist 2 once wrist 1 turned 0.4 rad from home (2.4 mm
    deep from there on, at every angle: an artefact of the hull); the decomposition keeps them
    about 1 cm apart over wrist 1 turning -1..2 rad, as the meshes are."""
    from toolkit.robot.world import World

    j = model.joint_names.index("right_wrist_1_joint")
    with World(model) as w:
        a, b = w.link_index("right_forearm_link"), w.link_index("right_wrist_2_link")
        gaps = []
        for dq in np.linspace(-1.0, 2.0, 13):
            q = model.home.copy()
            q[j] += dq
            w.set_q(q)
            res = p.getClosestPoints(w.robot, w.robot, 0.1, linkIndexA=a, linkIndexB=b, physicsClientId=w.client)
            gaps.append(min(r[8] for r in res))
    assert min(gaps) > 0.005, gaps


def test_committed_urdf_is_the_build_output():
    spec = importlib.util.spec_from_file_location("build_adars", ROBOT_URDF.parent / "build_adars.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    import yaml

    robots = mod.robots_dir()
    text, info = mod.build(robots, yaml.safe_load((ROBOT_URDF.parent / "adars.yaml").read_text()), mod.decomposed_meshes(robots))
    assert text == ROBOT_URDF.read_text(), "urdf/adars.urdf is stale: run python urdf/build_adars.py"
    assert len(info["pads"]) == 6


def test_loads_in_pybullet(model):
    cid = p.connect(p.DIRECT)
    try:
        body = p.loadURDF(str(resolved_urdf()), useFixedBase=True, flags=p.URDF_IGNORE_VISUAL_SHAPES, physicsClientId=cid)
        infos = [p.getJointInfo(body, i, physicsClientId=cid) for i in range(p.getNumJoints(body, physicsClientId=cid))]
        movable = [i[1].decode() for i in infos if i[2] != p.JOINT_FIXED]
        assert movable == list(model.joint_names)
        assert len(movable) == 2 * (6 + 16)
        links = {i[12].decode() for i in infos}
        assert {"right_link_3.0_tip", "left_palm_link", "right_wrist_3_link", "left_thumb_contact"} <= links
    finally:
        p.disconnect(physicsClientId=cid)


def test_loads_in_yourdfpy_and_agrees_with_pybullet(model, world):
    import yourdfpy

    u = yourdfpy.URDF.load(str(resolved_urdf()), load_meshes=False, build_scene_graph=True)
    assert set(u.actuated_joint_names) == set(model.joint_names)
    rng = np.random.default_rng(3)
    q = rng.uniform(np.maximum(model.lower, -np.pi), np.minimum(model.upper, np.pi))
    u.update_cfg({n: v for n, v in zip(model.joint_names, q)})
    world.set_q(q)
    for link in ("right_palm_link", "left_index_contact", "right_thumb_contact", "left_tool0"):
        t = u.get_transform(link, "world")
        pos, rot = world.link_pose(link)
        assert np.allclose(t[:3, 3], pos, atol=1e-6) and np.allclose(t[:3, :3], rot, atol=1e-6)


def test_loads_in_pinocchio(model):
    pin = pytest.importorskip("pinocchio")
    m = pin.buildModelFromUrdf(str(resolved_urdf()))
    assert m.nq == model.n
    assert {m.names[i] for i in range(1, m.njoints)} == set(model.joint_names)


def test_joints_match_vendor_files(model):
    ur = {j.get("name"): j for j in vendor("ur_description/urdf/ur5_robot.urdf").findall("joint")}
    ours = {j.get("name"): j for j in ET.parse(ROBOT_URDF).getroot().findall("joint")}
    for side in SIDES:
        hand = {j.get("name"): j for j in vendor(f"allegro_hand_description/urdf/allegro_{side}_hand.urdf").findall("joint")}
        for src in (ur, hand):
            for name, vj in src.items():
                if name == "world_joint":
                    continue
                oj = ours[f"{side}_{name}"]
                assert oj.get("type") == vj.get("type")
                if vj.get("type") == "fixed":
                    continue
                i = model.index(f"{side}_{name}")
                lim = vj.find("limit")
                assert model.lower[i] == pytest.approx(float(lim.get("lower")))
                assert model.upper[i] == pytest.approx(float(lim.get("upper")))
                assert oj.find("axis").get("xyz") == vj.find("axis").get("xyz")
                vo, oo = vj.find("origin"), oj.find("origin")
                vx = np.array(vo.get("xyz").split(), float)
                ox = np.array(oo.get("xyz").split(), float)
                assert np.allclose(vx, ox)
                vr = np.array((vo.get("rpy") or "0 0 0").split(), float)
                orr = np.array((oo.get("rpy") or "0 0 0").split(), float)
                expect = vr + (np.array([0, 0, PAN_YAW]) if name == "shoulder_pan_joint" else 0)
                assert np.allclose(orr, expect)
    assert len(model.arm_joints["right"]) == 6
    assert all(len(model.finger_joints[s][f]) == 4 for s in SIDES for f in ("thumb", "index", "middle", "ring"))


@pytest.mark.parametrize("side", SIDES)
def test_arm_fk_matches_dh(world, side):
    """tool0 from PyBullet == yaml base pose * Rz(pi) (ROS base_link -> UR base) * DH(q + yaw)."""
    desc = default_description()
    base = np.eye(4)
    base[:3, :3] = desc.bases[side].rotation
    base[:3, 3] = desc.bases[side].position
    m = world.model
    rng = np.random.default_rng(7)
    arm = m.indices(m.arm_joints[side])
    for _ in range(25):
        q = np.array(m.home)
        q[arm] = rng.uniform(-2 * np.pi, 2 * np.pi, 6)
        world.set_q(q)
        x = q[arm].copy()
        x[0] += PAN_YAW
        t = base @ rot_z(np.pi) @ dh_fk(x)
        pos, rot = world.link_pose(f"{side}_tool0")
        assert np.linalg.norm(pos - t[:3, 3]) < 1e-6
        assert np.abs(rot - t[:3, :3]).max() < 1e-6
        # wrist_3 sits d6 behind the flange along its axis
        w3, _ = world.link_pose(f"{side}_wrist_3_link")
        assert np.linalg.norm(w3 - (t[:3, 3] - UR5_D[5] * t[:3, 2])) < 1e-6
    world.set_q(m.home)


def test_hand_mount(world):
    """Palm = wrist_3 * support (rpy -pi/2 0 0, xyz 0 0.1089 0) * (rpy 0 0 pi/2, xyz 0 0.009 0.111)."""
    from scipy.spatial.transform import Rotation

    def tf(xyz, rpy):
        t = np.eye(4)
        t[:3, :3] = Rotation.from_euler("xyz", rpy).as_matrix()
        t[:3, 3] = xyz
        return t

    for side in SIDES:
        pw, rw = world.link_pose(f"{side}_wrist_3_link")
        w3 = np.eye(4)
        w3[:3, :3], w3[:3, 3] = rw, pw
        t = w3 @ tf((0, 0.1089, 0), (-np.pi / 2, 0, 0)) @ tf((0, 0.009, 0.111), (0, 0, np.pi / 2))
        pp, rp = world.link_pose(f"{side}_palm_link")
        assert np.allclose(pp, t[:3, 3], atol=1e-6) and np.allclose(rp, t[:3, :3], atol=1e-6)


def test_contact_links_on_the_pad(world):
    """Each contact frame sits on the tip mesh surface (palm side; the thumb's at its end),
    +z = the mesh's outward normal."""
    m = world.model
    spec = load_fingertips()
    meshes = {
        "thumb": trimesh.load(example_robot_data_dir() / "robots/allegro_hand_description/meshes/link_15.0_tip.STL"),
        "index": trimesh.load(example_robot_data_dir() / "robots/allegro_hand_description/meshes/link_3.0_tip.STL"),
    }
    meshes["middle"] = meshes["index"]
    rng = np.random.default_rng(11)
    q = rng.uniform(np.maximum(m.lower, -np.pi), np.minimum(m.upper, np.pi))
    world.set_q(q)
    cps = world.contact_points()
    assert set(cps) == {(s, f) for s in SIDES for f in USED_FINGERS}
    for side in SIDES:
        for finger in USED_FINGERS:
            tip_p, tip_r = world.link_pose(m.tip_links[side][finger])
            c_p, c_r = world.link_pose(m.contact_links[side][finger])
            assert np.allclose(cps[(side, finger)], c_p)
            assert 0.005 < np.linalg.norm(c_p - tip_p) < 0.02
            local = tip_r.T @ (c_p - tip_p)
            normal = tip_r.T @ c_r[:, 2]
            assert np.allclose(local, spec.offset(finger), atol=1e-6)
            assert np.allclose(normal, spec.normal(finger), atol=1e-6)
            mesh = meshes[finger]
            closest, dist, tri = trimesh.proximity.closest_point(mesh, local[None])
            assert dist[0] < 2e-4  # on the surface
            assert mesh.face_normals[tri[0]] @ normal > 0.98  # outward normal
            # the palm side: the tip moves along +normal when the distal joint flexes (for the
            # thumb, whose contact is at the end, along the contact frame's +y)
            j = m.finger_joints[side][finger][3]
            q2 = q.copy()
            q2[m.index(j)] += 1e-3
            world.set_q(q2)
            moved = world.link_pose(m.tip_links[side][finger])[0] - tip_p
            world.set_q(q)
            along = c_r[:, 1] if finger == "thumb" else c_r[:, 2]
            assert moved @ along > 0.9 * np.linalg.norm(moved)
    world.set_q(m.home)


def test_home_within_limits_and_collision_free(model, world):
    assert model.within_limits(model.home)
    assert world.collisions(model.home) == []
    box = trimesh.creation.box((0.5, 0.5, 0.5))
    box.apply_translation(default_description().object_position)
    world.load_object(box)
    try:
        # 5 cm from the object region, the table and the other arm; an arm's own links need only
        # be apart (its forearm and wrist 3 are 4.8 cm apart at home)
        near = world.collisions(model.home, margin=0.05)
        side = lambda name: name.split("_")[0]  # noqa: E731
        assert [c for c in near if side(c.a) != side(c.b)] == [], near
        assert world.collisions(model.home, margin=0.0) == []
    finally:
        world.remove_object()
        world.remove_support()
    # hands raised and out to the sides, left the mirror image of the right
    world.set_q(model.home)
    r, _ = world.link_pose("right_palm_link")
    l, _ = world.link_pose("left_palm_link")
    assert r[0] > 0.4 and l[0] < -0.4 and min(r[2], l[2]) > 0.7
    assert np.allclose(r * [-1, 1, 1], l, atol=1e-3)


def test_resolved_urdf_errors(tmp_path):
    with pytest.raises(InputError, match="not found"):
        resolved_urdf(tmp_path / "nope.urdf")
    bad = tmp_path / "bad.urdf"
    bad.write_text(
        '<robot name="x"><link name="a"><visual><geometry><mesh filename="package://example-robot-data/robots/'
        'nothing/here.stl"/></geometry></visual></link></robot>'
    )
    with pytest.raises(InputError, match="here.stl"):
        resolved_urdf(bad)
    notxml = tmp_path / "broken.urdf"
    notxml.write_text("<robot")
    with pytest.raises(InputError, match="broken.urdf"):
        resolved_urdf(notxml)
