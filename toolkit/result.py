"""The result of one grasp query and its JSON form (schema ``toolkit.grasp/1``, shared/INTERFACE.md)."""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from .catalog import DEFAULT_FRICTION, DEFAULT_MASS_KG
from .contacts.types import Grasp
from .objects import LoadedObject
from .robot.description import FINGERS, SIDES

SCHEMA = "toolkit.grasp/1"


@dataclass
class Timings:
    """Milliseconds per stage; a stage that was not run stays 0."""

    cloud: float = 0.0
    normals: float = 0.0
    approach: float = 0.0
    slicing: float = 0.0
    triplets: float = 0.0
    grasp_search: float = 0.0
    ik: float = 0.0
    planning: float = 0.0
    execution: float = 0.0
    total: float = 0.0

    def as_dict(self) -> dict[str, float]:
        return {f.name: round(float(getattr(self, f.name)), 3) for f in fields(self)}


def axis_name(v) -> str:
    """'+x' ... '-z' of a unit axis vector (``grasp.holding.worst_direction``)."""
    i = max(range(3), key=lambda k: abs(v[k]))
    return ("+" if v[i] > 0 else "-") + "xyz"[i]


def _l(a) -> list[float]:
    return [float(x) for x in np.asarray(a, dtype=float).ravel()]


@dataclass(frozen=True)
class SearchTrace:
    """What the search looked at for the reported axis (for pictures; not in the JSON)."""

    cloud: object  # toolkit.cloud.Cloud
    axis: np.ndarray  # (3,) approach axis a
    origin: np.ndarray  # (3,) barycenter O
    robot_direction: np.ndarray  # (3,) unit, towards the robot, orthogonal to a
    slices: dict  # "right"/"left" -> contacts.types.SliceSet
    #: "right"/"left" -> the triplets sampled per level (toolkit.stages.contacts.LazyTriplets)
    triplets: dict = field(default_factory=dict)


@dataclass
class GraspResult:
    object_name: str
    object_source: str
    scale: float
    pose: np.ndarray
    seed: int
    stages: tuple[str, ...]
    mass_kg: float = DEFAULT_MASS_KG
    friction: float = DEFAULT_FRICTION
    model: str = "mesh"  # the collision and physics model: "mesh", the reconstruction's name, or "none" 
    n_points: int = 0
    success: bool = False
    failed_stage: str | None = None
    approach_axis: np.ndarray | None = None
    grasp: Grasp | None = None
    ik: dict[str, Any] | None = None
    plan: dict[str, Any] | None = None
    execution: dict[str, Any] | None = None
    timings: Timings = field(default_factory=Timings)
    counts: dict[str, int] = field(default_factory=dict)
    trace: SearchTrace | None = None
    frames: list = field(default_factory=list, repr=False)  # RGB frames of the execution (record=True)
    frame_times: list = field(default_factory=list, repr=False)  # their simulated times (s)
    notes: dict[str, str] = field(default_factory=dict)  # per stage, why it ended as it did (not in the JSON)
    #: the least finger-joint torque (N m) with which the executed grasp carries the object's
    #: weight (toolkit.robot.grip.holding_torque; not in the JSON), None when not executed
    holding_torque_nm: float | None = None
    #: grasp.holding of the JSON: the holding margin at the IK solution reported
    #: (toolkit.robot.grip.HoldingMargin.to_json), None without one
    holding: dict[str, Any] | None = None
    #: simulated seconds per wall-clock second of the execution, rendering excluded (not in
    #: the JSON), None when not executed
    realtime_factor: float | None = None
    #: per point of the searched cloud, True where it came from shape completion (None: nothing
    #: was completed); the JSON's ``contacts[].completed``
    completed: Any = field(default=None, repr=False)
    #: a cloud's collision and physics model (trimesh.Trimesh, world frame; not in the JSON), None
    #: for a mesh object or a cloud with stage contacts only
    model_mesh: Any = field(default=None, repr=False)
    #: the execution as physics measured it (toolkit.robot.physics.Replay; not in the JSON),
    #: None when not executed
    replay: Any = field(default=None, repr=False)

    def __repr__(self) -> str:
        """One line a user can read: what was asked, how far it got and the figures that say so
        (the whole record is :meth:`to_json`)."""
        parts = [f"{self.object_name!r}", f"seed={self.seed}", f"stages={'+'.join(self.stages)}",
                 "success" if self.success else f"failed_stage={self.failed_stage}"]
        if self.grasp is not None:
            parts.append(f"quality={self.grasp.quality.value:.4f}")
        if self.holding is not None:
            parts.append(f"holding_margin={self.holding['margin']:.2f}")
        if self.ik is not None:
            parts.append(f"ik={'solved' if self.ik['success'] else 'not solved'} ({self.ik['max_error_m'] * 1e3:.1f} mm)")
        if self.plan is not None:
            parts.append(f"path={'found' if self.plan['success'] else 'none'}")
        if self.execution is not None:
            parts.append(f"held={self.execution['held']}")
        parts.append(f"{self.timings.total:.0f} ms")
        return f"GraspResult({', '.join(parts)})"

    @classmethod
    def start(cls, obj: LoadedObject, seed: int, stages: tuple[str, ...]) -> "GraspResult":
        return cls(obj.name, obj.source, obj.scale, obj.pose, int(seed), tuple(stages), float(obj.mass_kg),
                   float(obj.friction), "mesh" if obj.mesh is not None else "none")

    def contacts(self) -> list[dict[str, Any]]:
        if self.grasp is None:
            return []
        out = []
        for k, (side, finger) in enumerate((s, f) for s in SIDES for f in FINGERS):
            c = {"hand": side, "finger": finger, "point": _l(self.grasp.points[k]), "normal": _l(self.grasp.normals[k])}
            if self.completed is not None:
                c["completed"] = bool(self.completed[int(self.grasp.cloud_indices[k])])
            out.append(c)
        return out

    def to_json(self) -> dict[str, Any]:
        g = None
        if self.grasp is not None:
            q = self.grasp.quality
            g = {
                "type": "precision",
                "contacts": self.contacts(),
                "holding": self.holding,
                "quality": {
                    "metric": q.metric,
                    "value": float(q.value),
                    "force_closure": bool(q.force_closure),
                    "mu": float(q.mu),
                    "cone_edges": int(q.cone_edges),
                    "torque_scale_m": float(q.torque_scale_m),
                    "torque_origin": _l(q.torque_origin),
                    "threshold": float(q.threshold),
                },
            }
        return {
            "schema": SCHEMA,
            "object": {
                "name": self.object_name,
                "source": self.object_source,
                "n_points": int(self.n_points),
                "scale": float(self.scale),
                "mass_kg": float(self.mass_kg),
                "friction": float(self.friction),
                "model": self.model,
                "pose": {
                    "position": _l(self.pose[:3, 3]),
                    "quaternion_xyzw": _l(_quat(self.pose[:3, :3])),
                },
            },
            "seed": int(self.seed),
            "stages": list(self.stages),
            "success": bool(self.success),
            "failed_stage": self.failed_stage,
            "approach_axis": None if self.approach_axis is None else _l(self.approach_axis),
            "grasp": g,
            "ik": self.ik if "ik" in self.stages else None,
            "plan": self.plan if "plan" in self.stages else None,
            "execution": self.execution if "execute" in self.stages else None,
            "timings_ms": self.timings.as_dict(),
            "counts": {k: int(v) for k, v in self.counts.items()},
        }


def _quat(R: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(R).as_quat()
