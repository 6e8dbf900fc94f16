"""What the viewer draws, as plain arrays: built from a :class:`~toolkit.result.GraspResult`
(a query run in the viewer) or from a result file (``toolkit grasp --json`` or ``--out``).

Nothing here needs a browser or a server: :class:`Scene` is the viewer's model, and the
functions that turn it into drawable geometry (:func:`friction_cones`, :func:`path_frames`,
:func:`point_colours`) are tested on their own.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError
from ..result import SCHEMA
from ..robot.description import FINGERS, SIDES

#: RGB (0-255) of points outside every slice
CLOUD_RGB = (196, 196, 196)
#: the replay's file beside a result file written by ``toolkit grasp --out``
REPLAY_SUFFIX = "_replay.npz"


@dataclass
class Scene:
    """One query as the viewer shows it (world frame, metres).

    ``points``/``normals``/``colours``: the searched cloud, coloured by slice level (None when
    only a result file was read); ``levels[side]``: (level, cloud indices) of each slice;
    ``triplets[side][level]``: (m, 3) cloud indices of the triplets sampled at that level;
    ``contacts``/``contact_normals``: (6, 3) rows right thumb, index, middle, then left;
    ``q``: the IK answer (``joint_names`` order); ``waypoints``: the planned path; ``replay``:
    the execution as physics measured it (:class:`toolkit.robot.physics.Replay`)."""

    name: str
    doc: dict[str, Any]  # the result's JSON (schema toolkit.grasp/1)
    mesh: Any = None  # trimesh.Trimesh, world frame
    points: np.ndarray | None = None
    normals: np.ndarray | None = None
    colours: np.ndarray | None = None  # (n, 3) uint8
    axis_segment: np.ndarray | None = None  # (2, 3)
    levels: dict[str, list[tuple[int, np.ndarray]]] = field(default_factory=dict)
    triplets: dict[str, dict[int, np.ndarray]] = field(default_factory=dict)
    contacts: np.ndarray | None = None
    contact_normals: np.ndarray | None = None
    contact_completed: np.ndarray | None = None  # (6,) bool: on points from shape completion
    mu: float = 0.4
    joint_names: list[str] | None = None
    q: np.ndarray | None = None
    waypoints: np.ndarray | None = None
    replay: Any = None
    notes: dict[str, str] = field(default_factory=dict)

    @property
    def contact_labels(self) -> list[str]:
        done = self.contact_completed if self.contact_completed is not None else np.zeros(6, bool)
        return [f"{s} {f}" + (" (completed)" if done[i] else "")
                for i, (s, f) in enumerate((s, f) for s in SIDES for f in FINGERS)]

    @property
    def size(self) -> float:
        """The largest extent of what is shown (for arrow and cone lengths)."""
        pts = self.points if self.points is not None else (None if self.mesh is None else np.asarray(self.mesh.vertices))
        if pts is None or len(pts) == 0:
            return 0.2
        return float(np.max(pts.max(axis=0) - pts.min(axis=0)))

    def summary(self) -> str:
        """Markdown: what was asked, how far it got and the figures that say so."""
        d = self.doc
        o = d["object"]
        lines = [f"**{o['name']}**, seed {d['seed']}, stages {'+'.join(d['stages'])}",
                 f"{'**success**' if d['success'] else 'failed at **' + str(d['failed_stage']) + '**'}, "
                 f"{d['timings_ms']['total']:.0f} ms"]
        g = d.get("grasp")
        if g is not None:
            q = g["quality"]
            lines.append(f"{q['metric']} {q['value']:.4f} (threshold {q['threshold']:g}, mu {q['mu']:g}, "
                         f"force closure {'yes' if q['force_closure'] else 'no'})")
            h = g.get("holding")
            if h is not None:
                lines.append(f"holding margin {h['margin']:.2f} weights (worst push {_axis(h['worst_direction'])})")
        ik = d.get("ik")
        if ik is not None:
            lines.append(f"IK {ik['solver']}: {'solved' if ik['success'] else 'not solved'}, "
                         f"fingertips within {ik['max_error_m'] * 1e3:.1f} mm")
        pl = d.get("plan")
        if pl is not None:
            lines.append(f"path {pl['planner']}: {'found, ' + str(len(pl['waypoints'])) + ' waypoints' if pl['success'] else 'none'}")
        ex = d.get("execution")
        if ex is not None:
            dist = ex.get("disturbance")
            push = "" if not dist else f", {dist['directions_held']} of {dist['directions']} pushes held"
            lines.append(f"execution {ex['controller']}: {'held' if ex['held'] else 'not held'}, "
                         f"lifted {ex['lift_height_m'] * 100:.1f} cm{push}")
        for stage, note in self.notes.items():
            lines.append(f"*{stage}*: {note}")
        return "  \n".join(lines)


def _axis(v) -> str:
    from ..result import axis_name

    return axis_name(v)


# ----------------------------------------------------------------------------- building
def scene_of_result(result, mesh=None) -> Scene:
    """The scene of a query run in this process (its trace gives the cloud and the slices)."""
    doc = result.to_json()
    sc = Scene(result.object_name, doc, mesh=mesh, notes=dict(result.notes), replay=result.replay)
    tr = result.trace
    if tr is not None:
        cloud = tr.cloud
        sc.points = np.asarray(cloud.points, dtype=float)
        sc.normals = np.asarray(cloud.normals, dtype=float)
        sc.levels = {s: [(int(x.level), np.asarray(x.indices, dtype=np.int64)) for x in tr.slices[s].slices]
                     for s in SIDES if s in (tr.slices or {})}
        sc.colours = point_colours(len(sc.points), sc.levels)
        a = np.asarray(result.grasp.axis if result.grasp is not None and result.grasp.axis is not None else tr.axis, float)
        t = (sc.points - tr.origin) @ a
        pad = 0.15 * (t.max() - t.min())
        sc.axis_segment = np.stack([tr.origin + (t.min() - pad) * a, tr.origin + (t.max() + pad) * a])
        sc.triplets = {s: {k: np.asarray(v.idx) for k, v in lazy.sampled().items()} for s, lazy in tr.triplets.items()}
    _fill_from_doc(sc, doc)
    return sc


def load_result_file(path: str | Path) -> Scene:
    """The scene of a result file: the object is loaded again from ``object.source`` and placed
    by ``object.pose``; ``<stem>_replay.npz`` beside it (``toolkit grasp --out``) gives the
    execution.  Raises :class:`InputError` naming the file for anything that is not such a result."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except OSError as e:
        raise InputError(f"{path}: cannot read ({e.strerror})") from None
    except json.JSONDecodeError as e:
        raise InputError(f"{path}: not JSON ({e.msg}, line {e.lineno})") from None
    if not isinstance(doc, dict) or doc.get("schema") != SCHEMA:
        raise InputError(f"{path}: not a grasp result (schema {SCHEMA}, as toolkit grasp --json prints)")
    try:
        o = doc["object"]
        src = o["source"]
        if not Path(src).is_absolute() and not Path(src).exists() and (path.parent / src).exists():
            src = str(path.parent / src)
        obj = _load_as(src, o)
        sc = Scene(o["name"], doc, mesh=_placed(obj, o["pose"]))
        if obj.mesh is None and obj.points is not None:  # a cloud file: show its points
            T = _pose_matrix(o["pose"]) @ np.linalg.inv(obj.pose)
            sc.points = obj.points @ T[:3, :3].T + T[:3, 3]
            sc.colours = point_colours(len(sc.points), {})
        _fill_from_doc(sc, doc)
        sc.summary()  # every field it shows is there
        if sc.contacts is not None and (sc.contacts.shape != (6, 3) or sc.contact_normals.shape != (6, 3)):
            raise ValueError(f"{len(sc.contacts)} contacts, expected 6")
    except (KeyError, TypeError, ValueError, IndexError) as e:
        raise InputError(f"{path}: not a complete grasp result ({type(e).__name__}: {e})") from None
    rp = path.with_name(path.stem + REPLAY_SUFFIX)
    if rp.exists() and doc.get("execution") is not None and sc.q is not None:
        replay = load_replay(rp)
        if replay.q.ndim == 2 and replay.q.shape[1] == len(sc.q):
            sc.replay = replay
    return sc


def _load_as(src: str, o: dict):
    """The object ``src`` at the result's scale: ``object.scale`` is the catalog's own scale
    times the user's ``--scale``, so a catalog object is loaded once as it is and again scaled
    by the ratio where they differ."""
    from ..objects import load_object

    obj = load_object(src, mass_kg=o["mass_kg"], friction=o["friction"])
    if abs(obj.scale - float(o["scale"])) > 1e-9 * max(1.0, abs(obj.scale)):
        obj = load_object(src, scale=float(o["scale"]) / obj.scale, mass_kg=o["mass_kg"], friction=o["friction"])
    return obj


def _fill_from_doc(sc: Scene, doc: dict) -> None:
    g = doc.get("grasp")
    if g is not None:
        sc.contacts = np.array([c["point"] for c in g["contacts"]], dtype=float)
        sc.contact_normals = np.array([c["normal"] for c in g["contacts"]], dtype=float)
        if any("completed" in c for c in g["contacts"]):
            sc.contact_completed = np.array([bool(c.get("completed")) for c in g["contacts"]])
        sc.mu = float(g["quality"]["mu"])
    ik = doc.get("ik")
    if ik is not None:
        sc.joint_names = list(ik["joint_names"])
        sc.q = np.asarray(ik["q"], dtype=float)
    pl = doc.get("plan")
    if pl is not None and pl.get("success") and pl.get("waypoints"):
        sc.joint_names = list(pl["joint_names"])
        sc.waypoints = np.asarray(pl["waypoints"], dtype=float)


def _pose_matrix(pose: dict) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(pose["quaternion_xyzw"]).as_matrix()
    T[:3, 3] = pose["position"]
    return T


def result_mesh(result):
    """The mesh of a GraspResult's object where the query had it (a cloud's collision model, or
    None for a cloud without one)."""
    if result.model != "mesh":
        return result.model_mesh
    o = result.to_json()["object"]
    return _placed(_load_as(result.object_source, o), o["pose"])


def _placed(obj, pose: dict):
    """The object's mesh where the result file placed it (None for a cloud file)."""
    if obj.mesh is None:
        return None
    m = obj.mesh.copy()
    m.apply_transform(_pose_matrix(pose) @ np.linalg.inv(obj.pose))
    return m


# ----------------------------------------------------------------------------- replay files
def save_replay(replay, path: str | Path) -> Path:
    """Write an execution's :class:`~toolkit.robot.physics.Replay` (``toolkit grasp --out``)."""
    path = Path(path)
    np.savez_compressed(path, t=replay.t, q=replay.q, object_motion=replay.object_motion,
                        phase_names=np.array(list(replay.phases), dtype=str),
                        phase_ends=np.array(list(replay.phases.values()), dtype=float))
    return path


def load_replay(path: str | Path):
    from ..robot.physics import Replay

    try:
        with np.load(path) as z:
            return Replay(z["t"], z["q"], z["object_motion"],
                          {str(k): float(v) for k, v in zip(z["phase_names"], z["phase_ends"])})
    except (OSError, KeyError, ValueError) as e:
        raise InputError(f"{path}: not a replay written by toolkit grasp --out ({e})") from None


# ----------------------------------------------------------------------------- geometry
def point_colours(n: int, levels: dict[str, list[tuple[int, np.ndarray]]]) -> np.ndarray:
    """(n, 3) uint8: grey, and each slice in its hand's colour map by level (as the contacts
    picture of :mod:`toolkit.viz`: warm for the right hand, cool for the left, level 0 darkest)."""
    from matplotlib import colormaps

    from ..viz import SLICE_CMAP, SLICE_RANGE

    out = np.tile(np.array(CLOUD_RGB, dtype=np.uint8), (n, 1))
    for side, sl in levels.items():
        if not sl:
            continue
        top = max(lv for lv, _ in sl)
        lo, hi = SLICE_RANGE[side]
        cmap = colormaps[SLICE_CMAP[side]]
        for lv, idx in sl:
            v = lo if top == 0 else lo + (hi - lo) * lv / top
            out[idx] = (np.array(cmap(v)[:3]) * 255).astype(np.uint8)
    return out


def friction_cones(points: np.ndarray, normals: np.ndarray, mu: float, height: float, sides: int = 16):
    """One open cone per contact (a trimesh.Trimesh): apex at the contact, axis along its
    outward normal, half-angle atan(mu) -- the directions of the contact forces, drawn outside
    the object (the force pushes along the cone's axis reversed)."""
    import trimesh

    points, normals = np.asarray(points, float).reshape(-1, 3), np.asarray(normals, float).reshape(-1, 3)
    ang = np.linspace(0.0, 2 * np.pi, sides, endpoint=False)
    verts, faces = [], []
    for c, n in zip(points, normals):
        n = n / np.linalg.norm(n)
        u = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
        u /= np.linalg.norm(u)
        v = np.cross(n, u)
        rim = c + height * n + height * mu * (np.cos(ang)[:, None] * u + np.sin(ang)[:, None] * v)
        base = len(verts) * (sides + 1)
        verts.append(np.vstack([c, rim]))
        k = np.arange(sides)
        faces.append(np.stack([np.full(sides, base), base + 1 + k, base + 1 + (k + 1) % sides], axis=1))
    if not verts:
        return trimesh.Trimesh()
    return trimesh.Trimesh(np.vstack(verts), np.vstack(faces), process=False)


def path_frames(waypoints: np.ndarray, n: int) -> np.ndarray:
    """(n, dof) configurations evenly spaced by joint-space arc length along the piecewise-linear
    path through ``waypoints`` (k, dof); the first and last are the path's ends."""
    w = np.atleast_2d(np.asarray(waypoints, dtype=float))
    if len(w) == 1 or n <= 1:
        return np.repeat(w[-1:], max(n, 1), axis=0)
    seg = np.linalg.norm(np.diff(w, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] <= 0:
        return np.repeat(w[-1:], n, axis=0)
    u = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(u, s, w[:, j]) for j in range(w.shape[1])], axis=1)


def triplet_segments(points: np.ndarray, idx: np.ndarray, most: int = 300) -> np.ndarray:
    """(3m, 2, 3) line segments of the triangles of up to ``most`` triplets (evenly picked)."""
    idx = np.asarray(idx, dtype=np.int64).reshape(-1, 3)
    if len(idx) > most:
        idx = idx[np.linspace(0, len(idx) - 1, most).astype(np.int64)]
    tri = points[idx]  # (m, 3, 3)
    return np.concatenate([np.stack([tri[:, i], tri[:, (i + 1) % 3]], axis=1) for i in range(3)])


def node_pose(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(wxyz, position) of the rigid motion T (4, 4): a scene node's orientation and position."""
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(T[:3, :3]).as_quat()
    return np.array([w, x, y, z]), T[:3, 3].copy()
