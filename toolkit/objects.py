"""Objects: catalog names or files (meshes, point clouds), placed in the world, turned into clouds.

A loaded object keeps its mesh (for sampling, scans and, later, physics) or its file
points, and the pose that maps the file's coordinates (times scale) to the world.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
from annotated_types import Len
from pydantic import Field
from scipy.spatial.transform import Rotation

from .catalog import DEFAULT_FRICTION, DEFAULT_MASS_KG, MAX_FRICTION
from .cloud import check_points, estimate_normals
from .errors import CloudError, InputError
from .registry import StrategyConfig, did_you_mean

MESH_SUFFIXES = {".obj", ".stl", ".ply", ".off", ".glb", ".gltf"}
CLOUD_SUFFIXES = {".ply", ".pcd", ".xyz", ".npy", ".pts", ".txt"}


@dataclass(frozen=True)
class LoadedObject:
    """An object placed in the world, with the physical properties physics gives it: its mass
    and the Coulomb friction of its surface (the planner's force-closure test assumes the
    same friction unless ``metric.mu`` says otherwise)."""

    name: str
    source: str  # catalog name or the path given
    scale: float
    pose: np.ndarray  # (4,4) file coordinates * scale -> world
    mesh: object | None  # trimesh.Trimesh in world coordinates, or None for a cloud file
    points: np.ndarray | None  # (n,3) world, for a cloud file
    normals: np.ndarray | None  # (n,3) world, when the file carries them
    mass_kg: float = DEFAULT_MASS_KG
    friction: float = DEFAULT_FRICTION
    #: (n,3) world: the viewpoint each point was seen from, for clouds fused from several views
    seen_from: np.ndarray | None = None

    @property
    def position(self) -> np.ndarray:
        return self.pose[:3, 3].copy()

    @property
    def quaternion_xyzw(self) -> np.ndarray:
        return Rotation.from_matrix(self.pose[:3, :3]).as_quat()


class CloudConfig(StrategyConfig):
    """How the searched cloud is made (the ``cloud:`` block of a pipeline)."""

    name: Literal["surface", "scan"] = Field("surface", description="surface sampling of the mesh, or a synthetic depth scan")
    points: int = Field(20000, ge=100, le=5_000_000, description="surface samples for meshes")
    normals: Literal["fit", "face"] = Field(
        "fit", description="surface: a least-squares plane fit over each sample's normals_k nearest samples, oriented "
        "by its mesh face (fit: the paper's estimate from a cloud; within about 1 cm of an edge it blends the faces' "
        "normals, as a fingertip on the edge would meet them), or the face's own normal (face: exact, and no open3d "
        "import)"
    )
    normals_k: int = Field(12, ge=5, le=100, description="neighbours of the least-squares plane fit")
    sensor_normals_radius_m: float | None = Field(
        None, ge=0, le=0.1, description="clouds not sampled from a mesh (files, scans): the plane fit takes the "
        "neighbours within this radius (at most 150), wide enough to average a sensor's noise out (0: the k-NN fit "
        "over normals_k; null: 0.02 for cloud files and scans of several views, the k-NN fit for a single view, "
        "too sparse at 1 m for it)",
    )
    max_surface_variation: float = Field(
        0.02, gt=0, le=1 / 3, description="with sensor_normals_radius_m: points whose fit's surface variation (least "
        "covariance eigenvalue over the trace: 0 on a plane, up to 1/3 at an edge, a corner or in noise) exceeds this "
        "are not searched, their normal is unreliable (1/3: none dropped)",
    )
    crease_radius_m: float | None = Field(
        0.0, ge=0, description="surface: samples this close to a crease of the mesh are not searched, where a fingertip "
        "rests on both faces or rolls over the edge (null: the fingertip pad's radius, from the robot description; "
        "0, the default: every sample is searched)"
    )
    crease_angle_deg: float = Field(
        20.0, gt=0, le=180, description="a mesh edge whose two faces' normals differ by more than this is a crease"
    )
    min_extent_m: float = Field(0.2, ge=0.0, description="smaller objects do not need (or fit) two hands")
    bottom_clearance_m: float = Field(
        0.01, ge=0.0, description="points this close above the lowest point rest on the support: not searched"
    )
    camera_offset_m: list[float] = Field(
        [0.0, -0.7, 0.6], min_length=3, max_length=3,
        description="scan: camera position relative to the object centre (world axes; default: above the robot)",
    )
    camera_m: list[float] | None = Field(
        None, min_length=3, max_length=3,
        description="scan: camera position in the world frame (toolkit grasp --camera X,Y,Z); null: camera_offset_m "
        "from the object centre",
    )
    views: list[Annotated[list[float], Len(3, 3)]] | None = Field(
        None, min_length=1, max_length=8,
        description="scan: several cameras' positions in the world frame, their scans fused into one cloud, each "
        "point's normal turned towards the camera that saw it (not completed; overrides camera_m)",
    )
    complete: Literal["none", "mirror"] = Field(
        "none", description="scan: search the visible part only, or complete the hidden side by mirror symmetry "
        "(contacts on mirrored points are flagged completed in the JSON)"
    )
    scan_noise: bool = Field(True, description="scan: sensor noise model on")


def _rot(rpy) -> np.ndarray:
    return Rotation.from_euler("xyz", np.asarray(rpy, float)).as_matrix()


def _load_mesh_file(path: Path):
    import trimesh

    try:
        m = trimesh.load(str(path), force="mesh", process=False)
    except Exception as e:  # trimesh raises many types for unreadable files
        raise InputError(f"{path}: cannot read mesh ({type(e).__name__}: {e})") from None
    if not isinstance(m, trimesh.Trimesh) or len(m.faces) == 0:
        return None
    # as the catalog's: an STL's faces share no vertices until merged, and then have no edges
    # in common (no watertight volume, no creases)
    m.merge_vertices(merge_tex=True, merge_norm=True)
    return m


def _read_cloud_file(path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    suf = path.suffix.lower()
    try:
        if suf == ".npy":
            a = np.load(path, allow_pickle=False)
            if a.ndim != 2 or a.shape[1] not in (3, 6):
                raise InputError(f"{path}: expected an array of shape (n, 3) or (n, 6), got {a.shape}")
            a = a.astype(np.float64)
            return a[:, :3], (a[:, 3:6] if a.shape[1] == 6 else None)
        if suf in (".xyz", ".pts", ".txt"):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                a = np.atleast_2d(np.loadtxt(path, dtype=np.float64, ndmin=2))
            if a.size == 0:
                raise CloudError(f"{path}: the point cloud is empty")
            if a.shape[1] not in (3, 6):
                raise InputError(f"{path}: expected 3 or 6 numbers per line, got {a.shape[1]}")
            return a[:, :3], (a[:, 3:6] if a.shape[1] == 6 else None)
        from .cloud import open3d

        o3d = open3d()
        pc = o3d.io.read_point_cloud(str(path))
        pts = np.asarray(pc.points, dtype=np.float64)
        nrm = np.asarray(pc.normals, dtype=np.float64) if pc.has_normals() else None
        return pts, nrm
    except InputError:
        raise
    except Exception as e:
        raise InputError(f"{path}: cannot read point cloud ({type(e).__name__}: {e})") from None


def load_views(
    paths: list[str],
    viewpoints: list[list[float]],
    scale: float | None = None,
    position: np.ndarray | None = None,
    base_dir: Path | None = None,
    mass_kg: float | None = None,
    friction: float | None = None,
) -> LoadedObject:
    """Several point-cloud files of one object fused into one cloud, each file seen from its
    viewpoint (in the files' coordinates, as a PCD's VIEWPOINT): every point keeps the viewpoint
    it was seen from (``seen_from``), towards which its normal is turned.  Placed as
    :func:`load_object` places one file.  Raises InputError naming the file at fault, or when
    the lists' lengths differ."""
    if len(paths) != len(viewpoints):
        raise InputError(f"paths: {len(paths)} files but {len(viewpoints)} viewpoints; give one viewpoint per file")
    if not paths:
        raise InputError("paths: no file")
    parts, seen = [], []
    s = scale if scale is not None else 1.0
    for path, vp in zip(paths, viewpoints):
        one = load_object(path, scale=scale, position=np.zeros(3), base_dir=base_dir)
        if one.points is None:
            raise InputError(f"{path}: a mesh; paths: lists point-cloud files (views of one object)")
        vp = np.asarray(vp, dtype=float)
        if vp.shape != (3,) or not np.isfinite(vp).all():
            raise InputError(f"{path}: its viewpoint must be three numbers, got {vp.tolist()}")
        pts = one.points - one.pose[:3, 3]  # back to file coordinates times scale
        parts.append(pts)
        seen.append(np.broadcast_to(vp * s, pts.shape))
    pts = np.vstack(parts)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    if position is None:
        from .robot.description import default_description

        position = default_description().object_position
    t = np.asarray(position, float) - 0.5 * (lo + hi)
    pose = np.eye(4)
    pose[:3, 3] = t
    viewpoints_world = np.vstack(seen) + t
    inside = np.all((viewpoints_world >= lo + t) & (viewpoints_world <= hi + t), axis=1)
    if inside.any():
        k = int(np.flatnonzero(inside)[0])
        raise InputError(f"viewpoints: {viewpoints_world[k] - t} lies inside the object's bounding box; a camera sees "
                         "the object from outside")
    return LoadedObject(Path(paths[0]).stem, "+".join(paths), float(s), pose, None, pts + t, None,
                        DEFAULT_MASS_KG if mass_kg is None else float(mass_kg),
                        DEFAULT_FRICTION if friction is None else float(friction), seen_from=viewpoints_world)


def load_object(
    ref: str,
    scale: float | None = None,
    position: np.ndarray | None = None,
    base_dir: Path | None = None,
    mass_kg: float | None = None,
    friction: float | None = None,
) -> LoadedObject:
    """Resolve a catalog name, a file path or a generated shape's name (``gen0-07-box``,
    :mod:`toolkit.generated`) and place the object in the world.

    The object's bounding-box centre goes to ``position`` (default: the robot
    description's workspace point); orientation as in the file (or the catalog's).
    ``mass_kg`` and ``friction`` replace the catalog's values (files: 1 kg and 0.4)."""
    from .catalog import catalog_names, get_entry
    from .robot.description import default_description

    if position is None:
        position = default_description().object_position
    if scale is not None and not (np.isfinite(scale) and scale > 0):
        raise InputError(f"--scale: expected a positive number, got {scale}")
    if mass_kg is not None and not (np.isfinite(mass_kg) and mass_kg > 0):
        raise InputError(f"--mass: expected a positive number of kilograms, got {mass_kg}")
    if friction is not None and not (np.isfinite(friction) and 0 < friction <= MAX_FRICTION):
        raise InputError(f"--friction: expected a Coulomb coefficient in (0, {MAX_FRICTION}], got {friction}")
    rot = np.eye(3)
    path = Path(ref)
    if base_dir is not None and not path.is_absolute():
        path = Path(base_dir) / path
    mesh = points = normals = camera = None
    if not path.exists() and ref in catalog_names():
        e = get_entry(ref)
        mesh = e.load_mesh()  # scaled, rotated, bbox centre at the origin, vertices merged
        to_obj = mesh.metadata["file_to_object"]
        if scale is not None:
            mesh.apply_scale(scale)
            to_obj = np.diag([scale, scale, scale, 1.0]) @ to_obj
        s = float(np.cbrt(abs(np.linalg.det(to_obj[:3, :3]))))
        mesh.apply_translation(np.asarray(position, float))
        pose = to_obj.copy()
        pose[:3, :3] /= s
        pose[:3, 3] += np.asarray(position, float)
        return LoadedObject(e.name, ref, s, pose, mesh, None, None,
                            float(e.mass_kg if mass_kg is None else mass_kg), float(e.friction if friction is None else friction))
    if not path.exists():
        from .generated import generated_shape, parse_name

        gen = parse_name(ref)
        if gen is not None:  # a shape of the generated benchmark set, made again from its name
            shape = generated_shape(*gen)
            mesh = shape.mesh
            if scale is not None:
                mesh.apply_scale(scale)
            mesh.apply_translation(np.asarray(position, float))
            pose = np.eye(4)
            pose[:3, 3] = np.asarray(position, float)
            return LoadedObject(shape.name, ref, float(scale or 1.0), pose, mesh, None, None,
                                DEFAULT_MASS_KG if mass_kg is None else float(mass_kg),
                                DEFAULT_FRICTION if friction is None else float(friction))
        raise InputError(
            f"{ref}: no such file{did_you_mean(ref, catalog_names())}, not a catalog object (known: "
            f"{', '.join(catalog_names())}) and not a generated "
            "shape (gen<seed>-<k>-<kind>, as toolkit bench e2e names them)"
        )
    if path.is_dir():
        raise InputError(f"{ref}: is a directory, expected a mesh or point-cloud file")
    suf = path.suffix.lower()
    if suf not in MESH_SUFFIXES | CLOUD_SUFFIXES:
        raise InputError(
            f"{ref}: unsupported file type '{suf}'; meshes: {' '.join(sorted(MESH_SUFFIXES))}, "
            f"clouds: {' '.join(sorted(CLOUD_SUFFIXES))}"
        )
    s = scale if scale is not None else 1.0
    name = path.stem
    if suf in MESH_SUFFIXES:
        mesh = _load_mesh_file(path)
    if mesh is None:
        if suf not in CLOUD_SUFFIXES:
            raise InputError(f"{ref}: the mesh has no faces")
        points, normals = _read_cloud_file(path)
        points = check_points(points, ref)
        camera = pcd_viewpoint(path) if suf == ".pcd" else None
        if normals is not None and (normals.shape != points.shape or not np.isfinite(normals).all()):
            normals = None
    local = (mesh.vertices if mesh is not None else points) * s @ rot.T
    lo, hi = local.min(axis=0), local.max(axis=0)
    t = np.asarray(position, float) - 0.5 * (lo + hi)
    pose = np.eye(4)
    pose[:3, :3] = rot * s  # scale folded in only for the transform below
    pose[:3, 3] = t
    if mesh is not None:
        mesh = mesh.copy()
        mesh.apply_transform(pose)
    else:
        points = local + t
        if normals is not None:
            normals = normals @ rot.T
    seen_from = None
    if mesh is None and camera is not None:
        seen_from = np.broadcast_to(camera * s @ rot.T + t, points.shape).copy()
    pose[:3, :3] = rot  # the reported pose is rigid; scale is reported apart
    return LoadedObject(name, ref, float(s), pose, mesh, points, normals,
                        DEFAULT_MASS_KG if mass_kg is None else float(mass_kg),
                        DEFAULT_FRICTION if friction is None else float(friction), seen_from=seen_from)


def pcd_viewpoint(path: Path) -> np.ndarray | None:
    """The camera position of a PCD file's ``VIEWPOINT`` header (its coordinates), or None when
    the header has none or the default one (``0 0 0 1 0 0 0``, which writers put in whatever the
    cloud's frame: no evidence of where the camera was)."""
    try:
        with open(path, "rb") as f:
            for _ in range(20):
                line = f.readline().decode("ascii", "replace").split()
                if not line or line[0] == "DATA":
                    return None
                if line[0] == "VIEWPOINT" and len(line) == 8:
                    v = np.array([float(x) for x in line[1:]])
                    if not np.isfinite(v).all() or np.allclose(v, [0, 0, 0, 1, 0, 0, 0]):
                        return None
                    return v[:3]
    except (OSError, ValueError):
        return None
    return None


#: the normal fit's radius of a dense sensor cloud when cloud.sensor_normals_radius_m is null
DENSE_CLOUD_NORMALS_RADIUS_M = 0.02


def sensor_radius(obj: LoadedObject, cfg: CloudConfig) -> float:
    """The radius of the normal fit of a cloud not sampled from a mesh (0: the k-NN fit)."""
    if cfg.sensor_normals_radius_m is not None:
        return float(cfg.sensor_normals_radius_m)
    several = cfg.name == "scan" and obj.mesh is not None and cfg.views is not None and len(cfg.views) > 1
    if obj.seen_from is not None:  # a file with its camera(s): one camera is a single sparse view
        return DENSE_CLOUD_NORMALS_RADIUS_M if len(np.unique(obj.seen_from, axis=0)) > 1 else 0.0
    return DENSE_CLOUD_NORMALS_RADIUS_M if obj.mesh is None or several else 0.0


def make_cloud(obj: LoadedObject, cfg: CloudConfig, rng: np.random.Generator, timings: dict | None = None,
               info: dict | None = None):
    """Points and outward normals of the cloud to search: a least-squares plane fit (oriented by
    the mesh's faces, the viewpoint or the barycenter), or with ``cfg.normals == "face"`` each of
    a mesh's surface samples takes its own face's normal.  A cloud not sampled from a mesh (a
    file, a scan) is fitted over ``cfg.sensor_normals_radius_m``, and ``info["variation"]``
    gets each point's surface variation (:func:`toolkit.cloud.radius_normals`); a completed
    scan's ``info["completed"]`` marks the mirrored points.

    Returns (points (n,3), normals (n,3), viewpoint or None)."""
    import time

    face_normals = obj.mesh is not None and cfg.name == "surface" and cfg.normals == "face"
    if not face_normals:
        from .cloud import open3d

        open3d()  # the import (slow, once per process) is not the normals' time
    t0 = time.perf_counter()
    viewpoint = seen_from = None  # seen_from: (3,) or, for fused views, (n, 3) per point
    ref = None
    if obj.mesh is not None and cfg.name == "scan":
        from .scan import synthetic_scan

        centre = obj.position
        if cfg.views:
            scans = [synthetic_scan(obj.mesh, np.asarray(v, float), centre, rng, noise=cfg.scan_noise) for v in cfg.views]
            pts = np.vstack([s.points for s in scans])
            seen_from = np.vstack([np.broadcast_to(s.viewpoint, s.points.shape) for s in scans])
        else:
            cam = np.asarray(cfg.camera_m, float) if cfg.camera_m is not None else centre + np.asarray(cfg.camera_offset_m, float)
            scan = synthetic_scan(obj.mesh, cam, centre, rng, noise=cfg.scan_noise)
            pts, viewpoint = scan.points, scan.viewpoint
            seen_from = viewpoint
    elif obj.mesh is not None:
        import trimesh

        seed = int(rng.integers(2**31 - 1))
        pts, face = trimesh.sample.sample_surface(obj.mesh, cfg.points, seed=seed)
        pts = np.asarray(pts, dtype=np.float64)
        ref = obj.mesh.face_normals[face]
    else:
        pts = obj.points
        ref = obj.normals
        seen_from = obj.seen_from
        if seen_from is not None and len(np.unique(seen_from, axis=0)) == 1:
            viewpoint = seen_from[0]  # one camera: a single view, which completion may mirror
    pts = check_points(pts, obj.source)
    ext = pts.max(axis=0) - pts.min(axis=0)
    if ext.max() < cfg.min_extent_m:
        raise CloudError(
            f"{obj.source}: the object is {ext.max():.3f} m across at most; a two-hand grasp needs at "
            f"least {cfg.min_extent_m} m (use --scale if the file is not in metres)"
        )
    t1 = time.perf_counter()
    variation = None  # of the radius fit only
    if face_normals:
        normals = ref / np.linalg.norm(ref, axis=1, keepdims=True)
    else:
        sensor = not (obj.mesh is not None and cfg.name == "surface")
        normals, variation = estimate_normals(pts, cfg.normals_k, reference_normals=ref, viewpoint=seen_from,
                                              radius_m=sensor_radius(obj, cfg) if sensor else None, with_variation=True)
    if viewpoint is not None and cfg.complete == "mirror":
        from .cloud import mirror_complete

        n_seen = len(pts)
        pts, normals, src = mirror_complete(pts, normals, viewpoint, sources=True)
        if variation is not None:
            variation = variation[src]
        if info is not None:
            info["completed"] = np.arange(len(pts)) >= n_seen
    if info is not None and variation is not None:
        info["variation"] = variation
    if timings is not None:
        timings["cloud"] = (t1 - t0) * 1e3
        timings["normals"] = (time.perf_counter() - t1) * 1e3
    return pts, normals, viewpoint
