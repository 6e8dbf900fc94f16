"""The robot description that the geometry stages read: v, robot direction, hand sizes.

Loaded from ``urdf/adars.yaml``; immutable.  The contact search never imports
the simulator: it sees only this.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
import yaml
from scipy.spatial.transform import Rotation

from ..errors import InputError
from ..paths import data_dir

URDF_DIR = data_dir("urdf")
DESCRIPTION_FILE = URDF_DIR / "adars.yaml"

SIDES = ("right", "left")
FINGERS = ("thumb", "index", "middle")


@dataclass(frozen=True)
class HandGeometry:
    """What Algorithm 2 needs to know about one hand (metres)."""

    d_min_m: float
    d_max_thumb_index_m: float
    d_max_thumb_middle_m: float
    d_max_index_middle_m: float
    area_max_m2: float
    finger_length_m: float
    d_min_index_middle_m: float = 0.0

    @property
    def d_min(self) -> np.ndarray:
        """(3,) lower limits for the pairs (thumb-index, thumb-middle, index-middle)."""
        return np.array([self.d_min_m, self.d_min_m, max(self.d_min_m, self.d_min_index_middle_m)])

    @property
    def d_max(self) -> np.ndarray:
        """(3,) limits for the pairs (thumb-index, thumb-middle, index-middle)."""
        return np.array([self.d_max_thumb_index_m, self.d_max_thumb_middle_m, self.d_max_index_middle_m])


@dataclass(frozen=True)
class ArmBase:
    position: np.ndarray  # (3,) m
    rotation: np.ndarray  # (3,3)


@dataclass(frozen=True)
class RobotDescription:
    name: str
    bases: dict[str, ArmBase]  # exactly "right" and "left"
    hand: HandGeometry
    object_position: np.ndarray  # (3,) default placement of the object's bbox centre

    @property
    def v(self) -> np.ndarray:
        """Unit vector along the line through the two arm bases, left -> right."""
        d = self.bases["right"].position - self.bases["left"].position
        return d / np.linalg.norm(d)

    @property
    def robot_point(self) -> np.ndarray:
        """Midpoint of the two arm bases: where 'the robot' is for the thumb/finger split."""
        return 0.5 * (self.bases["right"].position + self.bases["left"].position)


def _vec(d: dict, key: str, where: str, n: int = 3) -> np.ndarray:
    try:
        a = np.asarray(d[key], dtype=float)
    except KeyError:
        raise InputError(f"{where}: missing key '{key}'") from None
    except (TypeError, ValueError):
        raise InputError(f"{where}.{key}: expected {n} numbers") from None
    if a.shape != (n,) or not np.all(np.isfinite(a)):
        raise InputError(f"{where}.{key}: expected {n} finite numbers, got {d[key]!r}")
    return a


def load_description(path: Path | str = DESCRIPTION_FILE) -> RobotDescription:
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise InputError(f"{path}: robot description not found") from None
    except yaml.YAMLError as e:
        raise InputError(f"{path}: not valid YAML ({e})") from None
    try:
        bases = {}
        for side in SIDES:
            a = data["arms"][side]
            axis = _vec(a, "base_axis", f"{path}:arms.{side}")
            rot = Rotation.from_rotvec(axis / np.linalg.norm(axis) * float(a["base_angle"])).as_matrix()
            bases[side] = ArmBase(_vec(a, "base_position", f"{path}:arms.{side}"), rot)
        h = data["hand"]
        hand = HandGeometry(
            d_min_m=float(h["d_min_m"]),
            d_max_thumb_index_m=float(h["d_max_m"]["thumb_index"]),
            d_max_thumb_middle_m=float(h["d_max_m"]["thumb_middle"]),
            d_max_index_middle_m=float(h["d_max_m"]["index_middle"]),
            area_max_m2=float(h["area_max_m2"]),
            finger_length_m=float(h["finger_length_m"]),
            d_min_index_middle_m=float(h.get("d_min_index_middle_m", h["d_min_m"])),
        )
        pos = _vec(data["workspace"], "object_position", f"{path}:workspace")
    except (KeyError, TypeError) as e:
        raise InputError(f"{path}: missing or malformed key {e}") from None
    return RobotDescription(str(data.get("name", path.stem)), bases, hand, pos)


@lru_cache(maxsize=4)
def default_description() -> RobotDescription:
    return load_description(DESCRIPTION_FILE)


# ---------------------------------------------------------------------------------------------
# Optional blocks used by the robot model and the simulator (home:, fingertips:, support:)
def _read(path: Path) -> dict:
    try:
        data = yaml.safe_load(Path(path).read_text())
    except FileNotFoundError:
        raise InputError(f"{path}: robot description not found") from None
    except yaml.YAMLError as e:
        raise InputError(f"{path}: not valid YAML ({e})") from None
    if not isinstance(data, dict):
        raise InputError(f"{path}: expected a mapping at the top level")
    return data


def load_home(path: Path | str = DESCRIPTION_FILE) -> dict[str, dict[str, list[float]]] | None:
    """The ``home:`` block: ``{side: {"arm": 6 values, "thumb"/"index"/"middle"/"ring": 4 values}}``
    (radians), or None when the file has none."""
    path = Path(path)
    h = _read(path).get("home")
    if h is None:
        return None
    out: dict[str, dict[str, list[float]]] = {}
    try:
        for side in SIDES:
            out[side] = {}
            for group, values in h[side].items():
                a = np.asarray(values, dtype=float)
                if a.ndim != 1 or not np.all(np.isfinite(a)):
                    raise InputError(f"{path}: home.{side}.{group}: expected a list of finite numbers")
                out[side][str(group)] = a.tolist()
    except (KeyError, TypeError, AttributeError, ValueError) as e:
        raise InputError(f"{path}: home: missing or malformed key {e}") from None
    return out


@dataclass(frozen=True)
class FingertipSpec:
    """The ``fingertips:`` block: the spherical pad of the Allegro tips and where the contact
    frames sit on it (tip-link frame, metres)."""

    pad_radius_m: float
    contact_offset_m: np.ndarray  # (3,) contact point in the tip link frame (index, middle)
    contact_normal: np.ndarray  # (3,) outward pad normal there (contact frame +z), tip link frame
    thumb_contact_offset_m: np.ndarray  # (3,) the thumb's: the end of its dome
    thumb_contact_normal: np.ndarray

    def offset(self, finger: str) -> np.ndarray:
        return self.thumb_contact_offset_m if finger == "thumb" else self.contact_offset_m

    def normal(self, finger: str) -> np.ndarray:
        return self.thumb_contact_normal if finger == "thumb" else self.contact_normal


@lru_cache(maxsize=4)
def load_fingertips(path: Path | str = DESCRIPTION_FILE) -> FingertipSpec:
    path = Path(path)
    try:
        f = _read(path)["fingertips"]
        return FingertipSpec(
            float(f["pad_radius_m"]),
            _vec(f, "contact_offset_m", f"{path}:fingertips"),
            _vec(f, "contact_normal", f"{path}:fingertips"),
            _vec(f, "thumb_contact_offset_m", f"{path}:fingertips"),
            _vec(f, "thumb_contact_normal", f"{path}:fingertips"),
        )
    except (KeyError, TypeError) as e:
        raise InputError(f"{path}: fingertips: missing or malformed key {e}") from None


@dataclass(frozen=True)
class SupportSpec:
    """The ``support:`` block: a table-top box under the object (world frame, metres).

    ``size_m``: (3,) box extents; ``xy_m``: (2,) centre of the top face; ``gap_m``: the top face is
    this far below the object's lowest point; ``top_z_m``: top face height when there is no object.
    """

    size_m: np.ndarray
    xy_m: np.ndarray
    gap_m: float
    top_z_m: float


def load_support(path: Path | str = DESCRIPTION_FILE) -> SupportSpec:
    path = Path(path)
    try:
        s = _read(path)["support"]
        size = _vec(s, "size_m", f"{path}:support")
        if np.any(size <= 0):
            raise InputError(f"{path}: support.size_m: expected positive extents, got {s['size_m']!r}")
        return SupportSpec(size, _vec(s, "xy_m", f"{path}:support", n=2), float(s["gap_m"]), float(s["top_z_m"]))
    except (KeyError, TypeError) as e:
        raise InputError(f"{path}: support: missing or malformed key {e}") from None
