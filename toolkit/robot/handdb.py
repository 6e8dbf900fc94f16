"""A database of the hand's own fingertip triangles, for IK starts that fit the contacts.

Each finger's contact point and pad normal depend on its four joints only, in the palm
frame.  Sampling every used finger on its own and combining the samples gives a large
set of hand configurations for the price of a few thousand forward kinematics per finger.
Each configuration is described by features that do not change when the hand moves
rigidly: the triangle of its three contacts and the pad normals, in the triangle's own
frame.  A contact triplet is described the same way (pads facing into the surface), so
the nearest configurations in a k-d tree are the hand shapes that can touch it; the
palm pose that puts them there is a Kabsch fit.  A fixed grid of pre-shapes (which the
analytic solver also tries) fits few triplets: the database offers hand shapes close
to whatever triangle the contacts form.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from ..linalg import cross3
from .description import FINGERS

PER_FINGER = 3000  # forward-kinematics samples per finger
COMBINATIONS = 120_000  # (thumb, index, middle) combinations kept in the tree
NORMAL_WEIGHT_M = 0.03  # metres of feature distance per unit of pad-normal difference
D_MIN_M = 0.02  # fingertip contacts closer than this are not a precision grasp
D_MIN_INDEX_MIDDLE_M = 0.035  # index and middle side by side touch below this
#: k-d tree queries are approximate: each neighbour returned is within (1 + this) of the true
#: k-th nearest distance (0.5: nearly always the neighbours of an exact query, at less cost)
QUERY_EPS = 0.5


def triangle_features(P: np.ndarray, Z: np.ndarray) -> np.ndarray:
    """(m, 12) features of m triangles: P (m, 3, 3) contact points and Z (m, 3, 3) pad normals
    (rows thumb, index, middle).  Frame: origin at the thumb, x towards the index, z normal
    to the triangle; features (|ti|, middle x, middle y, the three normals in that frame
    times NORMAL_WEIGHT_M)."""
    t, i, m = P[:, 0], P[:, 1], P[:, 2]
    x = i - t
    dti = np.linalg.norm(x, axis=1)
    x = x / np.maximum(dti, 1e-12)[:, None]
    z = cross3(x, m - t)
    z = z / np.maximum(np.linalg.norm(z, axis=1), 1e-12)[:, None]
    y = cross3(z, x)
    F = np.stack([x, y, z], axis=1)  # (m, 3 axes, 3)
    mt = m - t
    mx, my = (F[:, 0] * mt).sum(axis=1), (F[:, 1] * mt).sum(axis=1)
    zn = np.einsum("mak,mfk->mfa", F, Z).reshape(len(P), 9)  # normals in the frame
    return np.column_stack([dti, mx, my, NORMAL_WEIGHT_M * zn])


@dataclass
class HandDatabase:
    """Hand configurations of one side: ``fingers`` (n, 12) joint values (thumb, index,
    middle; 4 each), ``points`` / ``pads`` (n, 3, 3) contact points and pad normals in
    the palm frame, and a k-d tree over their :func:`triangle_features`."""

    side: str
    fingers: np.ndarray
    points: np.ndarray
    pads: np.ndarray
    tree: object

    def nearest(self, points: np.ndarray, inward: np.ndarray, k: int = 12) -> tuple[np.ndarray, np.ndarray]:
        """(distances (k,), indices (k,)) of the configurations nearest to touching
        ``points`` (3, 3) with pads along ``inward`` (3, 3)."""
        f = triangle_features(points[None], inward[None])[0]
        d, ix = self.tree.query(f, k=min(k, len(self.fingers)), eps=QUERY_EPS)
        return np.atleast_1d(d), np.atleast_1d(ix)


@lru_cache(maxsize=4)
def hand_database(urdf: str, side: str, seed: int = 0) -> HandDatabase:
    """The database of ``side``: once per process, from the disk cache (:mod:`toolkit.diskcache`,
    keyed by the URDF's content, this module's source and the sampling's parameters) when it
    holds it.  The entry keeps the features too, and is memory-mapped: a query reads the
    few configurations it fits, and the tree reads the features."""
    from scipy.spatial import cKDTree

    from ..diskcache import file_hash, key, read_mapped, write_mapped
    from .urdf import resolved_urdf

    name = key("handdb", file_hash(resolved_urdf(urdf)), file_hash(__file__), side, seed, PER_FINGER, COMBINATIONS,
               D_MIN_M, D_MIN_INDEX_MIDDLE_M, FINGERS)
    hit = read_mapped("handdb", name, ("fingers", "points", "pads", "features"))
    if hit is None:
        hit = _sample_database(urdf, side, seed)
        hit["features"] = triangle_features(hit["points"], hit["pads"])
        write_mapped("handdb", name, **hit)
    return HandDatabase(side, hit["fingers"], hit["points"], hit["pads"], cKDTree(np.asarray(hit["features"])))


def _sample_database(urdf: str, side: str, seed: int) -> dict[str, np.ndarray]:
    """The configurations of the database (module docstring): fingers, points, pads."""
    from .kinematics import load_kinematics

    kin = load_kinematics(urdf)
    rng = np.random.default_rng(seed)
    q = kin.clip(np.zeros(kin.nq))
    palm = kin.palm_frames[side]
    per = {}
    for f in FINGERS:
        dofs = kin.finger_dofs[(side, f)]
        lo, hi = kin.lower[dofs], kin.upper[dofs]
        # the fingers flex, they do not bend backwards: sample the flexion joints from 0
        lo = np.where(np.arange(4) > 0, np.maximum(lo, 0.0), lo) if f != "thumb" else lo
        J = lo + rng.random((PER_FINGER, 4)) * (hi - lo)
        pts, zs = np.empty((PER_FINGER, 3)), np.empty((PER_FINGER, 3))
        fid = kin.frames[(side, f)]
        for n in range(PER_FINGER):
            q[dofs] = J[n]
            kin.update(q)
            Pp, Rp = kin.frame_pose(palm)
            p, R = kin.frame_pose(fid)
            pts[n] = Rp.T @ (p - Pp)
            zs[n] = Rp.T @ R[:, 2]
        q[dofs] = 0.0
        per[f] = (J, pts, zs)
    n = COMBINATIONS * 2
    pick = [rng.integers(PER_FINGER, size=n) for _ in FINGERS]
    P = np.stack([per[f][1][k] for f, k in zip(FINGERS, pick)], axis=1)
    Z = np.stack([per[f][2][k] for f, k in zip(FINGERS, pick)], axis=1)
    d = lambda a, b: np.linalg.norm(P[:, a] - P[:, b], axis=1)  # noqa: E731
    ok = (d(0, 1) >= D_MIN_M) & (d(0, 2) >= D_MIN_M) & (d(1, 2) >= D_MIN_INDEX_MIDDLE_M)
    keep = np.flatnonzero(ok)[:COMBINATIONS]
    fingers = np.concatenate([per[f][0][k[keep]] for f, k in zip(FINGERS, pick)], axis=1)
    return {"fingers": fingers, "points": P[keep], "pads": Z[keep]}
