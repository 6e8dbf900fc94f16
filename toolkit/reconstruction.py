"""Collision and physics models of a point cloud (the ``reconstruction`` family).

A cloud file has no mesh, and the robot stages need one: IK and planning check the robot's
links against it, and physics decomposes it into convex parts.  A reconstruction strategy
turns the cloud (world frame, the full cloud before the support points are dropped) into a
closed triangle mesh; the JSON's ``object.model`` names it.

Members:

* ``hull`` (the default): the convex hull of the points, grown by ``inflate_m``.  It contains
  every observed point and everything between them, so the robot never plans through space
  the cloud may occupy; on
  a concave object it also fills the hollows (contacts inside a hollow are then unreachable
  without touching the hull: conservative).  qhull, a few ms for 20k points.
* ``poisson``: open3d's screened Poisson surface from the points and their normals: follows
  concavities, smooth and closed over small gaps (about 1 s for 20k points; on a 1.5 mm noisy
  cloud of the rugby ball, 90% of its vertices within 0.7 mm of the true surface).  An alpha
  shape was tried and left out: on the same cloud it came out double-walled, twice the
  object's volume.

Bad clouds (too few points, all on a line or a plane: :func:`toolkit.cloud.check_points`)
raise :class:`~toolkit.errors.CloudError` naming the object; a surface with no volume
:class:`InputError`.
"""

from __future__ import annotations

from typing import Literal, Protocol, runtime_checkable

import numpy as np
from pydantic import Field

from .cloud import check_points
from .errors import InputError
from .registry import Registry, Strategy, StrategyConfig


@runtime_checkable
class ReconstructionStrategy(Protocol):
    def build(self, points: np.ndarray, normals: np.ndarray | None, source: str):
        """A closed ``trimesh.Trimesh`` (world frame) around ``points`` (n, 3) with outward unit
        ``normals`` (n, 3) or None; ``source`` names the object in error messages."""


RECONSTRUCTION = Registry("reconstruction", "collision and physics model of a point cloud (robot stages on clouds)",
                          ReconstructionStrategy)


@RECONSTRUCTION.register("hull")
class ConvexHull(Strategy):
    """The convex hull of the cloud: closed, conservative, a few ms."""

    class Config(StrategyConfig):
        name: Literal["hull"] = "hull"
        inflate_m: float = Field(
            0.0, ge=0, le=0.05, description="the hull is grown outwards by this (a sensor's noise, and a surface seen "
            "at grazing angles, lie up to a few mm outside the points' hull); the fingertips must then reach into it")

    def build(self, points, normals, source):
        import trimesh

        pts = check_points(points, source)
        hull = trimesh.convex.convex_hull(pts)
        if self.config.inflate_m > 0:
            hull = trimesh.convex.convex_hull(hull.vertices + self.config.inflate_m * hull.vertex_normals)
        return hull


@RECONSTRUCTION.register("poisson")
class Poisson(Strategy):
    """open3d's screened Poisson surface, the least-supported vertices trimmed."""

    class Config(StrategyConfig):
        name: Literal["poisson"] = "poisson"
        depth: int = Field(6, ge=4, le=10, description="octree depth (resolution about extent / 2**depth)")
        trim_quantile: float = Field(
            0.0, ge=0, lt=0.5, description="vertices of the lowest support density removed (opens the surface where "
            "the cloud is sparse; 0: closed)")

    def build(self, points, normals, source):
        o3d = _open3d()
        pts = check_points(points, source)
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
        if normals is not None:
            pcd.normals = o3d.utility.Vector3dVector(np.asarray(normals, dtype=float))
        else:
            pcd.estimate_normals()
            pcd.orient_normals_towards_camera_location(pts.mean(axis=0))
            pcd.normals = o3d.utility.Vector3dVector(-np.asarray(pcd.normals))  # outward, away from the centre
        m, dens = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(pcd, depth=self.config.depth)
        dens = np.asarray(dens)
        if self.config.trim_quantile > 0 and len(dens):
            m.remove_vertices_by_mask(dens < np.quantile(dens, self.config.trim_quantile))
        return _to_trimesh(m, source, "Poisson surface")


def _open3d():
    from .cloud import open3d

    return open3d()


def _to_trimesh(m, source: str, what: str):
    import trimesh

    v, f = np.asarray(m.vertices), np.asarray(m.triangles)
    if len(f) < 4:
        raise InputError(f"{source}: the {what} of the cloud has no volume (too sparse or too flat)")
    mesh = trimesh.Trimesh(v, f, process=True)
    mesh.fix_normals()
    return mesh


__all__ = ["RECONSTRUCTION", "ReconstructionStrategy"]
