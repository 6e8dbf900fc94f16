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

REPO_ROOT = Path(__file__).resolve().parents[2]
URDF_DIR = REPO_ROOT / "urdf"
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
        )
        pos = _vec(data["workspace"], "object_position", f"{path}:workspace")
    except (KeyError, TypeError) as e:
        raise InputError(f"{path}: missing or malformed key {e}") from None
    return RobotDescription(str(data.get("name", path.stem)), bases, hand, pos)


@lru_cache(maxsize=4)
def default_description() -> RobotDescription:
    return load_description(DESCRIPTION_FILE)
