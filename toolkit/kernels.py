"""Compiled inner loops (numba): the signed-distance lookup, the IK's clearance rows and the
self-collision check's capsule test.

An IK call evaluates its residual hundreds of times, and each evaluation reads the object's
distance grid at up to 1,400 hand and wrist spheres; in numpy those reads are a few dozen
small-array operations, dominated by their overhead.  Here each is one pass over the
points.  The arithmetic is the numpy formulation's, term by term, so the answers agree to
rounding (the tests compare them with an independent trilinear reading and finite
differences).

Compiled on first use and cached on disk (``cache=True``), so a new process pays the
compilation once per machine, not per query.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def _read(values, lo, pitch, x, y, z, grad):
    """Trilinear distance at (x, y, z) and its gradient into ``grad`` (3,); outside the grid the
    distance grows with the distance to the grid's box and the gradient points away from it."""
    nx, ny, nz = values.shape
    g0 = (x - lo[0]) / pitch
    g1 = (y - lo[1]) / pitch
    g2 = (z - lo[2]) / pitch
    c0 = min(max(g0, 0.0), nx - 1 - 1e-9)
    c1 = min(max(g1, 0.0), ny - 1 - 1e-9)
    c2 = min(max(g2, 0.0), nz - 1 - 1e-9)
    i = int(np.floor(c0))
    j = int(np.floor(c1))
    k = int(np.floor(c2))
    fx, fy, fz = c0 - i, c1 - j, c2 - k
    v000, v001 = values[i, j, k], values[i, j, k + 1]
    v010, v011 = values[i, j + 1, k], values[i, j + 1, k + 1]
    v100, v101 = values[i + 1, j, k], values[i + 1, j, k + 1]
    v110, v111 = values[i + 1, j + 1, k], values[i + 1, j + 1, k + 1]
    # along x: (y, z) corners
    x00 = v000 * (1 - fx) + v100 * fx
    x01 = v001 * (1 - fx) + v101 * fx
    x10 = v010 * (1 - fx) + v110 * fx
    x11 = v011 * (1 - fx) + v111 * fx
    # along y: z corners
    xy0 = x00 * (1 - fy) + x10 * fy
    xy1 = x01 * (1 - fy) + x11 * fy
    d = xy0 * (1 - fz) + xy1 * fz
    dx0 = (v100 - v000) * (1 - fy) + (v110 - v010) * fy
    dx1 = (v101 - v001) * (1 - fy) + (v111 - v011) * fy
    grad[0] = (dx0 * (1 - fz) + dx1 * fz) / pitch
    dy0 = x10 - x00
    dy1 = x11 - x01
    grad[1] = (dy0 * (1 - fz) + dy1 * fz) / pitch
    grad[2] = (xy1 - xy0) / pitch
    o0, o1, o2 = g0 - c0, g1 - c1, g2 - c2
    far = np.sqrt(o0 * o0 + o1 * o1 + o2 * o2)
    if far > 0:
        d += far * pitch
        grad[0], grad[1], grad[2] = o0 / far, o1 / far, o2 / far
    return d


@njit(cache=True, nogil=True)
def sdf_query(values, lo, pitch, pts):
    """(distance (m,), gradient (m, 3)) of the grid ``values`` at ``pts`` (m, 3)."""
    m = pts.shape[0]
    d = np.empty(m)
    grad = np.empty((m, 3))
    for n in range(m):
        d[n] = _read(values, lo, pitch, pts[n, 0], pts[n, 1], pts[n, 2], grad[n])
    return d, grad


@njit(cache=True, nogil=True)
def _depth(spheres, s, cx, cy, cz, values, params, g):
    """How far sphere ``s`` (a row of the sphere table below), centred at (cx, cy, cz), is inside
    its clearance (>= 0; 0 when clear): the object's or the table's depth, whichever is larger
    (the object's on a tie), its outward direction left in ``g`` when > 0."""
    p = 0.0
    if params[1] > 0 and spheres[s, 5] > 0:
        d = spheres[s, 4] - _read(values, params[4:7], params[7], cx, cy, cz, g)
        if d > 0:
            p = d
    if params[3] > 0:
        d = spheres[s, 3] + params[0] - (cz - params[2])
        if d > p:
            p = d
            g[0], g[1], g[2] = 0.0, 0.0, 1.0
    return p


@njit(cache=True, nogil=True)
def clearance_rows(M, spheres, bounds, values, params):
    """The spheres in violation with the links at poses ``M`` (l, 4, 4): their indices, how far
    inside their clearance (> 0), and the derivative of that depth by the twist of the sphere's
    link (m, 6: linear, angular; with the distance's gradient d pointing out, the lever l from
    the link origin to the centre: -d and d x l).

    ``spheres`` (m, 7; few arguments: numba's dispatcher checks each one's type on every
    call): centre in its link's frame, radius, the distance it needs from the object,
    whether the object counts for it (0 exempts it), its link's index.  ``bounds``
    (l, 4): per link a bounding sphere (centre in the link frame, radius): the spheres of a
    link whose bounding sphere keeps its clearance from the object and the table are
    skipped.  ``values``: the object's distance grid; ``params``: clearance, has an object
    (0/1), table top z, has a table (0/1), the grid's origin (3) and pitch.  A sphere's
    violation is the object's or the table's, whichever is larger."""
    clearance = params[0]
    has_sdf = params[1] > 0
    table_z = params[2]
    has_table = params[3] > 0
    lo = params[4:7]
    pitch = params[7]
    bound_c = bounds[:, :3]
    n_links = M.shape[0]
    near = np.zeros(n_links, dtype=np.bool_)
    g = np.empty(3)
    for li in range(n_links):
        bx = M[li, 0, 0] * bound_c[li, 0] + M[li, 0, 1] * bound_c[li, 1] + M[li, 0, 2] * bound_c[li, 2] + M[li, 0, 3]
        by = M[li, 1, 0] * bound_c[li, 0] + M[li, 1, 1] * bound_c[li, 1] + M[li, 1, 2] * bound_c[li, 2] + M[li, 1, 3]
        bz = M[li, 2, 0] * bound_c[li, 0] + M[li, 2, 1] * bound_c[li, 1] + M[li, 2, 2] * bound_c[li, 2] + M[li, 2, 3]
        need = bounds[li, 3] + clearance
        if has_sdf and _read(values, lo, pitch, bx, by, bz, g) < need:
            near[li] = True
        if has_table and bz - table_z < need:
            near[li] = True
    m = spheres.shape[0]
    rows = np.empty(m, dtype=np.int64)
    pen = np.empty(m)
    A = np.empty((m, 6))
    count = 0
    for s in range(m):
        li = int(spheres[s, 6])
        if not near[li]:
            continue
        sx, sy, sz = spheres[s, 0], spheres[s, 1], spheres[s, 2]
        cx = M[li, 0, 0] * sx + M[li, 0, 1] * sy + M[li, 0, 2] * sz + M[li, 0, 3]
        cy = M[li, 1, 0] * sx + M[li, 1, 1] * sy + M[li, 1, 2] * sz + M[li, 1, 3]
        cz = M[li, 2, 0] * sx + M[li, 2, 1] * sy + M[li, 2, 2] * sz + M[li, 2, 3]
        p = _depth(spheres, s, cx, cy, cz, values, params, g)
        if p > 0:
            d0, d1, d2 = g[0], g[1], g[2]
            rows[count] = s
            pen[count] = p
            lx, ly, lz = cx - M[li, 0, 3], cy - M[li, 1, 3], cz - M[li, 2, 3]
            A[count, 0], A[count, 1], A[count, 2] = -d0, -d1, -d2
            A[count, 3] = d1 * lz - d2 * ly
            A[count, 4] = d2 * lx - d0 * lz
            A[count, 5] = d0 * ly - d1 * lx
            count += 1
    return rows[:count], pen[:count], A[:count]


@njit(cache=True, nogil=True)
def deepest_violation(R, t, spheres, values, params):
    """(m,) per pose (``R`` (m, 3, 3), ``t`` (m, 3)): the deepest violation (>= 0) of the
    spheres ``spheres`` (rows as :func:`clearance_rows`'s, centres in the posed frame; the
    link column is not read), against the object and the table, with the same ``values``
    and ``params``."""
    m = R.shape[0]
    out = np.zeros(m)
    g = np.empty(3)
    for n in range(m):
        worst = 0.0
        for s in range(spheres.shape[0]):
            sx, sy, sz = spheres[s, 0], spheres[s, 1], spheres[s, 2]
            cx = R[n, 0, 0] * sx + R[n, 0, 1] * sy + R[n, 0, 2] * sz + t[n, 0]
            cy = R[n, 1, 0] * sx + R[n, 1, 1] * sy + R[n, 1, 2] * sz + t[n, 1]
            cz = R[n, 2, 0] * sx + R[n, 2, 1] * sy + R[n, 2, 2] * sz + t[n, 2]
            worst = max(worst, _depth(spheres, s, cx, cy, cz, values, params, g))
        out[n] = worst
    return out


@njit(cache=True, nogil=True)
def _posed(states, local, n, e, out):
    """Point ``local[n, e]`` (COM frame of link n) in the world, into ``out`` (3,): the link's
    COM position ``states[n, :3]`` and quaternion ``states[n, 3:7]`` (x, y, z, w)."""
    vx, vy, vz = local[n, e, 0], local[n, e, 1], local[n, e, 2]
    qx, qy, qz, qw = states[n, 3], states[n, 4], states[n, 5], states[n, 6]
    tx, ty, tz = 2.0 * (qy * vz - qz * vy), 2.0 * (qz * vx - qx * vz), 2.0 * (qx * vy - qy * vx)
    out[0] = states[n, 0] + vx + qw * tx + (qy * tz - qz * ty)
    out[1] = states[n, 1] + vy + qw * ty + (qz * tx - qx * tz)
    out[2] = states[n, 2] + vz + qw * tz + (qx * ty - qy * tx)


@njit(cache=True, nogil=True)
def _segment_distance(p1, q1, p2, q2):
    """Distance between the segments p1-q1 and p2-q2 (Ericson, Real-Time Collision Detection,
    5.1.9: the closest points' parameters, clamped to the segments)."""
    d1 = q1 - p1
    d2 = q2 - p2
    r = p1 - p2
    a = d1 @ d1
    e = d2 @ d2
    f = d2 @ r
    eps = 1e-12
    if a <= eps and e <= eps:
        s = t = 0.0
    elif a <= eps:
        s = 0.0
        t = min(max(f / e, 0.0), 1.0)
    else:
        c = d1 @ r
        if e <= eps:
            t = 0.0
            s = min(max(-c / a, 0.0), 1.0)
        else:
            b = d1 @ d2
            den = a * e - b * b
            s = min(max((b * f - c * e) / den, 0.0), 1.0) if den > eps else 0.0
            t = (b * s + f) / e
            if t < 0.0:
                t = 0.0
                s = min(max(-c / a, 0.0), 1.0)
            elif t > 1.0:
                t = 1.0
                s = min(max((b - c) / a, 0.0), 1.0)
    d = (p1 + d1 * s) - (p2 + d2 * t)
    return np.sqrt(d @ d)


@njit(cache=True, nogil=True)
def capsules_near(states, ends, radii, pa, pb, limit):
    """(k,) bool: for each pair k of links ``pa[k]``, ``pb[k]``, whether their capsules (the
    segment ``ends[n]`` (2, 3), COM frame, swept by ``radii[n]``) are closer than ``limit[k]``,
    the links posed by ``states`` (m, 7) as :func:`_posed` reads them."""
    k = pa.shape[0]
    out = np.empty(k, dtype=np.bool_)
    a0, a1, b0, b1 = np.empty(3), np.empty(3), np.empty(3), np.empty(3)
    for n in range(k):
        i, j = pa[n], pb[n]
        _posed(states, ends, i, 0, a0)
        _posed(states, ends, i, 1, a1)
        _posed(states, ends, j, 0, b0)
        _posed(states, ends, j, 1, b1)
        out[n] = _segment_distance(a0, a1, b0, b1) - radii[i] - radii[j] < limit[n]
    return out


__all__ = ["capsules_near", "clearance_rows", "deepest_violation", "sdf_query"]
