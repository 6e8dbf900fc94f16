"""Small immutable values passed between the contact-search stages.

Every array is world frame, metres.  Triplet index columns are always
(thumb, index, middle) and index into the cloud that was searched.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..cloud import Cloud
from ..robot.description import HandGeometry, RobotDescription


@dataclass(frozen=True)
class SearchContext:
    """What the geometry strategies may know about the robot."""

    v: np.ndarray  # (3,) unit, left arm base -> right arm base
    robot_point: np.ndarray  # (3,) midpoint of the arm bases
    hand: HandGeometry

    @classmethod
    def from_description(cls, d: RobotDescription) -> "SearchContext":
        return cls(v=d.v, robot_point=d.robot_point, hand=d.hand)

    def robot_direction(self, origin: np.ndarray, axis: np.ndarray) -> np.ndarray:
        """Unit vector from ``origin`` towards the robot, orthogonal to ``axis``.

        Thumb points have normals against it, finger points along it (Fig. 4)."""
        r = self.robot_point - origin
        r = r - (r @ axis) * axis
        nr = np.linalg.norm(r)
        if nr < 1e-9:  # robot straight along the axis: any orthogonal direction
            r = np.cross(axis, [0.0, 0.0, 1.0])
            if np.linalg.norm(r) < 1e-9:
                r = np.cross(axis, [0.0, 1.0, 0.0])
            nr = np.linalg.norm(r)
        return r / nr


@dataclass(frozen=True)
class Approach:
    """Candidate approach axes in the order they are tried (Algorithm 1 lines 5-6, 14)."""

    axes: np.ndarray  # (k, 3) unit, each oriented so that axis . v >= 0 (+axis end = right hand)
    origin: np.ndarray  # (3,) barycenter O
    spread_m: np.ndarray  # (k,) standard deviation of the cloud along each axis


@dataclass(frozen=True)
class Slice:
    level: int  # 0 = at the object's extreme
    offset_m: float  # distance of the plane from the extreme, towards O
    indices: np.ndarray  # (m,) int64, points of the cloud within the slice


@dataclass(frozen=True)
class SliceSet:
    side: str  # "right" (the +axis extreme) or "left"
    axis: np.ndarray  # (3,) the approach axis a
    slices: tuple[Slice, ...]

    @property
    def n_points(self) -> int:
        return int(sum(len(s.indices) for s in self.slices))


@dataclass(frozen=True)
class Triplets:
    """Candidate contact triplets of one hand at one slice level."""

    side: str
    level: int
    idx: np.ndarray  # (m, 3) int64 cloud indices, columns (thumb, index, middle)
    score: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (m,) sampler's own order key

    def __len__(self) -> int:
        return int(self.idx.shape[0])


@dataclass(frozen=True)
class Quality:
    """Grasp quality as reported (see shared/INTERFACE.md, grasp.quality)."""

    metric: str
    value: float
    force_closure: bool
    mu: float
    cone_edges: int
    torque_scale_m: float
    torque_origin: np.ndarray
    threshold: float

    @property
    def accepted(self) -> bool:
        return self.force_closure and self.value >= self.threshold


@dataclass(frozen=True)
class Grasp:
    """Six contacts: right (thumb, index, middle), then left (thumb, index, middle)."""

    points: np.ndarray  # (6, 3)
    normals: np.ndarray  # (6, 3) outward unit
    cloud_indices: np.ndarray  # (6,)
    levels: tuple[int, int]  # slice level of the right and left triplet
    quality: Quality
    axis: np.ndarray  # approach axis used


def empty_triplets(side: str, level: int) -> Triplets:
    return Triplets(side, level, np.zeros((0, 3), dtype=np.int64), np.zeros(0))


__all__ = [
    "Approach",
    "Cloud",
    "Grasp",
    "Quality",
    "SearchContext",
    "Slice",
    "SliceSet",
    "Triplets",
    "empty_triplets",
]
