#!/usr/bin/env python
"""Compose ``urdf/adars.urdf`` (two UR5 arms, an Allegro hand on each) from example-robot-data.

Reproducible: the output depends only on the vendor files shipped by the ``example-robot-data``
pip package and on ``urdf/adars.yaml``.  Run::

    python urdf/build_adars.py            # (re)write urdf/adars.urdf
    python urdf/build_adars.py --check    # exit 1 if the committed file is out of date

Layout (numbers from the authors' Kautham dual-arm demo, see shared/FACTS.md; numbers only):

- root link ``world``; every arm link/joint prefixed ``right_`` / ``left_``;
- each arm's ``base_link`` fixed to ``world`` at the ``arms:`` pose of adars.yaml
  (position + axis-angle, written as URDF rpy);
- the UR5 chain of ``ur_description/urdf/ur5_robot.urdf`` with the shoulder-pan joint origin
  yawed by 0.785398 rad (the authors' chain);
- ``<side>_hand_support`` fixed on ``wrist_3_link`` (rpy -pi/2 0 0, xyz 0 0.1089 0) and the
  Allegro ``palm_link`` fixed on the support (rpy 0 0 pi/2, xyz 0 0.009 0.111); right Allegro
  hand on the right arm, left hand on the left arm, hand links prefixed too;
- ``<side>_<finger>_contact`` fixed on the tip links of thumb (link_15.0_tip), index
  (link_3.0_tip) and middle (link_7.0_tip), origin on the pad surface on the palm side, +z along
  the pad's outward normal there (see :func:`pad_contact`).

Mesh paths stay ``package://example-robot-data/robots/...`` (portable); ``toolkit.robot.urdf``
resolves them for the simulator.  Exception: the collision meshes of the UR5 forearm and upper
arm.  PyBullet collides a mesh as its convex hull, and these two are long and bent: their hulls
are 1.55x and 1.46x the meshes' volume and make the forearm touch wrist 2 whenever wrist 1 turns
0.4 rad from the home pose (the real links stay about 1 cm apart).  They are replaced by convex
decompositions (PyBullet's V-HACD, 3 parts each, 1.16x the volume), written once to
``urdf/meshes/`` (``--meshes`` writes them again) and named by a path relative to the URDF.  The support has a small adapter cylinder (flange to palm) as
visual and collision geometry: the vendor files have none and the Kautham values only give frames.
"""

from __future__ import annotations

import argparse
import copy
import glob
import importlib.util
import math
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import yaml
from scipy.spatial.transform import Rotation

HERE = Path(__file__).resolve().parent
YAML_FILE = HERE / "adars.yaml"
OUT_FILE = HERE / "adars.urdf"
PACKAGE_PREFIX = "package://example-robot-data/"

SIDES = ("right", "left")
# the authors' chain (Kautham UR5_AllegroHand{L,R}): shoulder-pan origin yaw, support and palm frames
SHOULDER_PAN_YAW = 0.785398
SUPPORT_RPY = (-math.pi / 2, 0.0, 0.0)
SUPPORT_XYZ = (0.0, 0.1089, 0.0)
PALM_RPY = (0.0, 0.0, math.pi / 2)
PALM_XYZ = (0.0, 0.009, 0.111)
# finger -> (distal revolute joint, tip link); ring (link_11.0_tip) stays in the model, unused
USED_FINGERS = {
    "thumb": ("joint_15.0", "link_15.0_tip"),
    "index": ("joint_3.0", "link_3.0_tip"),
    "middle": ("joint_7.0", "link_7.0_tip"),
}
UR5_FLANGE_Y = 0.0823  # wrist_3_link -> tool flange (ur5_robot.urdf tool0 offset)
MESH_DIR = HERE / "meshes"
#: UR5 collision meshes replaced by convex decompositions: vendor file stem -> our OBJ (in MESH_DIR)
DECOMPOSED = {"forearm": "ur5_forearm_vhacd.obj", "upperarm": "ur5_upperarm_vhacd.obj"}
#: V-HACD settings (PyBullet's implementation; deterministic for a given input)
VHACD = {"resolution": 200_000, "concavity": 0.0025, "maxNumVerticesPerCH": 64}
ADAPTER_RADIUS = 0.0375  # the UR5 wrist is 75 mm across


# ---------------------------------------------------------------------------------------------
# vendor files
def robots_dir() -> Path:
    """The ``example-robot-data/robots`` folder of the installed pip package (no hard-coded venv)."""
    cands: list[Path] = []
    try:  # the Python module, when the package ships one
        spec = importlib.util.find_spec("example_robot_data")
    except (ImportError, ValueError):
        spec = None
    if spec is not None and spec.origin:
        cands.append(Path(spec.origin).resolve().parent)
    import site
    import sysconfig

    roots = {sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"], *site.getsitepackages()}
    for root in sorted(roots):
        cands += [Path(p) for p in glob.glob(str(Path(root) / "cmeel.prefix/share/example-robot-data/robots"))]
    for c in cands:
        for sub in (c, c / "robots", c.parent / "share/example-robot-data/robots"):
            if (sub / "ur_description/urdf/ur5_robot.urdf").is_file():
                return sub
    raise FileNotFoundError(
        "example-robot-data not found (looked for cmeel.prefix/share/example-robot-data/robots under "
        f"{sorted(roots)}); pip install example-robot-data"
    )


def resolve_package(url: str, robots: Path) -> Path:
    if not url.startswith(PACKAGE_PREFIX + "robots/"):
        raise ValueError(f"unexpected mesh path {url}")
    return robots / url[len(PACKAGE_PREFIX + "robots/") :]


def decompose(stl: Path, out: Path) -> None:
    """Write the V-HACD convex decomposition of ``stl`` to ``out`` (an OBJ, one object per
    convex part, which PyBullet loads as a compound of hulls)."""
    import tempfile

    import pybullet as pb
    import trimesh

    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / "in.obj"
        trimesh.load(stl, force="mesh").export(src)
        client = pb.connect(pb.DIRECT)
        try:
            pb.vhacd(str(src), str(out), str(Path(tmp) / "vhacd.log"), physicsClientId=client, **VHACD)
        finally:
            pb.disconnect(client)
    if not out.is_file() or out.stat().st_size == 0:
        raise RuntimeError(f"V-HACD wrote nothing for {stl}")


def decomposed_meshes(robots: Path, rewrite: bool = False) -> dict[str, str]:
    """Vendor collision-mesh URL -> the path (relative to the URDF) of its decomposition,
    written when missing or when ``rewrite``."""
    out = {}
    for stem, name in DECOMPOSED.items():
        url = f"{PACKAGE_PREFIX}robots/ur_description/meshes/ur5/collision/{stem}.stl"
        dest = MESH_DIR / name
        if rewrite or not dest.is_file():
            decompose(resolve_package(url, robots), dest)
            print(f"wrote {dest}", file=sys.stderr)
        out[url] = dest.relative_to(HERE).as_posix()
    return out


# ---------------------------------------------------------------------------------------------
# small XML helpers
def fmt(x: float) -> str:
    s = f"{x:.12g}"
    return "0" if s in ("-0", "0") else s


def fmt3(v) -> str:
    return " ".join(fmt(float(a)) for a in v)


def origin_el(xyz, rpy) -> ET.Element:
    return ET.Element("origin", {"xyz": fmt3(xyz), "rpy": fmt3(rpy)})


def fixed_joint(name: str, parent: str, child: str, xyz, rpy) -> ET.Element:
    j = ET.Element("joint", {"name": name, "type": "fixed"})
    ET.SubElement(j, "parent", {"link": parent})
    ET.SubElement(j, "child", {"link": child})
    j.append(origin_el(xyz, rpy))
    return j


def frame_link(name: str) -> ET.Element:
    """A massless frame link (like the vendor's tool0)."""
    link = ET.Element("link", {"name": name})
    ine = ET.SubElement(link, "inertial")
    ET.SubElement(ine, "mass", {"value": "0"})
    ine.append(origin_el((0, 0, 0), (0, 0, 0)))
    ET.SubElement(ine, "inertia", {k: "0" for k in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")})
    return link


def rpy_of(rot: np.ndarray) -> np.ndarray:
    """URDF rpy (R = Rz(y) Ry(p) Rx(r)) of a rotation matrix."""
    return Rotation.from_matrix(rot).as_euler("xyz")


def origin_of(el: ET.Element | None) -> tuple[np.ndarray, np.ndarray]:
    """(xyz, rpy) of an <origin> (identity when absent)."""
    if el is None:
        return np.zeros(3), np.zeros(3)
    xyz = np.array([float(a) for a in el.get("xyz", "0 0 0").split()])
    rpy = np.array([float(a) for a in el.get("rpy", "0 0 0").split()])
    return xyz, rpy


def prefixed(root: ET.Element, prefix: str, drop_links=(), drop_joints=()) -> tuple[list, list]:
    """(links, joints) of a vendor URDF with every link/joint name prefixed (transmissions and
    gazebo tags dropped)."""
    links, joints = [], []
    for el in root:
        if el.tag == "link" and el.get("name") not in drop_links:
            e = copy.deepcopy(el)
            e.set("name", prefix + e.get("name"))
            links.append(e)
        elif el.tag == "joint" and el.get("name") not in drop_joints:
            e = copy.deepcopy(el)
            e.set("name", prefix + e.get("name"))
            for tag in ("parent", "child"):
                t = e.find(tag)
                t.set("link", prefix + t.get("link"))
            joints.append(e)
    return links, joints


def vendor_colours(root: ET.Element) -> dict[str, str]:
    return {m.get("name"): m.find("color").get("rgba") for m in root.iter("material") if m.find("color") is not None}


def inline_materials(links: list[ET.Element], colours: dict[str, str], prefix: str) -> None:
    """Vendor visuals refer to materials by name after the first definition; give each its rgba."""
    for link in links:
        for vis in link.findall("visual"):
            mat = vis.find("material")
            if mat is None:
                continue
            col = mat.find("color")
            rgba = col.get("rgba") if col is not None else colours.get(mat.get("name"))
            vis.remove(mat)
            if rgba is not None:
                m = ET.SubElement(vis, "material", {"name": f"{prefix}{link.get('name')}_rgba"})
                ET.SubElement(m, "color", {"rgba": rgba})


# ---------------------------------------------------------------------------------------------
# fingertip pad
def fit_sphere(points: np.ndarray) -> tuple[np.ndarray, float, float]:
    """Least-squares sphere through (n,3) points: (centre, radius, max |residual|)."""
    a = np.c_[2 * points, np.ones(len(points))]
    sol = np.linalg.lstsq(a, (points**2).sum(1), rcond=None)[0]
    c = sol[:3]
    r = float(np.sqrt(sol[3] + c @ c))
    res = float(np.abs(np.linalg.norm(points - c, axis=1) - r).max())
    return c, r, res


# The thumb opposes the fingers with its end, not with the side its distal joint flexes towards:
# over 5863 random right-hand configurations in which index and middle pads face the thumb, the
# direction from the thumb tip to the fingers had mean (-0.17, -0.35, 0.92) in the thumb's tip
# frame (23 deg from the tip axis), against (0.95, 0.31, -0.07) (the flexion side) for the index.
# So the thumb's contact is the end of its dome; index and middle use the flexion side.
END_OF_TIP = ("thumb",)


def pad_contact(tip_mesh: Path, distal_axis: np.ndarray, tip_offset: np.ndarray, at_end: bool = False) -> dict:
    """Contact frame on a fingertip pad, in the tip link frame.

    The Allegro tip mesh (link_3.0_tip.STL, link_15.0_tip.STL, no visual origin offset so mesh
    coordinates are tip-link coordinates) is a cylinder of radius 12 mm for z in [-11, 0] mm capped
    by a hemisphere for z > 0.  A least-squares sphere through the vertices with z > 0 gives the pad
    centre and radius.  The palm side is the direction the tip moves when the distal joint flexes
    (positive angle): axis x (tip position relative to the joint), expressed in the tip frame (the
    tip joint has no rotation).  The contact point is centre + radius * that direction; the pad's
    outward normal there is the same direction and becomes the contact frame's +z.
    """
    import trimesh

    mesh = trimesh.load(str(tip_mesh), force="mesh")
    v = np.asarray(mesh.vertices, dtype=float)
    dome = v[v[:, 2] > 1e-4]
    centre, radius, resid = fit_sphere(dome)
    if resid > 2e-4 or np.linalg.norm(centre) > 1e-3:
        raise RuntimeError(f"{tip_mesh.name}: pad is not a sphere about the tip origin (c={centre}, res={resid})")
    close = np.cross(distal_axis, tip_offset)
    close /= np.linalg.norm(close)
    z = np.array([0.0, 0.0, 1.0]) if at_end else close
    point = centre + radius * z
    # contact frame: +z = outward normal; y towards the finger's end (tip-link z made orthogonal
    # to the normal) on the flexion side, towards the flexion side at the end; x = y cross z
    y = (close if at_end else np.array([0.0, 0.0, 1.0])) - (close[2] if at_end else z[2]) * z
    y /= np.linalg.norm(y)
    rot = np.c_[np.cross(y, z), y, z]
    return {"centre": centre, "radius": radius, "residual": resid, "point": point, "normal": z, "rot": rot}


# ---------------------------------------------------------------------------------------------
def arm_poses(desc: dict) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    out = {}
    for side in SIDES:
        a = desc["arms"][side]
        axis = np.asarray(a["base_axis"], dtype=float)
        rot = Rotation.from_rotvec(axis / np.linalg.norm(axis) * float(a["base_angle"])).as_matrix()
        out[side] = (np.asarray(a["base_position"], dtype=float), rot)
    return out


def build(robots: Path, desc: dict, collision_meshes: dict[str, str] | None = None) -> tuple[str, dict]:
    """(URDF text, info) for the layout in ``desc`` (the parsed adars.yaml); ``collision_meshes``
    maps vendor collision-mesh URLs to the files that replace them (:func:`decomposed_meshes`)."""
    collision_meshes = collision_meshes or {}
    ur = ET.parse(robots / "ur_description/urdf/ur5_robot.urdf").getroot()
    robot = ET.Element("robot", {"name": "adars"})
    robot.append(ET.Comment(
        " ADARS: two UR5 + Allegro hands. GENERATED by urdf/build_adars.py from example-robot-data "
        "(ur_description/urdf/ur5_robot.urdf, allegro_hand_description/urdf/allegro_{right,left}_hand.urdf) "
        "and urdf/adars.yaml; do not edit by hand. "
    ))
    robot.append(frame_link("world"))
    poses = arm_poses(desc)
    info: dict = {"pads": {}}

    hands = {side: ET.parse(robots / f"allegro_hand_description/urdf/allegro_{side}_hand.urdf").getroot() for side in SIDES}
    for side in SIDES:
        p = side + "_"
        # --- arm: vendor links/joints minus its own 'world' and world_joint; transmissions dropped
        links, joints = prefixed(ur, p, drop_links=("world",), drop_joints=("world_joint",))
        inline_materials(links, vendor_colours(ur), "")
        for link in links:
            for mesh in link.iterfind("collision/geometry/mesh"):
                mesh.set("filename", collision_meshes.get(mesh.get("filename"), mesh.get("filename")))
        for j in joints:
            if j.get("name") == p + "shoulder_pan_joint":
                xyz, rpy = origin_of(j.find("origin"))
                if np.any(np.abs(rpy) > 1e-12):
                    raise RuntimeError("ur5_robot.urdf: shoulder_pan_joint origin already rotated")
                j.remove(j.find("origin"))
                j.insert(0, origin_el(xyz, (0.0, 0.0, SHOULDER_PAN_YAW)))
        pos, rot = poses[side]
        robot.append(ET.Comment(f" ===== {side} arm (UR5) ===== "))
        robot.append(fixed_joint(p + "arm_mount_joint", "world", p + "base_link", pos, rpy_of(rot)))
        for el in links + joints:
            robot.append(el)

        # --- support (flange adapter) and hand
        robot.append(ET.Comment(f" ===== {side} hand support and Allegro {side} hand ===== "))
        sup = ET.Element("link", {"name": p + "hand_support"})
        # adapter cylinder from the tool flange (wrist_3 y = 0.0823, i.e. support z = 0.0823 - 0.1089)
        # to the palm's lower face (palm z = -0.095, i.e. support z = 0.111 - 0.095)
        z0, z1 = UR5_FLANGE_Y - SUPPORT_XYZ[1], PALM_XYZ[2] - 0.095
        length, zc = z1 - z0, 0.5 * (z0 + z1)
        for tag in ("visual", "collision"):
            g = ET.SubElement(sup, tag)
            g.append(origin_el((0, 0, zc), (0, 0, 0)))
            geo = ET.SubElement(g, "geometry")
            ET.SubElement(geo, "cylinder", {"radius": fmt(ADAPTER_RADIUS), "length": fmt(length)})
            if tag == "visual":
                m = ET.SubElement(g, "material", {"name": p + "hand_support_rgba"})
                ET.SubElement(m, "color", {"rgba": "0.6 0.6 0.65 1"})
        mass = 0.1
        ixx = mass * (3 * ADAPTER_RADIUS**2 + length**2) / 12
        ine = ET.SubElement(sup, "inertial")
        ET.SubElement(ine, "mass", {"value": fmt(mass)})
        ine.append(origin_el((0, 0, zc), (0, 0, 0)))
        ET.SubElement(ine, "inertia", {"ixx": fmt(ixx), "ixy": "0", "ixz": "0", "iyy": fmt(ixx), "iyz": "0",
                                       "izz": fmt(mass * ADAPTER_RADIUS**2 / 2)})
        robot.append(sup)
        robot.append(fixed_joint(p + "hand_support_joint", p + "wrist_3_link", p + "hand_support", SUPPORT_XYZ, SUPPORT_RPY))

        hand = hands[side]
        hlinks, hjoints = prefixed(hand, p)
        inline_materials(hlinks, vendor_colours(hand), "")

        # canonical order: palm, then fingers by joint number (0-3 index, 4-7 middle, 8-11 ring,
        # 12-15 thumb), each link followed by the joint that carries it
        def num(name: str) -> float:
            return float(name[len(p) :].split("_")[1]) + (0.5 if name.endswith("_tip") else 0.0)

        by_child = {j.find("child").get("link"): j for j in hjoints}
        robot.append(fixed_joint(p + "palm_joint", p + "hand_support", p + "palm_link", PALM_XYZ, PALM_RPY))
        palm = [l for l in hlinks if l.get("name") == p + "palm_link"]
        robot.extend(palm)
        for link in sorted((l for l in hlinks if l.get("name") != p + "palm_link"), key=lambda l: num(l.get("name"))):
            robot.append(link)
            robot.append(by_child[link.get("name")])

        # --- contact links
        joints_by_name = {j.get("name")[len(p) :]: j for j in hjoints}
        for finger, (distal, tip) in USED_FINGERS.items():
            dj = joints_by_name[distal]
            axis = np.array([float(a) for a in dj.find("axis").get("xyz").split()])
            tj = by_child[p + tip]
            t_xyz, t_rpy = origin_of(tj.find("origin"))
            if np.any(np.abs(t_rpy) > 1e-12):
                raise RuntimeError(f"{tip}: tip joint is rotated; pad_contact assumes it is not")
            vis = [l for l in hlinks if l.get("name") == p + tip][0].find("visual")
            vo_xyz, vo_rpy = origin_of(vis.find("origin"))
            if np.any(np.abs(vo_xyz) > 1e-12) or np.any(np.abs(vo_rpy) > 1e-12):
                raise RuntimeError(f"{tip}: visual has an origin offset; pad_contact assumes none")
            mesh = resolve_package(vis.find("geometry/mesh").get("filename"), robots)
            pad = pad_contact(mesh, axis, t_xyz, at_end=finger in END_OF_TIP)
            info["pads"][(side, finger)] = pad
            name = f"{p}{finger}_contact"
            robot.append(ET.Comment(
                f" {finger} pad contact: sphere r={pad['radius']:.4f} m about the {tip} origin (fit to "
                f"{mesh.name}, max residual {pad['residual'] * 1e6:.1f} um); point on the {'end' if finger in END_OF_TIP else 'palm side'}, +z = outward normal "
            ))
            robot.append(frame_link(name))
            robot.append(fixed_joint(name + "_joint", p + tip, name, np.round(pad["point"], 6), rpy_of(pad["rot"])))

    ET.indent(robot, "  ")
    text = '<?xml version="1.0" encoding="utf-8"?>\n' + ET.tostring(robot, encoding="unicode") + "\n"
    return text, info


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--check", action="store_true", help="only compare with the committed file")
    ap.add_argument("--out", type=Path, default=OUT_FILE)
    ap.add_argument("--meshes", action="store_true", help="write the decomposed collision meshes again")
    args = ap.parse_args(argv)
    desc = yaml.safe_load(YAML_FILE.read_text())
    robots = robots_dir()
    if args.check:
        missing = [n for n in DECOMPOSED.values() if not (MESH_DIR / n).is_file()]
        if missing:
            print(f"{MESH_DIR}: missing {', '.join(missing)} (run urdf/build_adars.py)", file=sys.stderr)
            return 1
    text, info = build(robots, desc, decomposed_meshes(robots, rewrite=args.meshes and not args.check))
    for (side, finger), pad in info["pads"].items():
        print(f"{side:5s} {finger:6s} pad centre {np.round(pad['centre'], 5)} r {pad['radius']:.5f} "
              f"contact {np.round(pad['point'], 5)} normal {np.round(pad['normal'], 3)}", file=sys.stderr)
    if args.check:
        same = args.out.is_file() and args.out.read_text() == text
        print(f"{args.out}: {'up to date' if same else 'OUT OF DATE (run urdf/build_adars.py)'}", file=sys.stderr)
        return 0 if same else 1
    args.out.write_text(text)
    print(f"wrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
