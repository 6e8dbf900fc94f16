"""The object catalog: bulky objects of the paper's kinds at real sizes.

``objects/catalog.yaml`` lists every object (mesh file, scale, rotation, mass,
friction, description, source).  Meshes are either files under ``objects/``
(generated once by ``objects/build_catalog.py`` and committed) or files shipped
by the ``pybullet_data`` package, written ``pybullet_data://NAME`` and resolved
at run time; nothing is generated or downloaded here.

``CatalogEntry.load_mesh()`` returns the object as used everywhere else in the
toolkit: scaled, rotated by ``rotation_rpy`` (after scaling), and translated so
that the centre of its axis-aligned bounding box is at the origin; metres, z up.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import yaml

from toolkit.errors import InputError
from toolkit.paths import data_dir

if TYPE_CHECKING:  # pragma: no cover
    import trimesh

CATALOG_DIR: Path = data_dir("objects")
CATALOG_FILE: Path = CATALOG_DIR / "catalog.yaml"
PYBULLET_PREFIX = "pybullet_data://"

_REQUIRED_KEYS = ("mesh", "source", "description", "scale", "rotation_rpy", "mass_kg", "friction")
MAX_FRICTION = 1.5
#: what an object given by file weighs and how slippery it is, unless the user says (--mass,
#: --friction, objects: [{path, mass, friction}])
DEFAULT_MASS_KG = 1.0
DEFAULT_FRICTION = 0.4  # the paper's mu


@dataclass(frozen=True)
class CatalogEntry:
    """One object of the catalog (all lengths in metres, angles in radians)."""

    name: str
    mesh: str
    source: str
    description: str
    scale: float
    rotation_rpy: tuple[float, float, float]
    mass_kg: float
    friction: float
    #: folder that relative ``mesh`` paths are resolved against (the catalog file's folder)
    base_dir: Path = field(default=CATALOG_DIR, compare=False, repr=False, kw_only=True)

    def mesh_path(self) -> Path:
        """The mesh file on disk (``pybullet_data://`` resolved); InputError if missing."""
        if self.mesh.startswith(PYBULLET_PREFIX):
            try:
                import pybullet_data
            except ImportError as exc:  # pragma: no cover - pybullet is a dependency
                raise InputError(
                    f"object '{self.name}': mesh {self.mesh} needs the pybullet_data package ({exc})"
                ) from exc
            path = Path(pybullet_data.getDataPath()) / self.mesh[len(PYBULLET_PREFIX):]
        else:
            path = Path(self.mesh)
            if not path.is_absolute():
                path = self.base_dir / path
        if not path.is_file():
            raise InputError(f"object '{self.name}': mesh file not found: {path}")
        return path

    def transform(self) -> np.ndarray:
        """4x4 matrix taking file coordinates to the object frame (before centring)."""
        import trimesh

        mat = trimesh.transformations.euler_matrix(*self.rotation_rpy, axes="sxyz")
        mat[:3, :3] *= self.scale
        return mat

    def load_mesh(self) -> "trimesh.Trimesh":
        """The object's mesh, scaled and rotated, bounding-box centre at the origin.

        Loaded once per process and copied on every call, so callers may modify it.
        """
        key = (str(self.mesh_path()), self.scale, self.rotation_rpy)
        with _MESH_LOCK:
            mesh = _MESH_CACHE.get(key)
        if mesh is None:
            mesh = _load_file(Path(key[0]), self.name)
            mat = self.transform()
            mesh.apply_transform(mat)
            centre = mesh.bounds.mean(axis=0)
            mesh.apply_translation(-centre)
            mat[:3, 3] -= centre
            mesh.metadata["file_to_object"] = mat  # file coordinates -> this mesh's frame
            with _MESH_LOCK:
                _MESH_CACHE[key] = mesh
        return mesh.copy()


_MESH_CACHE: dict[tuple, Any] = {}
_MESH_LOCK = threading.Lock()
_CATALOG_CACHE: dict[Path, dict[str, CatalogEntry]] = {}


def _load_file(path: Path, name: str) -> "trimesh.Trimesh":
    import trimesh

    try:
        # geometry only: materials and textures are not needed
        mesh = trimesh.load(path, force="mesh", process=False, skip_materials=True)
    except Exception as exc:  # trimesh raises many kinds on a bad file
        raise InputError(f"object '{name}': cannot load mesh {path}: {exc}") from exc
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise InputError(f"object '{name}': mesh {path} has no triangles")
    # duplicate vertices (texture seams, split normals) are merged so that closed
    # meshes come out watertight
    mesh.merge_vertices(merge_tex=True, merge_norm=True)
    return mesh


def _number(value: Any, name: str, key: str, *, positive: bool = True) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise InputError(f"object '{name}': key '{key}' must be a finite number, got {value!r}")
    if positive and value <= 0:
        raise InputError(f"object '{name}': key '{key}' must be > 0, got {value!r}")
    return float(value)


def _entry(name: Any, raw: Any, base_dir: Path, where: Path) -> CatalogEntry:
    if not isinstance(name, str) or not name or name != name.lower() or not name.isidentifier():
        raise InputError(f"{where}: object name {name!r} must be a lower-case identifier")
    if not isinstance(raw, dict):
        raise InputError(f"{where}: object '{name}' must be a mapping of keys, got {type(raw).__name__}")
    unknown = sorted(str(k) for k in raw if k not in _REQUIRED_KEYS)
    if unknown:
        raise InputError(
            f"{where}: object '{name}': unknown key '{unknown[0]}' (allowed: {', '.join(_REQUIRED_KEYS)})"
        )
    missing = [k for k in _REQUIRED_KEYS if k not in raw]
    if missing:
        raise InputError(f"{where}: object '{name}': missing key '{missing[0]}'")
    for key in ("mesh", "source", "description"):
        if not isinstance(raw[key], str) or not raw[key].strip():
            raise InputError(f"{where}: object '{name}': key '{key}' must be a non-empty string")
    rpy = raw["rotation_rpy"]
    if not isinstance(rpy, (list, tuple)) or len(rpy) != 3:
        raise InputError(f"{where}: object '{name}': key 'rotation_rpy' must be a list of 3 numbers (radians)")
    rpy_t = tuple(_number(v, name, "rotation_rpy", positive=False) for v in rpy)
    friction = _number(raw["friction"], name, "friction")
    if friction > MAX_FRICTION:
        raise InputError(f"{where}: object '{name}': key 'friction' must be <= {MAX_FRICTION}, got {friction}")
    return CatalogEntry(
        name=name,
        mesh=raw["mesh"].strip(),
        source=raw["source"].strip(),
        description=raw["description"].strip(),
        scale=_number(raw["scale"], name, "scale"),
        rotation_rpy=rpy_t,  # type: ignore[arg-type]
        mass_kg=_number(raw["mass_kg"], name, "mass_kg"),
        friction=friction,
        base_dir=base_dir,
    )


def load_catalog(path: Path | None = None) -> dict[str, CatalogEntry]:
    """Read and validate a catalog file (default ``objects/catalog.yaml``); cached per path.

    Raises InputError naming the file, entry and key at fault.  The returned dict
    is a fresh copy; the entries are immutable.
    """
    where = Path(CATALOG_FILE if path is None else path).resolve()
    cached = _CATALOG_CACHE.get(where)
    if cached is not None:
        return dict(cached)
    try:
        text = where.read_text(encoding="utf-8")
    except OSError as exc:
        raise InputError(f"cannot read catalog file {where}: {exc.strerror or exc}") from exc
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise InputError(f"{where}: not valid YAML: {exc}") from exc
    if not isinstance(doc, dict) or "objects" not in doc:
        raise InputError(f"{where}: missing top-level key 'objects'")
    extra = sorted(str(k) for k in doc if k != "objects")
    if extra:
        raise InputError(f"{where}: unknown top-level key '{extra[0]}' (only 'objects' is allowed)")
    objects = doc["objects"]
    if not isinstance(objects, dict) or not objects:
        raise InputError(f"{where}: key 'objects' must be a non-empty mapping of name -> entry")
    entries = {name: _entry(name, raw, where.parent, where) for name, raw in objects.items()}
    _CATALOG_CACHE[where] = entries
    return dict(entries)


def catalog_names() -> list[str]:
    """Names of the objects in the default catalog, sorted."""
    return sorted(load_catalog())


def get_entry(name: str) -> CatalogEntry:
    """The default catalog's entry ``name``; InputError listing the known names otherwise."""
    entries = load_catalog()
    try:
        return entries[name]
    except (KeyError, TypeError):
        raise InputError(f"unknown object {name!r}; known: {', '.join(sorted(entries))}") from None
