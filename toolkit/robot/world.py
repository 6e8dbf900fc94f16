"""A PyBullet session with the ADARS robot, the object and its support: the one mutable thing.

``World`` owns its own DIRECT client (never the global default one; every call passes
``physicsClientId``), so several worlds can live side by side.  It answers what IK, planning and
execution need: ``set_q``, forward kinematics (``link_pose``, ``contact_points``), Jacobians, and
collision queries that say *why* (each offending pair with its signed distance).

Collision checking uses ``getClosestPoints`` over a precomputed list of link pairs rather than
PyBullet's own self-collision flag:

- self-collision pairs exclude links that are rigidly connected (fixed joints) or adjacent (one
  movable joint apart), and pairs that already touch at the zero configuration (by construction);
  a bounding-sphere test, then a bounding-capsule test (compiled,
  :func:`toolkit.kernels.screen_links`: an arm's long links are near everything by their
  spheres), leave only the pairs that can be within the margin for the exact query.  Pairs inside one hand (adapter included), and links two movable joints apart, are checked without
  the margin (they work 1-2 cm apart by design); every other pair with it;
- the object is a static concave triangle mesh (exact surface).  A link entirely inside a closed
  mesh touches no triangle, so each link's interior probe point is also looked up in an
  occupancy grid of the object (built once per object from ray casts);
- the support is a box (table top) whose top face is just below the object's lowest point.

``in_collision`` (the planner's and IK's yes/no query) first tries to certify the support and
the object clear without PyBullet: each link's bounding sphere against the support box
(per-axis gap), then its capsule, then its exact shapes; against the object's bounding box,
then its signed-distance grid (``SignedDistance.lower_bound``: at the nearest node, the
distance to the nearest cell the object occupies, surface cells included, less the node's
distance and 1.5 pitches); self pairs past their spheres and capsules by their exact shapes
in coal (:class:`~toolkit.robot.hulls.LinkHulls`).  The link poses for all of it come from a
compiled forward kinematics of PyBullet's own joint frames (:func:`~toolkit.kernels.link_states`),
so ``q`` is written into PyBullet (50 us a write, whatever it changes) only when an exact query
needs it: the ``robot`` and ``client`` properties write a pending configuration first.  Only
what is not certified goes to the exact queries, so the answer is theirs
(``tests/test_world.py`` compares them on 800 configurations).  With ``pairs`` (e.g.
``moving_pairs`` of the arm joints) it checks only the self pairs those joints move.

Distances are signed (negative = penetration depth), metres.  A pair is reported when its
distance is below its threshold (``margin``; for links allowed to touch the object,
``-allowed_depth``).
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pybullet as p

from ..errors import InputError, ToolkitError
from ..mesh import InteriorGrid, SignedDistance, convex_decomposition
from ..tolerances import ALLOWED_DEPTH_M, CERTIFY_EPS_M, SPHERE_SLACK_M, TOUCH_TOL_M
from .description import DESCRIPTION_FILE, SIDES, load_support
from .hulls import LinkHulls, bounding_capsule, link_shapes
from .urdf import USED_FINGERS, RobotModel, load_robot_model, resolved_urdf

OBJECT = "object"
SUPPORT = "support"


@dataclass(frozen=True)
class Collision:
    """One offending pair: two link names (or ``'object'`` / ``'support'``) and their signed
    distance (m, negative = penetration)."""

    a: str
    b: str
    distance: float

    def __iter__(self):  # so a caller can unpack (link_a, link_b, distance)
        return iter((self.a, self.b, self.distance))


class WorldClosedError(ToolkitError):
    """A query on a World after close()."""


def _quat_to_mat(q: np.ndarray) -> np.ndarray:
    """(n,4) xyzw quaternions -> (n,3,3) rotation matrices."""
    x, y, z, w = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


class World:
    """One PyBullet DIRECT session with the robot (fixed base), optionally an object and a support.

    ``World(model=None, visuals=False)``: ``visuals=True`` loads the visual meshes (needed only for
    :meth:`render`; it makes loading much slower); ``gui=True`` opens PyBullet's own window
    instead of a DIRECT session (a display is needed; one per process; visuals are loaded).  Use
    as a context manager or call :meth:`close` (idempotent).
    """

    def __init__(self, model: RobotModel | None = None, *, visuals: bool = False, urdf: Path | str | None = None,
                 gui: bool = False):
        self.model = model if model is not None else load_robot_model()
        self._cid = -1
        urdf_path = resolved_urdf(urdf if urdf is not None else self.model.urdf)
        self.object_id: int | None = None
        self.support_id: int | None = None
        self.support_top_z: float | None = None
        self._object_mesh = None
        self._grid: InteriorGrid | None = None
        self._sdf = None  # the object's SignedDistance, built at the first certified query
        self._certify_need: dict = {}
        self._moving_pairs: dict[frozenset, np.ndarray] = {}
        self._object_bounds: np.ndarray | None = None
        self._dynamic_object: int | None = None
        self._states: np.ndarray | None = None
        self._centres: np.ndarray | None = None
        self._written: np.ndarray | None = None  # the joint values last written into PyBullet
        self._pending: np.ndarray | None = None  # joint values not yet written (see _flush)
        self._state_q: np.ndarray | None = None  # the q the link states are of; None: read PyBullet's
        self._fk = None  # (tables, buffer) of kernels.link_states, None if it disagrees with PyBullet
        self._hulls = None  # LinkHulls: the links' exact shapes for certifying self pairs
        self.gui = bool(gui)
        self._cid = p.connect(p.GUI if gui else p.DIRECT)
        if self._cid < 0:
            raise ToolkitError("pybullet: could not open its GUI (is there a display?)" if gui
                               else "pybullet: could not open a DIRECT client")
        self._k = {"physicsClientId": self._cid}
        try:
            if gui:
                visuals = True
                p.configureDebugVisualizer(p.COV_ENABLE_GUI, 0, **self._k)
                p.resetDebugVisualizerCamera(1.1, 180.0, -35.0, [0.0, 0.5, 0.35], **self._k)
            flags = p.URDF_USE_IMPLICIT_CYLINDER | (0 if visuals else p.URDF_IGNORE_VISUAL_SHAPES)
            self._body = p.loadURDF(str(urdf_path), useFixedBase=True, flags=flags, **self._k)
            self._index_joints()
            self._prepare_collision_links()
            self._prepare_self_pairs()
            self.set_q(self.model.home)
            self._prepare_kinematics()
        except BaseException:
            self.close()
            raise

    # ------------------------------------------------------------------------------ lifecycle
    def close(self) -> None:
        if self._cid >= 0:
            try:
                p.disconnect(**self._k)
            except p.error:
                pass
            self._cid = -1

    def __enter__(self) -> World:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass

    @property
    def closed(self) -> bool:
        return self._cid < 0

    @property
    def client(self) -> int:
        """The PyBullet client id; the simulator holds the current configuration (:meth:`_flush`)."""
        self._open()
        self._flush()
        return self._cid

    @property
    def robot(self) -> int:
        """The robot's PyBullet body id; the simulator holds the current configuration."""
        self._open()
        self._flush()
        return self._body

    def _open(self) -> None:
        if self._cid < 0:
            raise WorldClosedError("this World is closed")

    def __repr__(self) -> str:
        state = "closed" if self.closed else f"client={self._cid}"
        obj = "" if self.object_id is None else ", object"
        return f"World({state}, {self.model.n} joints{obj})"

    # ------------------------------------------------------------------------------ structure
    def _index_joints(self) -> None:
        k = self._k
        nj = p.getNumJoints(self.robot, **k)
        info = [p.getJointInfo(self.robot, i, **k) for i in range(nj)]
        self._link_index = {"world": -1}
        self._link_name = {-1: "world"}
        self._parent = {}
        self._fixed = {}
        joint_index = {}
        for i, inf in enumerate(info):
            name = inf[12].decode()
            self._link_index[name] = i
            self._link_name[i] = name
            self._parent[i] = inf[16]
            self._fixed[i] = inf[2] == p.JOINT_FIXED
            if inf[2] != p.JOINT_FIXED:
                joint_index[inf[1].decode()] = i
        missing = [j for j in self.model.joint_names if j not in joint_index]
        if missing or len(joint_index) != self.model.n:
            raise InputError(f"URDF and RobotModel disagree on the movable joints (missing {missing[:4]})")
        self._q_index = [joint_index[j] for j in self.model.joint_names]
        # PyBullet numbers DOFs over movable joints in joint-index order
        dof_of = {ji: d for d, ji in enumerate(sorted(joint_index.values()))}
        self._dof_perm = np.array([dof_of[ji] for ji in self._q_index])
        self._contact_keys = [(s, f) for s in SIDES for f in USED_FINGERS]
        self._contact_idx = [self._link_index[self.model.contact_links[s][f]] for s, f in self._contact_keys]
        self._q = np.array(self.model.home, dtype=float)
        # (links, joints) bool: joint j is on link i's chain to the base (link i's own included)
        n = len(info)
        self._chains = np.zeros((n, n), dtype=bool)
        for i in range(n):
            j = i
            while j != -1:
                self._chains[i, j] = True
                j = self._parent[j]

    def _group(self, i: int) -> int:
        """Root link of the rigid group (links joined by fixed joints) that holds link i."""
        while i != -1 and self._fixed[i]:
            i = self._parent[i]
        return i

    def _path_joints(self, a: int, b: int) -> np.ndarray:
        """The joints on the kinematic path between links a and b (each link below their
        common ancestor, by the index of the joint that carries it): the symmetric difference
        of their chains to the base, whose common part is above both."""
        return np.flatnonzero(self._chains[a] ^ self._chains[b])

    def _joint_hops(self, a: int, b: int) -> int:
        """Movable joints on the kinematic path between links a and b."""
        return sum(not self._fixed[i] for i in self._path_joints(a, b))

    def _side_of(self, name: str) -> str | None:
        for s in SIDES:
            if name.startswith(s + "_"):
                return s
        return None

    def _prepare_collision_links(self) -> None:
        """Collision links, each with its shapes (:func:`~toolkit.robot.hulls.link_shapes`), a
        bounding sphere and capsule, and an interior probe point (COM frame)."""
        k = self._k
        links, shapes, centres, radii, probes, caps, cap_r = [], [], [], [], [], [], []
        for i in range(p.getNumJoints(self.robot, **k)):
            sh = link_shapes(self.robot, i, k, self._link_name[i])
            if not sh:
                continue
            allp = np.vstack([s.points for s in sh])
            c = 0.5 * (allp.min(0) + allp.max(0))
            links.append(i)
            shapes.append(sh)
            centres.append(c)
            radii.append(np.linalg.norm(allp - c, axis=1).max())
            ends, r = bounding_capsule(allp)
            caps.append(ends)
            cap_r.append(r)
            probes.append(np.vstack([s.points for s in sh if s.source == 0]).mean(0))
        self._link_shapes = shapes
        self._col_links = np.array(links)
        self._col_link_list = [int(i) for i in links]
        self._col_centre = np.array(centres)
        self._col_radius = np.array(radii)
        self._cap_ends = np.array(caps)  # (m, 2, 3) COM frame
        self._cap_radius = np.array(cap_r)
        self._col_probe = np.array(probes)
        self._col_names = [self._link_name[i] for i in links]
        self._col_pos = {i: n for n, i in enumerate(links)}

    def _prepare_kinematics(self) -> None:
        """The tables of :func:`~toolkit.kernels.link_states` (the link states without PyBullet),
        kept only if they reproduce PyBullet's at the current configuration; and the links'
        exact shapes (:class:`~toolkit.robot.hulls.LinkHulls`)."""
        from ..kernels import link_states

        body, k = self._body, self._k
        self._hulls = LinkHulls(self._link_shapes)
        n = p.getNumJoints(body, **k)
        parent = np.empty(n, dtype=np.int64)
        frame, axis, inertial = np.zeros((n, 7)), np.zeros((n, 3)), np.zeros((n, 7))
        for i in range(n):
            inf = p.getJointInfo(body, i, **k)
            if inf[2] not in (p.JOINT_REVOLUTE, p.JOINT_FIXED) or inf[16] >= i:
                return  # (prismatic joints, links out of order: PyBullet's states only)
            parent[i] = inf[16]
            # getJointInfo reports the joint frame's orientation inverted
            frame[i, :3], frame[i, 3:6], frame[i, 6] = inf[14], -np.asarray(inf[15][:3]), inf[15][3]
            if inf[2] == p.JOINT_REVOLUTE:
                axis[i] = inf[13]
            st = p.getLinkState(body, i, **k)
            inertial[i, :3], inertial[i, 3:] = st[2], st[3]
        bp, bo = p.getBasePositionAndOrientation(body, **k)
        tables = (np.array(self._q_index, dtype=np.int64), parent, frame, axis, inertial, np.r_[bp, bo].astype(float))
        buf = np.empty((n, 7))
        link_states(self._q, *tables, buf)
        ref = np.array([s[0] + s[1] for s in p.getLinkStates(body, list(range(n)), **k)])
        # (a quaternion and its negative are the same rotation)
        dq = np.minimum(np.abs(buf[:, 3:] - ref[:, 3:]).max(axis=1), np.abs(buf[:, 3:] + ref[:, 3:]).max(axis=1)).max()
        if max(np.abs(buf[:, :3] - ref[:, :3]).max(), dq) < 1e-9:
            self._fk = (tables, buf)
            self._states = self._centres = None

    def _prepare_self_pairs(self) -> None:
        """Link pairs to check for self-collision (see the module docstring)."""
        groups = {i: self._group(i) for i in self._col_links}

        def parent_group(g: int) -> int:
            return -2 if g == -1 else self._group(self._parent[g])

        cand = []
        for a, b in itertools.combinations(self._col_links, 2):
            ga, gb = groups[a], groups[b]
            if ga == gb or parent_group(ga) == gb or parent_group(gb) == ga:
                continue
            cand.append((int(a), int(b)))
        # pairs already touching at the zero configuration are so by construction
        q0 = np.clip(np.zeros(self.model.n), self.model.lower, self.model.upper)
        self._set_q_raw(q0)
        keep, self.excluded_touching = [], []
        for a, b in cand:
            if p.getClosestPoints(self.robot, self.robot, 0.0, linkIndexA=a, linkIndexB=b, **self._k):
                self.excluded_touching.append((self._link_name[a], self._link_name[b]))
            else:
                keep.append((a, b))
        self.self_pairs = [(self._link_name[a], self._link_name[b]) for a, b in keep]
        self._pair_a = np.array([a for a, _ in keep], dtype=int)
        self._pair_b = np.array([b for _, b in keep], dtype=int)
        self._pair_a_list = self._pair_a.tolist()
        self._pair_b_list = self._pair_b.tolist()
        self._pair_pa = np.array([self._col_pos[a] for a in self._pair_a], dtype=int)
        self._pair_pb = np.array([self._col_pos[b] for b in self._pair_b], dtype=int)
        self._all_pairs = np.arange(len(keep), dtype=np.int64)
        self._no_pairs = np.empty(0, dtype=np.int64)
        self._no_box = (np.zeros(3), np.full(3, -1.0))  # (an empty box for screen_links)
        self._no_need = np.empty(0)
        self._pair_rsum = self._col_radius[self._pair_pa] + self._col_radius[self._pair_pb]
        self._limits: dict[float, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        palms = {s: self.model.palm_links[s] for s in SIDES}
        hand_links = {s: set() for s in SIDES}
        for i in self._col_links:
            name = self._link_name[i]
            s = self._side_of(name)
            if s is not None and (name in (palms[s], f"{s}_hand_support") or name[len(s) + 1 :].startswith("link_")):
                hand_links[s].add(int(i))
        # the margin is not applied inside a hand, nor to links two movable joints apart (the UR5
        # base and upper arm, forearm and wrist 2, wrist 1 and 3, adapter and thumb base sit 1-2 cm
        # apart in every configuration by design)
        self._pair_in_hand = np.array(
            [any(a in hand_links[s] and b in hand_links[s] for s in SIDES) or self._joint_hops(a, b) <= 2 for a, b in keep],
            dtype=bool,
        )

    # ------------------------------------------------------------------------------ state
    def _set_q_raw(self, q, lazy: bool = False) -> None:
        """Make ``q`` the configuration of the link states and of PyBullet.  ``lazy``: write it
        into PyBullet only when something asks PyBullet (:meth:`_flush`), so a state check that
        bounding volumes and exact shapes decide never pays the write."""
        q = np.array(q, dtype=float)
        if self._state_q is None or not np.array_equal(q, self._state_q):
            self._state_q = q
            self._states = self._centres = None
        self._pending = q
        if not lazy:
            self._flush()

    def _flush(self) -> None:
        """Write the pending configuration into PyBullet: the joints it changes, none when PyBullet
        holds it already (the IK check asks for the contact points, then the collisions, of one
        q).  After :meth:`forget_q` (physics steps move the joints) it writes every joint."""
        q = self._pending
        if q is None:
            return
        self._pending = None
        if self._written is None:
            p.resetJointStatesMultiDof(self._body, self._q_index, [[x] for x in q.tolist()], **self._k)
        else:
            ch = np.flatnonzero(q != self._written)
            if not len(ch):
                return
            p.resetJointStatesMultiDof(self._body, [self._q_index[i] for i in ch.tolist()],
                                       [[x] for x in q[ch].tolist()], **self._k)
        self._written = q

    def forget_q(self) -> None:
        """Say that the joints have moved outside :meth:`set_q` (physics steps): the link states
        are read from PyBullet, and the next ``set_q`` writes, whatever it was given."""
        self._written = self._pending = self._state_q = None
        self._states = self._centres = None

    def set_q(self, q) -> None:
        """Reset every movable joint to ``q``: (n,) rad in ``model.joint_names`` order."""
        self._take_q(q, "set_q", lazy=False)

    def _take_q(self, q, caller: str, lazy: bool) -> None:
        """Check ``q`` and make it the current configuration (:meth:`_set_q_raw`)."""
        q = np.asarray(q, dtype=float)
        if q.shape != (self.model.n,):
            raise InputError(f"{caller}: expected {self.model.n} joint values, got shape {q.shape}")
        self._open()
        self._set_q_raw(q, lazy=lazy)
        self._q = q.copy()

    @property
    def q(self) -> np.ndarray:
        return self._q.copy()

    def link_index(self, link: str) -> int:
        try:
            return self._link_index[link]
        except KeyError:
            raise InputError(f"unknown link {link!r}") from None

    def link_pose(self, link: str) -> tuple[np.ndarray, np.ndarray]:
        """World pose of a link's URDF frame at the current q: (position (3,), rotation (3,3))."""
        i = self.link_index(link)
        if i == -1:
            return np.zeros(3), np.eye(3)
        st = p.getLinkState(self.robot, i, computeForwardKinematics=True, **self._kw())
        return np.array(st[4]), np.array(p.getMatrixFromQuaternion(st[5])).reshape(3, 3)

    def contact_frames(self, q=None) -> dict[tuple[str, str], tuple[np.ndarray, np.ndarray]]:
        """{(side, finger): (position (3,), rotation (3,3))} of the fingertip contact frames
        (+z = outward pad normal), at ``q`` (or the current configuration)."""
        if q is not None:
            self.set_q(q)
        sts = p.getLinkStates(self.robot, self._contact_idx, computeForwardKinematics=True, **self._kw())
        pos = np.array([s[4] for s in sts])
        rot = _quat_to_mat(np.array([s[5] for s in sts]))
        return {key: (pos[i], rot[i]) for i, key in enumerate(self._contact_keys)}

    def contact_points(self, q=None) -> dict[tuple[str, str], np.ndarray]:
        """{(side, finger): (3,) world position} of the fingertip contact points at ``q``."""
        return {k: v[0] for k, v in self.contact_frames(q).items()}

    def _kw(self) -> dict:
        self.client
        return self._k

    @property
    def joint_indices(self) -> list[int]:
        """PyBullet joint index of each movable joint, in ``model.joint_names`` order."""
        return list(self._q_index)

    @property
    def dof_permutation(self) -> np.ndarray:
        """PyBullet's degree-of-freedom index (its order of movable joints, as in
        ``calculateJacobian``) of each joint in ``model.joint_names`` order."""
        return self._dof_perm.copy()

    def jacobian(self, link: str, q=None, local_point=(0.0, 0.0, 0.0)) -> np.ndarray:
        """(6, n) world-frame Jacobian [linear; angular] of ``local_point`` (link URDF frame, m) on
        ``link``, columns in ``model.joint_names`` order, at ``q`` (or the current configuration)."""
        if q is not None:
            self.set_q(q)
        i = self.link_index(link)
        st = p.getLinkState(self.robot, i, **self._kw())
        # calculateJacobian wants the point in the link's centre-of-mass frame
        r_in = np.array(p.getMatrixFromQuaternion(st[3])).reshape(3, 3)
        lp = r_in.T @ (np.asarray(local_point, dtype=float) - np.array(st[2]))
        qd = np.empty(self.model.n)
        qd[self._dof_perm] = self._q
        zeros = [0.0] * self.model.n
        jl, ja = p.calculateJacobian(self.robot, i, lp.tolist(), qd.tolist(), zeros, zeros, **self._k)
        j = np.vstack([np.asarray(jl), np.asarray(ja)])
        return j[:, self._dof_perm]

    # ------------------------------------------------------------------------------ object, support
    @property
    def touch_links(self) -> frozenset[str]:
        """Links of the used fingers of both hands allowed to touch the object."""
        return self.model.touch_links["right"] | self.model.touch_links["left"]

    def load_object(self, mesh, *, support: bool = True, interior: bool = True) -> int:
        """Place a ``trimesh.Trimesh`` (world coordinates, m) as a static exact (concave) mesh for
        collision queries; replaces any previous object.  ``support``: also put (or move) the
        table top under it (:meth:`add_support`).  ``interior``: build the occupancy grid that catches links
        entirely inside a closed mesh (skipped for a mesh that is not watertight)."""
        self.remove_object()
        v = np.asarray(mesh.vertices, dtype=float)
        f = np.asarray(mesh.faces, dtype=np.int64)
        if v.ndim != 2 or len(v) < 4 or len(f) < 4 or not np.all(np.isfinite(v)):
            raise InputError("load_object: the mesh needs at least 4 finite vertices and 4 faces")
        k = self._kw()
        shape = p.createCollisionShape(
            p.GEOM_MESH, vertices=v.tolist(), indices=f.ravel().tolist(), flags=p.GEOM_FORCE_CONCAVE_TRIMESH, **k
        )
        self.object_id = p.createMultiBody(baseMass=0, baseCollisionShapeIndex=shape, **k)
        self._object_mesh = mesh
        self._object_bounds = np.array(mesh.bounds, dtype=float)
        self._grid = InteriorGrid(mesh) if interior and mesh.is_watertight else None
        if support:
            self.add_support()
        return self.object_id

    def remove_object(self) -> None:
        for attr in ("object_id", "_dynamic_object"):
            bid = getattr(self, attr)
            if bid is not None and not self.closed:
                p.removeBody(bid, **self._k)
            setattr(self, attr, None)
        self._object_mesh = self._grid = self._object_bounds = self._sdf = None
        self._certify_need = {}

    def add_support(self, size=None, xy=None, top_z: float | None = None, description: Path | str = DESCRIPTION_FILE) -> int:
        """A box (table top) of ``size`` (3,) m whose top face is centred at ``xy`` (2,) and lies
        ``gap_m`` below the object's lowest point (or at ``top_z`` / the yaml ``top_z_m``).
        Defaults from the ``support:`` block of adars.yaml; replaces any previous support."""
        self.remove_support()
        spec = load_support(description)
        size = np.asarray(spec.size_m if size is None else size, dtype=float)
        xy = np.asarray(spec.xy_m if xy is None else xy, dtype=float)
        if size.shape != (3,) or np.any(size <= 0) or xy.shape != (2,):
            raise InputError(f"add_support: size must be 3 positive numbers and xy 2 numbers, got {size}, {xy}")
        if top_z is None:
            top_z = self._object_bounds[0, 2] - spec.gap_m if self._object_bounds is not None else spec.top_z_m
        k = self._kw()
        shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=(size / 2).tolist(), **k)
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=(size / 2).tolist(), rgbaColor=[0.55, 0.4, 0.3, 1], **k)
        centre = [float(xy[0]), float(xy[1]), float(top_z - size[2] / 2)]
        self.support_id = p.createMultiBody(0, shape, vis, basePosition=centre, **k)
        self.support_top_z = float(top_z)
        self._support_box = (np.array(centre), size / 2)
        return self.support_id

    def remove_support(self) -> None:
        if self.support_id is not None and not self.closed:
            p.removeBody(self.support_id, **self._k)
        self.support_id = None
        self.support_top_z = None

    def dynamic_object(self, mass: float = 0.5, **vhacd_args) -> int:
        """A dynamic body for the loaded object made of its convex decomposition (for execution
        with physics; slow the first time, cached per mesh).  Not used by collision queries."""
        if self._object_mesh is None:
            raise InputError("dynamic_object: no object loaded")
        if self._dynamic_object is not None:
            return self._dynamic_object
        parts = convex_decomposition(self._object_mesh, **vhacd_args)
        k = self._kw()
        mesh = self._object_mesh
        com = np.asarray(mesh.center_mass if mesh.is_watertight else mesh.centroid, dtype=float)
        # parts are in world coordinates: frame each shape at -com so the body origin is the com
        shapes = [
            p.createCollisionShape(p.GEOM_MESH, vertices=v.tolist(), collisionFramePosition=(-com).tolist(), **k)
            for v, _ in parts
        ]
        n = len(shapes) - 1
        body = p.createMultiBody(
            baseMass=mass / len(shapes), baseCollisionShapeIndex=shapes[0], basePosition=com.tolist(),
            linkMasses=[mass / len(shapes)] * n, linkCollisionShapeIndices=shapes[1:],
            linkVisualShapeIndices=[-1] * n, linkPositions=[[0.0, 0.0, 0.0]] * n,
            linkOrientations=[[0, 0, 0, 1]] * n, linkInertialFramePositions=[[0.0, 0.0, 0.0]] * n,
            linkInertialFrameOrientations=[[0, 0, 0, 1]] * n, linkParentIndices=[0] * n,
            linkJointTypes=[p.JOINT_FIXED] * n, linkJointAxis=[[0, 0, 1]] * n, **k,
        )
        self._dynamic_object = body
        return body

    # ------------------------------------------------------------------------------ collisions
    def _link_centres(self) -> np.ndarray:
        """(m, 3) world centres of the collision links' bounding spheres (cached until set_q)."""
        if self._centres is None:
            self._centres = self._link_points(self._col_centre)
        return self._centres

    def _link_states(self) -> np.ndarray:
        """(m, 7) the collision links' COM frames (position, quaternion xyzw) at the current q:
        by :func:`~toolkit.kernels.link_states`, or PyBullet's after :meth:`forget_q`; cached
        until the configuration changes."""
        a = self._states
        if a is None:
            if self._fk is not None and self._state_q is not None:
                from ..kernels import link_states

                tables, buf = self._fk
                link_states(self._state_q, *tables, buf)
                a = self._states = buf[self._col_links]
            else:
                sts = p.getLinkStates(self.robot, self._col_link_list, **self._kw())
                n = len(sts)
                a = self._states = np.fromiter(itertools.chain.from_iterable(s[0] + s[1] for s in sts), float, 7 * n).reshape(n, 7)
        return a

    def _link_points(self, local: np.ndarray) -> np.ndarray:
        """(m,3) world positions of one point per collision link, given in its COM frame."""
        from ..kernels import posed_points

        return posed_points(self._link_states(), local)

    def _pair_limits(self, margin: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per pair: distance threshold, squared centre distance under which the bounding
        spheres may be within it, and the capsules' limit (cached per margin)."""
        hit = self._limits.get(margin)
        if hit is None:
            thr = np.where(self._pair_in_hand, 0.0, margin)
            reach = np.maximum(self._pair_rsum + thr + SPHERE_SLACK_M, 0.0)
            hit = self._limits[margin] = (thr, reach**2, thr + SPHERE_SLACK_M)
            if len(self._limits) > 16:
                self._limits.pop(next(iter(self._limits)))
        return hit

    def self_collisions(self, margin: float = 0.0, first: bool = False, pairs: np.ndarray | None = None) -> list[Collision]:
        """Self-collisions at the current q: link pairs closer than ``margin`` (pairs inside one
        hand or two joints apart: closer than 0), each as Collision(link_a, link_b, distance).
        ``pairs``: only these indices into :attr:`self_pairs` (default: all)."""
        _, _, todo = self._screen((), float(margin), None, pairs)
        return self._exact_self(todo, float(margin), first)

    def _exact_self(self, todo: np.ndarray, margin: float, first: bool) -> list[Collision]:
        """The pairs ``todo`` (past their bounding volumes) that the links' exact shapes do not
        certify clear, queried in PyBullet: those closer than their threshold."""
        thr = self._pair_limits(margin)[0]
        if len(todo) and self._hulls is not None:
            todo = todo[~self._hulls.clear(self._states, self._pair_pa[todo], self._pair_pb[todo], thr[todo] + CERTIFY_EPS_M)]
        out: list[Collision] = []
        if not len(todo):
            return out
        body, k = self.robot, self._k
        for i in todo.tolist():
            a, b, t = self._pair_a_list[i], self._pair_b_list[i], float(thr[i])
            res = p.getClosestPoints(body, body, t if t > 0.0 else 0.0, linkIndexA=a, linkIndexB=b, **k)
            if res:
                d = min(r[8] for r in res)
                if d < t - TOUCH_TOL_M:
                    out.append(Collision(self._link_name[a], self._link_name[b], float(d)))
                    if first:
                        return out
        return out

    def _body_collisions(self, body: int, label: str, thresholds: dict[int, float], default: float, first: bool):
        query = max([default, *thresholds.values(), 0.0])
        res = p.getClosestPoints(self.robot, body, query, **self._kw())
        worst: dict[int, float] = {}
        for r in res:
            li, d = r[3], r[8]
            if d < thresholds.get(li, default) - TOUCH_TOL_M and d < worst.get(li, np.inf):
                worst[li] = d
                if first:
                    break
        return [Collision(self._link_name[li], label, float(d)) for li, d in sorted(worst.items())]

    def object_collisions(
        self, allowed_links: Iterable[str] = (), margin: float = 0.0, allowed_depth: float = ALLOWED_DEPTH_M,
        first: bool = False,
    ) -> list[Collision]:
        """Robot links against the object at the current q: every link must stay ``margin`` away,
        except ``allowed_links`` (e.g. :attr:`touch_links`), which may touch it and penetrate up to
        ``allowed_depth``.  Links entirely inside a closed object are reported with distance
        ``-inf``.  Empty when no object is loaded."""
        if self.object_id is None:
            return []
        allowed = {self.link_index(n) for n in allowed_links}
        thresholds = {i: -allowed_depth for i in allowed}
        out = self._body_collisions(self.object_id, OBJECT, thresholds, margin, first)
        if (out and first) or self._grid is None:
            return out
        # links wholly inside the object touch no triangle: look their probe points up
        probe = self._link_points(self._col_probe)
        lo, hi = self._object_bounds
        near = np.nonzero(np.all((probe >= lo) & (probe <= hi), axis=1))[0]
        if near.size:
            inside = near[self._grid.contains(probe[near])]
            seen = {c.a for c in out}
            for n in inside:
                name = self._col_names[n]
                if name not in seen and int(self._col_links[n]) not in allowed:
                    out.append(Collision(name, OBJECT, float("-inf")))
                    if first:
                        return out
        return out

    def support_collisions(self, margin: float = 0.0, first: bool = False) -> list[Collision]:
        """Robot links closer than ``margin`` to the support box at the current q."""
        if self.support_id is None:
            return []
        return self._body_collisions(self.support_id, SUPPORT, {}, margin, first)

    def collisions(self, q=None, allowed_object_links: Iterable[str] = (), margin: float = 0.0) -> list[Collision]:
        """Every offending pair (support, object, self) at ``q`` (or the current configuration)."""
        if q is not None:
            self.set_q(q)
        return (
            self.support_collisions(margin)
            + self.object_collisions(allowed_object_links, margin)
            + self.self_collisions(margin)
        )

    def in_collision(
        self, q, allowed_object_links: Iterable[str] = (), margin: float = 0.0, pairs: np.ndarray | None = None,
        support_margin: float | None = None,
    ) -> bool:
        """True when ``q`` collides with the support, the object or itself (stops at the first hit).

        ``margin``: links closer than this collide; ``support_margin``: the same against the
        support only (default ``margin``), e.g. a clearance from the table for paths that the
        arms follow with some tracking error, while the hands may come close to the object.
        ``pairs``: the self-collision pairs to check (indices into :attr:`self_pairs`, e.g.
        :meth:`moving_pairs`; default all).  The support and the object are queried only for
        the links that bounding spheres do not certify clear (:meth:`_certified`): the same
        answer, without PyBullet's mesh queries for a robot far from the object, and the self
        pairs that the links' exact shapes keep apart (:class:`~toolkit.robot.hulls.LinkHulls`)
        without writing ``q`` into PyBullet: it is written when an exact query needs it."""
        self._take_q(q, "in_collision", lazy=True)
        allowed = tuple(allowed_object_links)
        margin = float(margin)
        table = margin if support_margin is None else float(support_margin)
        sup_near, obj_near, todo = self._screen(allowed, margin, table, pairs)
        return bool(
            (not self._support_clear(sup_near, table) and self.support_collisions(table, first=True))
            or (not self._object_clear(obj_near, allowed, margin) and self.object_collisions(allowed, margin, first=True))
            or self._exact_self(todo, margin, first=True)
        )

    def _object_need(self, allowed: tuple[str, ...], margin: float) -> np.ndarray:
        """Per link: how far its bounding sphere's centre must stay from the object for the link
        to be clear (its radius, the threshold, a voxel of the interior grid, whose probes
        :meth:`object_collisions` also reads, and CERTIFY_EPS_M); cached per (allowed, margin)."""
        key = (allowed, margin)
        need = self._certify_need.get(key)
        if need is None:
            ok = np.isin(self._col_links, [self.link_index(n) for n in allowed])
            grid = self._grid.pitch if self._grid is not None else 0.0
            need = np.where(ok, -ALLOWED_DEPTH_M, margin + grid) + CERTIFY_EPS_M + self._col_radius
            if len(self._certify_need) > 16:
                self._certify_need.clear()
            self._certify_need[key] = need
        return need

    def _screen(self, allowed: tuple[str, ...], margin: float, table: float | None, pairs: np.ndarray | None):
        """The bounding-volume tests of a state check in one compiled pass
        (:func:`~toolkit.kernels.screen_links`): (links near the support, links near the
        object, self pairs near each other), the first two empty when ``table`` is None (no
        support or object tests) or there is no support or object; ``pairs`` indices into
        :attr:`self_pairs` (None: all)."""
        from ..kernels import screen_links

        states = self._link_states()
        _, reach2, caplim = self._pair_limits(margin)
        if table is not None and self.support_id is not None:
            c, h = self._support_box
        else:
            c, h = self._no_box
        need = self._object_need(allowed, margin) if table is not None and self.object_id is not None else self._no_need
        lo, hi = self._object_bounds if self._object_bounds is not None else self._no_box
        centre, sup, obj, todo = screen_links(
            states, self._col_centre, self._col_radius, self._cap_ends, self._cap_radius, c, h,
            float(table if table is not None else 0.0) + CERTIFY_EPS_M, lo, hi, need, self._pair_pa, self._pair_pb,
            reach2, caplim, self._all_pairs if pairs is None else np.asarray(pairs, dtype=np.int64))
        if self._centres is None:
            self._centres = centre
        return sup, obj, todo

    def _certified(self, allowed: tuple[str, ...], margin: float, support_margin: float | None = None) -> tuple[bool, bool]:
        """(support, object): True when every link is certified farther than its threshold
        (plus CERTIFY_EPS_M) from the support box (by its bounding sphere's largest per-axis
        gap, its capsule's, then its exact shapes), or from the object (by its sphere's gap to
        the object's bounding box, else the lower bound of its signed-distance grid).
        Conservative: True only where the exact queries find nothing."""
        table = margin if support_margin is None else support_margin
        sup_near, obj_near, _ = self._screen(allowed, margin, table, self._no_pairs)
        return self._support_clear(sup_near, table), self._object_clear(obj_near, allowed, margin)

    def _support_clear(self, near: np.ndarray, table: float) -> bool:
        """Whether the links ``near`` the support (by their capsules) are clear of it by their
        exact shapes."""
        if not len(near):
            return True
        c, h = self._support_box
        return self._hulls is not None and self._hulls.clear_of_box(self._states, near, c, h, table + CERTIFY_EPS_M)

    def _object_clear(self, near: np.ndarray, allowed: tuple[str, ...], margin: float) -> bool:
        """Whether the links ``near`` the object's bounding box are clear of it by its grid
        (coal's distance to the object's triangles would decide more, but costs more than
        PyBullet's query on meshes of thousands of faces)."""
        if not len(near):
            return True
        need = self._object_need(allowed, margin)
        return bool(np.all(self._object_sdf().lower_bound(self._link_centres()[near]) >= need[near]))

    def _object_sdf(self):
        if self._sdf is None:
            self._sdf = SignedDistance.from_mesh(self._object_mesh)
        return self._sdf

    def moving_pairs(self, joints: Iterable[int]) -> np.ndarray:
        """Indices into :attr:`self_pairs` of the pairs whose relative pose depends on at least
        one of ``joints`` (indices in ``model.joint_names`` order): with the other joints
        held, the rest keep the distance they have, so a check at one configuration decides
        them for all (the phalanges of a hand whose fingers are held, say)."""
        moving = frozenset(self._q_index[int(i)] for i in joints)
        hit = self._moving_pairs.get(moving)
        if hit is not None:
            return hit
        # a pair moves when one of the joints is on its path (see _path_joints)
        X = self._chains[:, sorted(moving)]
        keep = np.flatnonzero((X[self._pair_a] ^ X[self._pair_b]).any(axis=1))
        out = self._moving_pairs[moving] = keep.astype(int)
        out.flags.writeable = False
        return out

    # ------------------------------------------------------------------------------ picture
    def render(self, width: int = 640, height: int = 480, eye=(0.0, 1.9, 1.5), target=(0.0, 0.35, 0.45),
               up=(0.0, 0.0, 1.0), fov: float = 55.0) -> np.ndarray:
        """(height, width, 3) uint8 RGB from PyBullet's CPU renderer (load with visuals=True to
        see meshes)."""
        k = self._kw()
        view = p.computeViewMatrix(list(eye), list(target), list(up), **k)
        proj = p.computeProjectionMatrixFOV(fov, width / height, 0.02, 10.0, **k)
        img = p.getCameraImage(width, height, view, proj, renderer=p.ER_TINY_RENDERER, **k)
        rgba = np.reshape(np.asarray(img[2], dtype=np.uint8), (height, width, 4))
        return rgba[:, :, :3].copy()

    # ------------------------------------------------------------------------------ execution
    @property
    def object_mesh(self):
        """The loaded object's ``trimesh.Trimesh`` (world coordinates), or None."""
        return self._object_mesh

    def reset_dynamic_object(self) -> int:
        """Put the dynamic body (:meth:`dynamic_object`) back where the loaded object is (its
        origin at the centre of mass, world axes), at rest; returns its id."""
        if self._dynamic_object is None:
            raise InputError("reset_dynamic_object: no dynamic object (call dynamic_object first)")
        mesh = self._object_mesh
        com = np.asarray(mesh.center_mass if mesh.is_watertight else mesh.centroid, dtype=float)  # as dynamic_object
        k = self._kw()
        p.resetBasePositionAndOrientation(self._dynamic_object, com.tolist(), [0.0, 0.0, 0.0, 1.0], **k)
        p.resetBaseVelocity(self._dynamic_object, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], **k)
        return self._dynamic_object
