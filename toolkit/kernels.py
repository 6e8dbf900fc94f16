"""Compiled inner loops (numba): the signed-distance lookup, the IK's clearance rows, the
self-collision check's capsule test and the collision links' forward kinematics.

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


@njit(cache=True, nogil=True, inline="always")
def _rotate(qx, qy, qz, qw, vx, vy, vz):
    """The vector (vx, vy, vz) turned by the unit quaternion (qx, qy, qz, qw)."""
    tx, ty, tz = 2.0 * (qy * vz - qz * vy), 2.0 * (qz * vx - qx * vz), 2.0 * (qx * vy - qy * vx)
    return vx + qw * tx + (qy * tz - qz * ty), vy + qw * ty + (qz * tx - qx * tz), vz + qw * tz + (qx * ty - qy * tx)


@njit(cache=True, nogil=True)
def _qmul(a, b, out):
    """Quaternion product ``a * b`` (x, y, z, w) into ``out`` (4,)."""
    ax, ay, az, aw = a[0], a[1], a[2], a[3]
    bx, by, bz, bw = b[0], b[1], b[2], b[3]
    out[0] = aw * bx + ax * bw + ay * bz - az * by
    out[1] = aw * by - ax * bz + ay * bw + az * bx
    out[2] = aw * bz + ax * by - ay * bx + az * bw
    out[3] = aw * bw - ax * bx - ay * by - az * bz


@njit(cache=True, nogil=True)
def link_states(q, joint_link, parent, frame, axis, inertial, base, out):
    """Forward kinematics of a PyBullet multibody as ``getLinkStates`` reports it: into ``out``
    (n, 7) each link's centre-of-mass frame (position, quaternion x, y, z, w).

    ``q`` (k,): the movable joints' values, ``joint_link`` (k,) the link each one moves; per
    link (in index order, parents first): ``parent`` (-1: the base), ``frame`` (n, 7) the
    joint frame in the parent's centre-of-mass frame, ``axis`` (n, 3) the joint axis (zero
    for a fixed joint), ``inertial`` (n, 7) the centre-of-mass frame in the link frame;
    ``base`` (7,) the base's centre-of-mass frame in the world."""
    n = parent.shape[0]
    angle = np.zeros(n)
    for j in range(q.shape[0]):
        angle[joint_link[j]] = q[j]
    par = np.empty(7)
    jq = np.empty(4)
    r = np.empty(4)
    lq = np.empty(4)
    for i in range(n):
        if parent[i] < 0:
            par[:] = base
        else:
            par[:] = out[parent[i]]
        # the joint frame's origin and orientation, then the joint's rotation about its axis
        dx, dy, dz = _rotate(par[3], par[4], par[5], par[6], frame[i, 0], frame[i, 1], frame[i, 2])
        ox, oy, oz = par[0] + dx, par[1] + dy, par[2] + dz
        _qmul(par[3:7], frame[i, 3:7], jq)
        h = 0.5 * angle[i]
        s = np.sin(h)
        r[0], r[1], r[2], r[3] = axis[i, 0] * s, axis[i, 1] * s, axis[i, 2] * s, np.cos(h)
        _qmul(jq, r, lq)
        # the centre of mass in the link frame
        dx, dy, dz = _rotate(lq[0], lq[1], lq[2], lq[3], inertial[i, 0], inertial[i, 1], inertial[i, 2])
        out[i, 0], out[i, 1], out[i, 2] = ox + dx, oy + dy, oz + dz
        _qmul(lq, inertial[i, 3:7], out[i, 3:7])


@njit(cache=True, nogil=True)
def posed_points(states, local):
    """(m, 3): point ``local[n]`` (centre-of-mass frame of link n) in the world, each link
    posed by ``states`` (m, 7) as :func:`_posed_at` reads them."""
    m = states.shape[0]
    out = np.empty((m, 3))
    for n in range(m):
        _posed_at(states, n, local[n], out[n])
    return out


@njit(cache=True, nogil=True)
def screen_links(states, centre_local, radius, ends, cap_radius, sup_c, sup_h, sup_lim, obj_lo, obj_hi, obj_need,
                 pa, pb, reach2, cap_lim, pairs):
    """One pass of a state check's bounding-volume tests, links posed by ``states`` (m, 7).

    Returns (centres (m, 3) of the links' bounding spheres (``centre_local``, ``radius``), the
    links whose sphere and then capsule (``ends``, ``cap_radius``) come within ``sup_lim`` of
    the world-aligned support box ``sup_c``, ``sup_h`` (none when ``sup_h[0] < 0``), the links
    whose sphere comes within ``obj_need[n]`` of the object's bounding box ``obj_lo``,
    ``obj_hi`` (none when ``obj_need`` is empty), and the self pairs of ``pairs`` (indices
    into ``pa``, ``pb``) whose spheres' centres are closer than ``sqrt(reach2)`` and whose
    capsules are closer than ``cap_lim``)."""
    m = states.shape[0]
    c = np.empty((m, 3))
    for n in range(m):
        _posed_at(states, n, centre_local[n], c[n])
    a, b, a1, b1 = np.empty(3), np.empty(3), np.empty(3), np.empty(3)
    sup = np.empty(m, dtype=np.int64)
    ns = 0
    if sup_h[0] >= 0.0:
        for n in range(m):
            g = -np.inf
            for k in range(3):
                g = max(g, abs(c[n, k] - sup_c[k]) - sup_h[k])
            if g - radius[n] >= sup_lim:
                continue
            if _capsule_box_gap(states, n, ends[n], cap_radius[n], sup_c, sup_h, a, b) < sup_lim:
                sup[ns] = n
                ns += 1
    obj = np.empty(m, dtype=np.int64)
    no = 0
    if obj_need.shape[0] == m:
        for n in range(m):
            g = -np.inf
            for k in range(3):
                g = max(g, obj_lo[k] - c[n, k], c[n, k] - obj_hi[k])
            if g < obj_need[n]:
                obj[no] = n
                no += 1
    todo = np.empty(pairs.shape[0], dtype=np.int64)
    nt = 0
    for j in range(pairs.shape[0]):
        i = pairs[j]
        x, y = pa[i], pb[i]
        d2 = (c[x, 0] - c[y, 0]) ** 2 + (c[x, 1] - c[y, 1]) ** 2 + (c[x, 2] - c[y, 2]) ** 2
        if d2 >= reach2[i]:
            continue
        _posed_at(states, x, ends[x, 0], a)
        _posed_at(states, x, ends[x, 1], a1)
        _posed_at(states, y, ends[y, 0], b)
        _posed_at(states, y, ends[y, 1], b1)
        if _segment_distance(a, a1, b, b1) - cap_radius[x] - cap_radius[y] < cap_lim[i]:
            todo[nt] = i
            nt += 1
    return c, sup[:ns], obj[:no], todo[:nt]


@njit(cache=True, nogil=True)
def sdf_lower_bound(values, outer, lo, pitch, pad, slack, pts):
    """:meth:`toolkit.mesh.SignedDistance.lower_bound` term by term: (m,) per point of ``pts``
    (m, 3), at its nearest node of the grid ``values`` (``lo``, ``pitch``), the distance to the
    nearest occupied cell's node ``outer`` (signed values where it is 0; ``outer`` of shape
    (0, 0, 0): ``values`` stand in) less the distance to that node and ``slack``; off the
    grid, the distance to its box plus ``pad``."""
    m = pts.shape[0]
    out = np.empty(m)
    inv = 1.0 / pitch
    has_outer = outer.shape[0] > 0
    node = np.empty(3, dtype=np.int64)
    for n in range(m):
        off = False
        dd = 0.0
        gap = 0.0
        for k in range(3):
            g = np.rint((pts[n, k] - lo[k]) * inv)
            hi = values.shape[k] - 1
            gc = min(max(g, 0.0), float(hi))
            if g != gc:
                off = True
            node[k] = int(gc)
            dv = pts[n, k] - (lo[k] + gc * pitch)
            dd += dv * dv
            e = max(max(lo[k] - pts[n, k], pts[n, k] - (lo[k] + hi * pitch)), 0.0)
            gap += e * e
        if off:
            out[n] = np.sqrt(gap) + pad
            continue
        d = values[node[0], node[1], node[2]]
        if has_outer:
            o = outer[node[0], node[1], node[2]]
            d = o if o > 0 else min(d, 0.0)
        out[n] = d - np.sqrt(dd) - slack
    return out


@njit(cache=True, nogil=True)
def capsules_box_gap(states, ends, radii, centre, half):
    """(m,) per link: a lower bound of the distance from its capsule (``ends`` (m, 2, 3), COM
    frame, ``radii`` (m,)), posed by ``states``, to the world-aligned box ``centre``, ``half``
    (half extents): the largest per-axis gap between the segment's and the box's intervals,
    less the radius."""
    m = states.shape[0]
    out = np.empty(m)
    a, b = np.empty(3), np.empty(3)
    for n in range(m):
        out[n] = _capsule_box_gap(states, n, ends[n], radii[n], centre, half, a, b)
    return out


@njit(cache=True, nogil=True)
def _capsule_box_gap(states, n, ends, radius, centre, half, a, b):
    """The largest per-axis gap between link n's capsule (``ends`` (2, 3) in its COM frame,
    ``radius``) and the world-aligned box ``centre``, ``half``, less the radius: a lower bound
    of their distance (``a``, ``b``: (3,) scratch)."""
    _posed_at(states, n, ends[0], a)
    _posed_at(states, n, ends[1], b)
    g = -np.inf
    for k in range(3):
        lo, hi = min(a[k], b[k]), max(a[k], b[k])
        g = max(g, centre[k] - half[k] - hi, lo - centre[k] - half[k])
    return g - radius


@njit(cache=True, nogil=True)
def near_shape_pairs(states, link_of, first, ends, radii, slack, pa, pb, limit):
    """The shape pairs of link pairs ``pa[k]``, ``pb[k]`` whose bounding capsules are closer
    than ``limit[k]`` plus the two shapes' ``slack``: (owner k, shape a, shape b) arrays, link
    pair by link pair.  Link n's shapes are ``first[n]`` to ``first[n + 1]``, each with its
    capsule (``ends`` (s, 2, 3) in its link's COM frame, ``radii``) on link ``link_of``."""
    total = 0
    for k in range(pa.shape[0]):
        total += (first[pa[k] + 1] - first[pa[k]]) * (first[pb[k] + 1] - first[pb[k]])
    owner = np.empty(total, dtype=np.int64)
    sa = np.empty(total, dtype=np.int64)
    sb = np.empty(total, dtype=np.int64)
    a0, a1, b0, b1 = np.empty(3), np.empty(3), np.empty(3), np.empty(3)
    count = 0
    for k in range(pa.shape[0]):
        for x in range(first[pa[k]], first[pa[k] + 1]):
            _posed_at(states, link_of[x], ends[x, 0], a0)
            _posed_at(states, link_of[x], ends[x, 1], a1)
            for y in range(first[pb[k]], first[pb[k] + 1]):
                _posed_at(states, link_of[y], ends[y, 0], b0)
                _posed_at(states, link_of[y], ends[y, 1], b1)
                if _segment_distance(a0, a1, b0, b1) - radii[x] - radii[y] < limit[k] + slack[x] + slack[y]:
                    owner[count], sa[count], sb[count] = k, x, y
                    count += 1
    return owner[:count], sa[:count], sb[:count]


@njit(cache=True, nogil=True)
def _posed_at(states, n, v, out):
    """Point ``v`` (3,) of link n's COM frame in the world, into ``out``."""
    dx, dy, dz = _rotate(states[n, 3], states[n, 4], states[n, 5], states[n, 6], v[0], v[1], v[2])
    out[0], out[1], out[2] = states[n, 0] + dx, states[n, 1] + dy, states[n, 2] + dz


@njit(cache=True, nogil=True)
def posed_frames(states, link_of, R, t, which):
    """(k, 3, 3) rotations and (k, 3) positions in the world of the frames ``which`` (k,),
    frame s given in the centre-of-mass frame of link ``link_of[s]`` by ``R[s]``, ``t[s]``, the
    links posed by ``states`` as :func:`_posed_at` reads them."""
    k = which.shape[0]
    out_R = np.empty((k, 3, 3))
    out_t = np.empty((k, 3))
    L = np.empty((3, 3))
    for j in range(k):
        s = which[j]
        n = link_of[s]
        x, y, z, w = states[n, 3], states[n, 4], states[n, 5], states[n, 6]
        L[0, 0], L[0, 1], L[0, 2] = 1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)
        L[1, 0], L[1, 1], L[1, 2] = 2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)
        L[2, 0], L[2, 1], L[2, 2] = 2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)
        for a in range(3):
            out_t[j, a] = states[n, a] + L[a, 0] * t[s, 0] + L[a, 1] * t[s, 1] + L[a, 2] * t[s, 2]
            for b in range(3):
                out_R[j, a, b] = L[a, 0] * R[s, 0, b] + L[a, 1] * R[s, 1, b] + L[a, 2] * R[s, 2, b]
    return out_R, out_t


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


__all__ = [
    "capsules_box_gap", "clearance_rows", "deepest_violation", "link_states", "near_shape_pairs",
    "posed_frames", "posed_points", "screen_links", "sdf_lower_bound", "sdf_query",
]
