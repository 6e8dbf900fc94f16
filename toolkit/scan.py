"""Synthetic single-view depth-camera scan of a mesh (a stand-in for a Kinect capture).

The paper works on point clouds "obtained either by a 3D vision system like the Kinect
sensor of Microsoft or from a CAD model", complete or incomplete.  This module produces the
incomplete kind: what one depth camera sees of an object from one viewpoint, with a
Kinect-like noise model.

Pipeline of :func:`synthetic_scan`
----------------------------------
1. Render the mesh with PyBullet's CPU rasteriser (``ER_TINY_RENDERER``) in a private
   ``DIRECT`` client (disconnected at the end, even on error).  The segmentation mask keeps
   only object pixels.
2. Linearise the OpenGL depth buffer, ``z = far*near / (far - (far-near)*d)`` (z is the
   eye-space depth along the optical axis), and back-project each object pixel through the
   intrinsics and the inverse view matrix into the world frame.

   Pixel convention (measured, not assumed): TinyRenderer samples pixel ``(row, col)`` of the
   returned image at normalised device coordinates ``x = 2*col/W - 1`` and
   ``y = 1 - 2*(row+1)/H`` (integer sample positions in OpenGL's bottom-up frame, then the
   image is flipped so row 0 is the top).  With that convention the back-projected points of
   a noiseless render lie within 1e-6 m of the mesh; with the "pixel centre" convention
   (``col+0.5``) they are off by up to ~3 mm at 1 m.
3. Noise (only if ``noise=True``), in this order, every random draw from ``rng``:

   * grazing-angle dropout: one ray per object pixel is cast against the mesh (trimesh,
     Embree when available) to find the hit face; the return is dropped where the angle
     between the view ray and the face normal exceeds ``grazing_dropout_deg``;
   * random dropout with probability ``dropout_prob``;
   * axial noise: the depth ``z`` gets Gaussian noise of standard deviation
     ``sigma_z(z) = a + b*(z - c)**2`` (metres), which moves the point along its own view
     ray.  ``(a, b, c) = (0.0012, 0.0019, 0.4)`` is the axial model of
     C. V. Nguyen, S. Izadi, D. Lovell, "Modeling Kinect Sensor Noise for Improved 3D
     Reconstruction and Tracking", 3DIMPVT 2012 (fitted for 0.4 m < z < 3 m and surface
     angles below ~60 deg); it gives ~1.5 mm at 0.8 m, ~2.0 mm at 1 m, ~3.9 mm at 2 m;
   * lateral noise: the pixel's sample position is jittered by isotropic Gaussian noise of
     ``lateral_noise_px`` pixels (at the configured resolution) before back-projection, so
     the metric lateral sigma is ``lateral_noise_px * z / f_px`` (~2.3 mm at 1 m for the
     default 320x240, 58 deg camera).  Nguyen et al. report ~0.8 px at 640x480 for the
     Kinect v1, i.e. ~0.4 px at 320x240; 0.5 px is a round figure of that order;
   * quantisation of ``z`` to multiples of ``depth_quantization_m`` (if > 0).

   With ``noise=False`` the result is an ideal pinhole depth camera: no noise and no
   dropout of any kind, and ``rng`` is not used.

The grazing test uses Embree (``embreex``) through trimesh when it is installed; without it a
depth-gradient estimate is used instead, because trimesh's pure-numpy ray caster is far slower.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass, field

import numpy as np
import trimesh

from toolkit.errors import CloudError, InputError

__all__ = ["CameraModel", "Scan", "synthetic_scan", "MIN_POINTS"]

#: A scan with fewer points than this raises :class:`CloudError`.
MIN_POINTS = 100


@dataclass(frozen=True)
class CameraModel:
    """Pinhole depth camera.  Defaults are close to a Kinect v1 at half resolution.

    ``fov_deg`` is the *vertical* field of view (Kinect v1: ~43 deg vertical / 57 deg
    horizontal; Kinect v2: 60 deg vertical / 70 deg horizontal; 58 deg is a round value).
    ``axial_noise = (a, b, c)`` gives ``sigma_z = a + b*(z - c)**2`` metres (Nguyen et al.
    2012, see the module docstring).  ``lateral_noise_px`` is the std dev of the pixel
    jitter in pixels of this camera's resolution.  For a 640x480 sensor use
    ``CameraModel(width=640, height=480)`` (or :meth:`vga`).
    """

    width: int = 320
    height: int = 240
    fov_deg: float = 58.0
    near_m: float = 0.3
    far_m: float = 4.0
    axial_noise: tuple[float, float, float] = (0.0012, 0.0019, 0.4)
    lateral_noise_px: float = 0.5
    depth_quantization_m: float = 0.0
    grazing_dropout_deg: float = 75.0
    dropout_prob: float = 0.0

    def __post_init__(self) -> None:
        for name in ("width", "height"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 8 or v > 4096:
                raise InputError(f"CameraModel.{name} must be an integer in [8, 4096], got {v!r}")
        if not (0.0 < float(self.fov_deg) < 179.0):
            raise InputError(f"CameraModel.fov_deg must be in (0, 179), got {self.fov_deg!r}")
        if not (0.0 < float(self.near_m) < float(self.far_m)) or not np.isfinite(self.far_m):
            raise InputError(
                f"CameraModel needs 0 < near_m < far_m (finite), got near_m={self.near_m!r}, "
                f"far_m={self.far_m!r}")
        an = np.asarray(self.axial_noise, dtype=float)
        if an.shape != (3,) or not np.all(np.isfinite(an)) or an[0] < 0 or an[1] < 0:
            raise InputError(
                f"CameraModel.axial_noise must be (a>=0, b>=0, c), got {self.axial_noise!r}")
        if not (np.isfinite(self.lateral_noise_px) and self.lateral_noise_px >= 0):
            raise InputError(
                f"CameraModel.lateral_noise_px must be >= 0, got {self.lateral_noise_px!r}")
        if not (np.isfinite(self.depth_quantization_m) and self.depth_quantization_m >= 0):
            raise InputError("CameraModel.depth_quantization_m must be >= 0, got "
                             f"{self.depth_quantization_m!r}")
        if not (0.0 <= float(self.grazing_dropout_deg) <= 180.0):
            raise InputError("CameraModel.grazing_dropout_deg must be in [0, 180], got "
                             f"{self.grazing_dropout_deg!r}")
        if not (0.0 <= float(self.dropout_prob) < 1.0):
            raise InputError(
                f"CameraModel.dropout_prob must be in [0, 1), got {self.dropout_prob!r}")

    @classmethod
    def vga(cls, **overrides) -> "CameraModel":
        """A 640x480 camera (the native Kinect v1 depth resolution), other fields default."""
        return cls(width=640, height=480, **overrides)

    @property
    def focal_px(self) -> float:
        """Focal length in pixels (square pixels)."""
        return 0.5 * self.height / np.tan(np.radians(self.fov_deg) / 2.0)

    def axial_sigma(self, z) -> np.ndarray:
        """Axial (depth) noise std dev in metres at eye-space depth ``z`` (metres)."""
        a, b, c = (float(v) for v in self.axial_noise)
        z = np.asarray(z, dtype=float)
        return a + b * (z - c) ** 2


@dataclass(frozen=True)
class Scan:
    """A single-view scan.

    ``points``: (n, 3) float64, world frame, metres, on the visible surface.
    ``viewpoint``: (3,) camera centre in the world frame (orient normals towards it).
    ``pixels``: (n, 2) int (row, col) of each point in the depth image (row 0 = top).
    ``camera``: the :class:`CameraModel` used.
    """

    points: np.ndarray
    viewpoint: np.ndarray
    pixels: np.ndarray
    camera: CameraModel = field(default_factory=CameraModel)

    def __len__(self) -> int:
        return int(self.points.shape[0])


def _vec3(value, name: str) -> np.ndarray:
    try:
        v = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be 3 numbers, got {value!r}") from None
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise InputError(f"{name} must be 3 finite numbers, got {value!r}")
    return v


def _check_mesh(mesh) -> None:
    if not isinstance(mesh, trimesh.Trimesh):
        raise InputError(f"mesh must be a trimesh.Trimesh, got {type(mesh).__name__}")
    if len(mesh.faces) == 0 or len(mesh.vertices) == 0:
        raise InputError("mesh has no faces")
    if not np.all(np.isfinite(mesh.vertices)):
        raise InputError("mesh has non-finite vertices")


def _check_viewpoint(mesh: trimesh.Trimesh, eye: np.ndarray, camera: CameraModel) -> None:
    """InputError if the camera is inside the object or closer to it than the near plane."""
    if mesh.is_watertight:
        inside = bool(mesh.contains(eye[None, :])[0])
        if inside:
            raise InputError(f"camera position {eye.round(4).tolist()} is inside the object")
    # Exact point-triangle distance, only for faces whose bounding sphere comes within near_m
    # (no rtree build: that alone is slow on a large mesh).
    tris = mesh.triangles
    centre = tris.mean(axis=1)
    radius = np.linalg.norm(tris - centre[:, None, :], axis=2).max(axis=1)
    cand = np.linalg.norm(centre - eye, axis=1) - radius < camera.near_m
    if np.any(cand):
        n_cand = int(cand.sum())
        closest = trimesh.triangles.closest_point(tris[cand], np.broadcast_to(eye, (n_cand, 3)))
        dist = float(np.linalg.norm(closest - eye, axis=1).min())
        if dist < camera.near_m:
            raise InputError(
                f"camera position {eye.round(4).tolist()} is {dist:.3f} m from the object, "
                f"closer than the near plane ({camera.near_m} m)")


def _render(mesh: trimesh.Trimesh, eye, target, up, camera: CameraModel):
    """Render depth + segmentation with TinyRenderer in a private DIRECT client.

    Returns (depth_buffer (H,W) float, object_mask (H,W) bool, view (4,4), proj (4,4)),
    matrices in the usual row-major maths layout (PyBullet hands them out column-major).  The
    simulator is imported here, by the simulated sensor alone: loading a cloud does not need it.
    """
    import pybullet as p

    fd, path = tempfile.mkstemp(suffix=".obj", prefix="toolkit_scan_")
    os.close(fd)
    cid = -1
    try:
        # TinyRenderer culls back faces, so a mesh with flipped or inconsistent winding would
        # be seen through.  Render both windings: the depth test keeps the nearest surface.
        faces = np.asarray(mesh.faces)
        two_sided = trimesh.Trimesh(vertices=np.asarray(mesh.vertices, dtype=float),
                                    faces=np.vstack([faces, faces[:, ::-1]]), process=False)
        two_sided.export(path, file_type="obj", include_normals=False, include_texture=False)
        # p.connect rather than pybullet_utils.BulletClient: the latter prints "argv[0]=" to stdout.
        cid = p.connect(p.DIRECT)
        if cid < 0:
            raise RuntimeError("could not open a PyBullet DIRECT client")
        vis = p.createVisualShape(p.GEOM_MESH, fileName=path, meshScale=[1, 1, 1],
                                  physicsClientId=cid)
        if vis < 0:
            raise InputError("PyBullet could not load the mesh as a visual shape")
        body = p.createMultiBody(baseMass=0, baseVisualShapeIndex=vis, physicsClientId=cid)
        view = p.computeViewMatrix(cameraEyePosition=list(map(float, eye)),
                                   cameraTargetPosition=list(map(float, target)),
                                   cameraUpVector=list(map(float, up)), physicsClientId=cid)
        proj = p.computeProjectionMatrixFOV(fov=float(camera.fov_deg),
                                            aspect=camera.width / camera.height,
                                            nearVal=float(camera.near_m),
                                            farVal=float(camera.far_m), physicsClientId=cid)
        _, _, _, depth, seg = p.getCameraImage(
            camera.width, camera.height, viewMatrix=view, projectionMatrix=proj,
            renderer=p.ER_TINY_RENDERER,
            physicsClientId=cid)
    finally:
        if cid >= 0:
            try:
                p.disconnect(physicsClientId=cid)
            except p.error:  # pragma: no cover - already gone
                pass
        try:
            os.remove(path)
        except OSError:  # pragma: no cover
            pass
    h, w = camera.height, camera.width
    depth = np.asarray(depth, dtype=np.float64).reshape(h, w)
    seg = np.asarray(seg).reshape(h, w)
    # Segmentation value = body id + ((link index + 1) << 24); the base has link index -1.
    mask = (seg & ((1 << 24) - 1)) == body
    mask &= seg >= 0
    mask &= depth < 1.0
    view_m = np.asarray(view, dtype=float).reshape(4, 4).T
    proj_m = np.asarray(proj, dtype=float).reshape(4, 4).T
    return depth, mask, view_m, proj_m


def _rays(rows, cols, camera: CameraModel, proj_m: np.ndarray, jitter=None) -> np.ndarray:
    """Eye-space directions (x, y, -1) of the sample positions of pixels (rows, cols).

    Scaled so the eye-space z component is -1: ``point_eye = z_lin * dir``.
    """
    w, h = camera.width, camera.height
    u = cols.astype(float)
    v = rows.astype(float) + 1.0
    if jitter is not None:
        u = u + jitter[:, 1]
        v = v + jitter[:, 0]
    x_ndc = 2.0 * u / w - 1.0
    y_ndc = 1.0 - 2.0 * v / h
    # P[0,0] = 1/(tan(fov/2)*aspect), P[1,1] = 1/tan(fov/2)
    d = np.empty((rows.shape[0], 3))
    d[:, 0] = x_ndc / proj_m[0, 0]
    d[:, 1] = y_ndc / proj_m[1, 1]
    d[:, 2] = -1.0
    return d


def _incidence_cos(mesh, rows, cols, z, camera: CameraModel, proj_m, rot, viewpoint,
                   method: str | None = None) -> np.ndarray:
    """|cos| of the angle between each pixel's view ray and the surface normal it sees.

    ``method="rays"`` (default when Embree is available): one ray per pixel against the
    mesh, normal of the first face hit; a ray that misses counts as 90 deg.
    ``method="depth"`` (fallback without Embree, where trimesh's pure-numpy ray caster is
    slow): normal from central differences of the back-projected depth image;
    pixels with no object neighbour on an axis count as 90 deg, and so do depth jumps, as
    the mixed pixels at real sensors' occlusion edges do.
    """
    if method is None:
        method = "rays" if trimesh.ray.has_embree else "depth"
    dirs_e = _rays(rows, cols, camera, proj_m)
    if method == "rays":
        dirs_w = dirs_e @ rot.T
        dirs_w /= np.linalg.norm(dirs_w, axis=1, keepdims=True)
        tri = np.asarray(mesh.ray.intersects_first(np.broadcast_to(viewpoint, dirs_w.shape),
                                                   dirs_w), dtype=np.int64)
        cos_inc = np.zeros(rows.size)
        hit = tri >= 0
        cos_inc[hit] = np.abs(np.einsum("ij,ij->i", mesh.face_normals[tri[hit]], dirs_w[hit]))
        return cos_inc
    if method != "depth":
        raise ValueError(f"unknown incidence method {method!r}")
    h, w = camera.height, camera.width
    img = np.full((h + 2, w + 2, 3), np.nan)
    img[rows + 1, cols + 1] = dirs_e * z[:, None]
    c = img[rows + 1, cols + 1]

    def diff(plus, minus):
        d = plus - minus  # central difference
        one = np.isnan(d[:, 0])
        d[one] = (plus - c)[one]  # else forward ...
        one = np.isnan(d[:, 0])
        d[one] = (c - minus)[one]  # ... else backward
        return d

    du = diff(img[rows + 1, cols + 2], img[rows + 1, cols])
    dv = diff(img[rows + 2, cols + 1], img[rows, cols + 1])
    n = np.cross(du, dv)
    norm = np.linalg.norm(n, axis=1)
    view = dirs_e / np.linalg.norm(dirs_e, axis=1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        cos_inc = np.abs(np.einsum("ij,ij->i", n, view)) / norm
    return np.where(np.isfinite(cos_inc), cos_inc, 0.0)


def synthetic_scan(mesh: "trimesh.Trimesh", camera_position, target, rng: np.random.Generator,
                   camera: CameraModel = CameraModel(), up=(0, 0, 1),
                   noise: bool = True) -> Scan:
    """Simulate one depth-camera capture of ``mesh`` (world frame, metres).

    The camera sits at ``camera_position`` and looks at ``target`` with ``up`` as the image
    up direction.  Returns a :class:`Scan` of the visible surface.  All randomness comes from
    ``rng``: the same seed gives the same scan.

    Raises :class:`InputError` for bad arguments, a camera inside the object or closer to it
    than ``camera.near_m``, or a view that sees nothing of the object; :class:`CloudError`
    if fewer than :data:`MIN_POINTS` points survive.
    """
    _check_mesh(mesh)
    if not isinstance(camera, CameraModel):
        raise InputError(f"camera must be a CameraModel, got {type(camera).__name__}")
    if noise and not isinstance(rng, np.random.Generator):
        raise InputError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    eye = _vec3(camera_position, "camera_position")
    tgt = _vec3(target, "target")
    upv = _vec3(up, "up")
    fwd = tgt - eye
    if np.linalg.norm(fwd) < 1e-9:
        raise InputError("camera_position and target coincide")
    if np.linalg.norm(upv) < 1e-12 or \
            np.linalg.norm(np.cross(fwd / np.linalg.norm(fwd), upv / np.linalg.norm(upv))) < 1e-6:
        raise InputError(f"up {upv.tolist()} is parallel to the viewing direction")
    _check_viewpoint(mesh, eye, camera)

    depth, mask, view_m, proj_m = _render(mesh, eye, tgt, upv, camera)
    rows, cols = np.nonzero(mask)
    if rows.size == 0:
        lo, hi = mesh.bounds
        where = ("inside the object's bounding box (inside the object?)"
                 if np.all(eye > lo) and np.all(eye < hi) else
                 f"object outside the view frustum or beyond far_m={camera.far_m}")
        raise InputError(
            f"the camera at {eye.round(4).tolist()} looking at {tgt.round(4).tolist()} sees "
            f"nothing of the object ({where})")

    near, far = float(camera.near_m), float(camera.far_m)
    d = depth[rows, cols]
    z = far * near / (far - (far - near) * d)  # eye-space depth along the optical axis

    cam_to_world = np.linalg.inv(view_m)
    rot = cam_to_world[:3, :3]
    viewpoint = cam_to_world[:3, 3].copy()

    jitter = None
    if noise:
        keep = np.ones(rows.size, dtype=bool)
        if camera.grazing_dropout_deg < 90.0:
            cos_inc = _incidence_cos(mesh, rows, cols, z, camera, proj_m, rot, viewpoint)
            keep &= cos_inc >= np.cos(np.radians(camera.grazing_dropout_deg))
        if camera.dropout_prob > 0.0:
            keep &= rng.random(rows.size) >= camera.dropout_prob
        rows, cols, z = rows[keep], cols[keep], z[keep]
        if rows.size:
            z = z + rng.standard_normal(rows.size) * camera.axial_sigma(z)
            if camera.lateral_noise_px > 0.0:
                jitter = rng.standard_normal((rows.size, 2)) * camera.lateral_noise_px
            if camera.depth_quantization_m > 0.0:
                q = float(camera.depth_quantization_m)
                z = np.round(z / q) * q
            z = np.maximum(z, near)

    pts_eye = _rays(rows, cols, camera, proj_m, jitter) * z[:, None]
    points = pts_eye @ rot.T + viewpoint
    pixels = np.stack([rows, cols], axis=1).astype(np.int64)

    if points.shape[0] < MIN_POINTS:
        raise CloudError(
            f"synthetic scan has only {points.shape[0]} points (< {MIN_POINTS}); move the camera "
            f"closer or raise the resolution ({camera.width}x{camera.height})")
    return Scan(points=np.ascontiguousarray(points, dtype=np.float64),
                viewpoint=viewpoint, pixels=pixels, camera=camera)
