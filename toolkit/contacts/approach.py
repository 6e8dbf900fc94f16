"""Approach-axis strategies (paper Section V-A).

Each returns an :class:`Approach`: the axes to try, in order, each oriented with
``a . v >= 0`` so that the +a extreme is the right hand's.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import Field

from .families import APPROACH
from ..registry import Strategy, StrategyConfig
from .types import Approach, Cloud, SearchContext


def principal_axes(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """PCA of the cloud: (barycenter (3,), axes (3,3) rows by decreasing variance, std (3,))."""
    o = points.mean(axis=0)
    c = np.cov((points - o).T)
    w, vec = np.linalg.eigh(c)  # ascending
    order = np.argsort(w)[::-1]
    return o, vec[:, order].T.copy(), np.sqrt(np.clip(w[order], 0, None))


def _orient(axes: np.ndarray, v: np.ndarray) -> np.ndarray:
    s = np.sign(axes @ v)
    s[s == 0] = 1.0
    return axes * s[:, None]


@APPROACH.register("closest_to_v")
class ClosestToV(Strategy):
    """The paper's rule: PCA inertia axes, smallest angle to v first, the others next."""

    class Config(StrategyConfig):
        name: Literal["closest_to_v"] = "closest_to_v"

    def compute(self, cloud: Cloud, ctx: SearchContext) -> Approach:
        o, axes, std = principal_axes(cloud.points)
        order = np.argsort(-np.abs(axes @ ctx.v), kind="stable")
        return Approach(_orient(axes[order], ctx.v), o, std[order])


@APPROACH.register("longest_axis")
class LongestAxis(Strategy):
    """PCA major axis first (largest variance), then the others by decreasing variance.

    Grasps a long object across its length, whatever its orientation to the robot."""

    class Config(StrategyConfig):
        name: Literal["longest_axis"] = "longest_axis"

    def compute(self, cloud: Cloud, ctx: SearchContext) -> Approach:
        o, axes, std = principal_axes(cloud.points)
        return Approach(_orient(axes, ctx.v), o, std)


@APPROACH.register("bbox_closest_to_v")
class BBoxClosestToV(Strategy):
    """Axes of the minimum-volume oriented bounding box (open3d), smallest angle to v first.

    More stable than PCA on boxy objects, where two inertia axes nearly tie.  open3d's exact
    box costs O(n^2), too slow for a whole cloud, so it is fitted to an evenly strided subsample
    of ``max_points`` points (by index, so the answer rotates with the cloud)."""

    class Config(StrategyConfig):
        name: Literal["bbox_closest_to_v"] = "bbox_closest_to_v"
        max_points: int = Field(500, ge=10, le=20000, description="points the box is fitted to")

    def compute(self, cloud: Cloud, ctx: SearchContext) -> Approach:
        from ..cloud import open3d

        o3d = open3d()
        stride = max(1, int(np.ceil(len(cloud) / self.config.max_points)))
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cloud.points[::stride]))
        try:
            obb = pc.get_minimal_oriented_bounding_box(robust=True)
            axes = np.asarray(obb.R).T.copy()
        except RuntimeError:
            _, axes, _ = principal_axes(cloud.points)
        o = cloud.points.mean(axis=0)
        std = ((cloud.points - o) @ axes.T).std(axis=0)
        order = np.argsort(-np.abs(axes @ ctx.v), kind="stable")
        return Approach(_orient(axes[order], ctx.v), o, std[order])


@APPROACH.register("fixed_v")
class FixedV(Strategy):
    """Approach along v itself (the line through the arm bases), ignoring the object's shape;
    then the horizontal direction orthogonal to it, then the vertical (the default: with the
    object on a table, a horizontal axis puts both hands at its sides, clear of the table)."""

    class Config(StrategyConfig):
        name: Literal["fixed_v"] = "fixed_v"

    def compute(self, cloud: Cloud, ctx: SearchContext) -> Approach:
        v = ctx.v
        up = np.array([0.0, 0.0, 1.0])
        up = up - (up @ v) * v
        if np.linalg.norm(up) < 1e-9:
            up = np.array([0.0, 1.0, 0.0]) - v[1] * v
        up /= np.linalg.norm(up)
        axes = np.stack([v, np.cross(up, v), up])
        o = cloud.points.mean(axis=0)
        std = ((cloud.points - o) @ axes.T).std(axis=0)
        return Approach(_orient(axes, v), o, std)
