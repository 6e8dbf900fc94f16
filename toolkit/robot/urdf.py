"""The ADARS URDF (``urdf/adars.urdf``): where it is, a simulator-loadable copy, its joint layout.

The committed file keeps ``package://example-robot-data/...`` mesh paths so it is portable;
PyBullet cannot resolve ``package://``, so :func:`resolved_urdf` writes a cached copy with the
installed example-robot-data folder substituted (yourdfpy and pinocchio load that copy too).

:class:`RobotModel` is the immutable joint layout everything else indexes by: ``joint_names`` (every
movable joint in URDF order), limits, which joints belong to which arm and finger, the fingertip
contact links and the home configuration from ``adars.yaml``.  Nothing here imports the simulator.
"""

from __future__ import annotations

import glob
import hashlib
import importlib.util
import os
import re
import site
import sysconfig
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from functools import cached_property, lru_cache
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..paths import record_path
from .description import DESCRIPTION_FILE, SIDES, URDF_DIR, load_home

ROBOT_URDF = URDF_DIR / "adars.urdf"
PACKAGE_PREFIX = "package://example-robot-data/"
ALL_FINGERS = ("thumb", "index", "middle", "ring")
USED_FINGERS = ("thumb", "index", "middle")
# Allegro joint numbers per finger (same names in the right and left vendor files)
FINGER_JOINT_NUMBERS = {"index": (0, 1, 2, 3), "middle": (4, 5, 6, 7), "ring": (8, 9, 10, 11), "thumb": (12, 13, 14, 15)}
UR5_JOINTS = ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint", "wrist_3_joint")
MOVABLE_TYPES = ("revolute", "continuous", "prismatic")


def urdf_relative_path() -> str:
    """The robot URDF relative to the repository root in a checkout, absolute for an installed
    package (for records)."""
    return record_path(ROBOT_URDF)


def example_robot_data_dir() -> Path:
    """The installed ``example-robot-data`` share folder (the one ``package://example-robot-data/``
    stands for: it holds ``robots/``).  Found through the Python module when there is one, else by
    globbing the site-packages folders for the cmeel prefix."""
    cands: list[Path] = []
    try:
        spec = importlib.util.find_spec("example_robot_data")
    except (ImportError, ValueError):
        spec = None
    if spec is not None and spec.origin:
        here = Path(spec.origin).resolve().parent
        cands += [here, here.parent]
    roots = {sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"], *site.getsitepackages()}
    for root in sorted(roots):
        cands += [Path(p) for p in glob.glob(os.path.join(root, "cmeel.prefix", "share", "example-robot-data"))]
    for c in cands:
        for sub in (c, c / "share" / "example-robot-data"):
            if (sub / "robots" / "ur_description").is_dir():
                return sub.resolve()
    raise InputError("example-robot-data is not installed (no cmeel.prefix/share/example-robot-data in site-packages)")


def _cache_dir() -> Path:
    """The toolkit's cache folder for URDFs (:mod:`toolkit.diskcache`), else one in the temp dir:
    PyBullet and pinocchio need the resolved file, so it must be written somewhere."""
    from ..diskcache import cache_dir

    d = cache_dir("urdf")
    try:
        d.mkdir(parents=True, exist_ok=True)
        if os.access(d, os.W_OK):
            return d
    except OSError:
        pass
    d = Path(tempfile.gettempdir()) / f"bimanual-grasp-toolkit-{os.getuid() if hasattr(os, 'getuid') else 'u'}" / "urdf"
    d.mkdir(parents=True, exist_ok=True)
    return d


@lru_cache(maxsize=8)
def _resolved(path: Path, mtime_ns: int, size: int) -> Path:
    text = path.read_text()
    erd = example_robot_data_dir()
    prefix = erd.as_posix().rstrip("/") + "/"
    out = text.replace(PACKAGE_PREFIX, prefix)
    # meshes named relative to the URDF (urdf/meshes/...): absolute, as the copy lives elsewhere
    base = path.parent.as_posix().rstrip("/") + "/"
    out = re.sub(r'filename="(?![A-Za-z][A-Za-z0-9+.-]*://)(?!/)([^"]+)"', lambda m: f'filename="{base}{m.group(1)}"', out)
    # every mesh must exist: a broken install or a typo fails here, naming the path
    for el in ET.fromstring(out).iter("mesh"):
        fn = el.get("filename", "")
        if fn.startswith("package://"):
            raise InputError(f"{path}: mesh path {fn} uses a package other than example-robot-data")
        if not Path(fn).is_file():
            raise InputError(f"{path}: mesh file {fn} does not exist")
    key = hashlib.sha256((text + "\0" + prefix).encode()).hexdigest()[:16]
    dest = _cache_dir() / f"{path.stem}-{key}.urdf"
    if not dest.is_file() or dest.read_text() != out:
        tmp = dest.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(out)
        os.replace(tmp, dest)
    return dest


def resolved_urdf(path: Path | str = ROBOT_URDF) -> Path:
    """A cached copy of ``path`` with ``package://example-robot-data/`` replaced by the installed
    folder and mesh paths relative to ``path`` made absolute, loadable by PyBullet, yourdfpy
    and pinocchio from any install.

    Cached in the user cache dir (else the temp dir), keyed by the file's content hash and the
    example-robot-data location.  Raises :class:`InputError` naming the path when the URDF is
    missing or is not XML, or when a mesh it names does not exist.
    """
    path = Path(path).resolve()
    try:
        st = path.stat()
    except FileNotFoundError:
        raise InputError(f"{path}: robot URDF not found (build it with urdf/build_adars.py)") from None
    try:
        out = _resolved(path, st.st_mtime_ns, st.st_size)
        if not out.is_file():  # the cache folder was cleaned while we ran
            _resolved.cache_clear()
            out = _resolved(path, st.st_mtime_ns, st.st_size)
        return out
    except ET.ParseError as e:
        raise InputError(f"{path}: not a valid URDF ({e})") from None


@dataclass(frozen=True)
class RobotModel:
    """Joint layout of the dual-arm robot (immutable).

    ``joint_names``: every movable joint in URDF order; ``lower``/``upper``: (n,) limits (rad);
    ``arm_joints[side]``: the 6 UR5 joints; ``finger_joints[side][finger]``: 4 Allegro joints for
    thumb/index/middle/ring (base to tip); ``contact_links[side][finger]``: fingertip contact frames
    (thumb/index/middle; origin on the pad, +z = outward pad normal); ``tip_links``,
    ``palm_links``; ``touch_links[side]``: the links of the three used fingers allowed to touch the
    object (distal phalanges, tips, contact frames); ``home``: (n,) rad over ``joint_names``.
    """

    urdf: Path
    joint_names: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray
    arm_joints: dict[str, tuple[str, ...]]
    finger_joints: dict[str, dict[str, tuple[str, ...]]]
    contact_links: dict[str, dict[str, str]]
    tip_links: dict[str, dict[str, str]]
    palm_links: dict[str, str]
    touch_links: dict[str, frozenset[str]]
    link_names: tuple[str, ...]
    home: np.ndarray

    @property
    def n(self) -> int:
        return len(self.joint_names)

    def index(self, joint: str) -> int:
        try:
            return self._index[joint]
        except KeyError:
            raise InputError(f"unknown joint {joint!r}") from None

    def indices(self, joints) -> np.ndarray:
        return np.array([self.index(j) for j in joints], dtype=int)

    def side_joints(self, side: str) -> tuple[str, ...]:
        """Every movable joint of one arm and its hand (arm first, then fingers thumb..ring)."""
        return self.arm_joints[side] + sum((self.finger_joints[side][f] for f in ALL_FINGERS), ())

    def within_limits(self, q: np.ndarray, tol: float = 1e-9) -> bool:
        q = np.asarray(q, dtype=float)
        return bool(q.shape == (self.n,) and np.all(q >= self.lower - tol) and np.all(q <= self.upper + tol))

    @cached_property
    def _index(self) -> dict[str, int]:
        return {j: i for i, j in enumerate(self.joint_names)}


def _parse(path: Path) -> tuple[list[tuple[str, float, float]], list[str]]:
    try:
        root = ET.parse(path).getroot()
    except FileNotFoundError:
        raise InputError(f"{path}: robot URDF not found") from None
    except ET.ParseError as e:
        raise InputError(f"{path}: not a valid URDF ({e})") from None
    joints = []
    for j in root.findall("joint"):
        if j.get("type") in MOVABLE_TYPES:
            lim = j.find("limit")
            lo = float(lim.get("lower", "-inf")) if lim is not None else -np.inf
            hi = float(lim.get("upper", "inf")) if lim is not None else np.inf
            joints.append((j.get("name"), lo, hi))
    links = [l.get("name") for l in root.findall("link")]
    return joints, links


def build_robot_model(path: Path | str = ROBOT_URDF, description: Path | str = DESCRIPTION_FILE) -> RobotModel:
    path = Path(path)
    joints, links = _parse(path)
    names = tuple(j[0] for j in joints)
    lower = np.array([j[1] for j in joints])
    upper = np.array([j[2] for j in joints])
    known = set(names)
    arm, fing, contact, tips, palms, touch = {}, {}, {}, {}, {}, {}
    tip_num = {"index": 3, "middle": 7, "ring": 11, "thumb": 15}
    for side in SIDES:
        p = side + "_"
        arm[side] = tuple(p + j for j in UR5_JOINTS)
        fing[side] = {f: tuple(f"{p}joint_{k}.0" for k in FINGER_JOINT_NUMBERS[f]) for f in ALL_FINGERS}
        contact[side] = {f: f"{p}{f}_contact" for f in USED_FINGERS}
        tips[side] = {f: f"{p}link_{tip_num[f]}.0_tip" for f in ALL_FINGERS}
        palms[side] = p + "palm_link"
        touch[side] = frozenset(
            [f"{p}link_{tip_num[f]}.0" for f in USED_FINGERS] + [tips[side][f] for f in USED_FINGERS]
            + list(contact[side].values())
        )
        missing = [j for j in arm[side] + sum(fing[side].values(), ()) if j not in known]
        missing += [l for l in list(contact[side].values()) + list(tips[side].values()) + [palms[side]] if l not in links]
        if missing:
            raise InputError(f"{path}: not the ADARS layout, missing {missing[:4]}")
    home = np.zeros(len(names))
    spec = load_home(description)
    if spec is not None:
        idx = {j: i for i, j in enumerate(names)}
        for side in SIDES:
            for group, values in spec[side].items():
                js = arm[side] if group == "arm" else fing[side].get(group)
                if js is None or len(values) != len(js):
                    raise InputError(f"{description}: home.{side}.{group}: expected one of arm/{'/'.join(ALL_FINGERS)} "
                                     f"with {6 if group == 'arm' else 4} values")
                home[[idx[j] for j in js]] = values
        bad = [n for n, h, lo, hi in zip(names, home, lower, upper) if not lo - 1e-9 <= h <= hi + 1e-9]
        if bad:
            raise InputError(f"{description}: home outside the joint limits for {bad}")
    else:
        home = np.clip(home, lower, upper)
    for a in (lower, upper, home):
        a.setflags(write=False)
    return RobotModel(path.resolve(), names, lower, upper, arm, fing, contact, tips, palms, touch, tuple(links), home)


@lru_cache(maxsize=2)
def load_robot_model() -> RobotModel:
    """The ADARS :class:`RobotModel` from the committed URDF and adars.yaml (cached)."""
    return build_robot_model(ROBOT_URDF, DESCRIPTION_FILE)
