"""Joint-space paths: length, straight-line subdivision, and the fine Cartesian re-check.

A path is a ``(k, n)`` array of waypoints joined by straight joint-space segments.
Two step measures are used, both documented where they apply:

* **joint step** (planning): the max-norm ``max_i |q_i - q'_i|`` in radians, so that no
  single joint moves more than the step between two checked configurations;
* **Cartesian step** (re-check): ``displacement(q, q')``, the largest distance in metres
  that any robot link moves between two configurations, as the caller measures it.

Interpolation (:func:`lerp`) is exact at both ends and for joints that do not move, so
a configuration between two within the limits is within the limits too.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from functools import lru_cache
from typing import NamedTuple

import numpy as np

Displacement = Callable[[np.ndarray, np.ndarray], float]
Validity = Callable[[np.ndarray], bool]

#: densify stops splitting (and raises) below this joint step: the displacement
#: function is not shrinking with the joint motion, so no subdivision can satisfy it
MIN_JOINT_STEP_RAD = 1e-7
#: relative slack on max_step_m, so that rounding does not split uniform pieces again
STEP_RTOL = 1e-9
#: where uniform pieces are too long, each step aims at this fraction of max_step_m
PROPORTIONAL_TARGET = 0.95


def path_length(waypoints: np.ndarray) -> float:
    """Sum of the Euclidean (L2) joint-space lengths of the segments, in radians."""
    w = np.asarray(waypoints, dtype=float)
    if len(w) < 2:
        return 0.0
    return float(np.linalg.norm(np.diff(w, axis=0), axis=1).sum())


def joint_steps(a: np.ndarray, b: np.ndarray, step_rad: float) -> int:
    """Pieces a straight segment needs so that no joint moves more than ``step_rad`` per piece
    (max-norm); 0 when ``a == b``."""
    return int(math.ceil(float(np.max(np.abs(b - a), initial=0.0)) / step_rad - 1e-12))


def lerp(a: np.ndarray, b: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Configurations ``a + t (b - a)`` for the fractions ``t`` (m,): shape (m, n).

    Exact where it matters for joint limits: ``t = 0`` gives ``a`` and ``t = 1`` gives
    ``b`` bit for bit, a joint with ``a_i == b_i`` stays exactly there, and no value
    leaves ``[min(a_i, b_i), max(a_i, b_i)]`` by rounding."""
    t = np.asarray(t, dtype=float)
    q = a + t[:, None] * (b - a)
    np.clip(q, np.minimum(a, b), np.maximum(a, b), out=q)
    q[t == 1.0] = b
    return q


def segment_fractions(k: int) -> np.ndarray:
    """Fractions ``1/k, 2/k, ..., 1`` (path order) of a segment cut into ``k`` pieces."""
    return np.arange(1, k + 1, dtype=float) / k


@lru_cache(maxsize=4096)
def _bisection_order(k: int) -> np.ndarray:
    order = [k - 1]  # the end state first (OMPL's discrete motion validator does the same)
    queue = [(0, k)]  # intervals of piece ends (0 = the segment's start, checked elsewhere)
    head = 0
    while head < len(queue):
        lo, hi = queue[head]
        head += 1
        if hi - lo < 2:
            continue
        mid = (lo + hi) // 2
        order.append(mid - 1)
        queue.append((lo, mid))
        queue.append((mid, hi))
    out = np.array(order, dtype=np.intp)
    out.flags.writeable = False
    return out


def bisection_order(k: int) -> np.ndarray:
    """Indices ``0..k-1`` of the ``k`` states after a segment's start (state ``i`` at
    fraction ``(i + 1) / k``), ordered end first, then midpoints breadth first: a blocked
    segment is usually found after a few checks instead of after half of them."""
    return _bisection_order(int(k))


@lru_cache(maxsize=4096)
def _bisection_fractions(k: int) -> np.ndarray:
    out = (_bisection_order(k) + 1.0) / k
    out.flags.writeable = False
    return out


def bisection_fractions(k: int) -> np.ndarray:
    """The fractions ``i/k`` (i = 1..k) in :func:`bisection_order`."""
    return _bisection_fractions(int(k))


def segment_is_valid(a: np.ndarray, b: np.ndarray, step_rad: float, is_valid: Validity) -> bool:
    """True when every configuration of the straight segment ``a -> b`` at joint steps of
    at most ``step_rad`` (max-norm), ``b`` included and ``a`` excluded (assumed valid), is
    valid; checked in :func:`bisection_order`, stopping at the first invalid one."""
    k = max(1, joint_steps(a, b, step_rad))
    if k == 1:
        return bool(is_valid(b))
    for q in lerp(a, b, bisection_fractions(k)):
        if not is_valid(q):
            return False
    return True


def interpolate(waypoints: np.ndarray, step_rad: float) -> np.ndarray:
    """The path subdivided so that no joint moves more than ``step_rad`` between rows."""
    w = np.asarray(waypoints, dtype=float)
    if len(w) < 2:
        return w.copy()
    rows = [w[:1]]
    for a, b in zip(w[:-1], w[1:]):
        k = joint_steps(a, b, step_rad)
        rows.append(lerp(a, b, segment_fractions(k)) if k > 0 else b[None])
    return np.concatenate(rows)


def _densify(waypoints: np.ndarray, displacement: Displacement, max_step_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Dense configurations and their path positions (segment index + fraction)."""
    if not max_step_m > 0:
        raise ValueError(f"max_step_m must be positive, got {max_step_m!r}")
    w = np.asarray(waypoints, dtype=float)
    if w.ndim != 2:
        raise ValueError(f"waypoints must be a (k, n) array, got shape {w.shape}")
    if len(w) == 0:
        return w.copy(), np.zeros(0)

    def disp(p: np.ndarray, q: np.ndarray) -> float:
        d = float(displacement(p, q))
        if not (d >= 0.0 and math.isfinite(d)):
            raise ValueError(f"displacement returned {d!r}; expected a finite distance >= 0")
        return d

    limit = max_step_m * (1.0 + STEP_RTOL)
    states, where = [w[0]], [0.0]
    for i, (a, b) in enumerate(zip(w[:-1], w[1:])):
        span = float(np.max(np.abs(b - a), initial=0.0))
        d = disp(a, b)
        if d <= limit:
            states.append(b)
            where.append(i + 1.0)
            continue
        m = max(1, int(math.ceil(d / limit)))
        fr = segment_fractions(m)
        f0, q0 = 0.0, a
        rate = None  # metres per unit fraction, once a uniform piece was too long
        for f1, q1 in zip(fr, lerp(a, b, fr)):
            # the uniform pieces (enough where the displacement grows linearly along the
            # segment) while each moves no link too far
            d1 = disp(q0, q1)
            if d1 > limit:
                rate = d1 / (f1 - f0)
                break
            states.append(q1)
            where.append(i + f1)
            f0, q0 = f1, q1
        while rate is not None and f0 < 1.0:
            # then steps sized by the displacement rate of the last piece measured (a link on
            # an arc moves farther than the chord of the whole segment said), each measured:
            # one too long is shortened in proportion until it is not
            f = min(1.0, f0 + PROPORTIONAL_TARGET * limit / rate)
            q = b if f == 1.0 else lerp(a, b, np.array([f]))[0]
            dq = disp(q0, q)
            rate = max(dq / (f - f0), 1e-12)
            if dq <= limit:
                states.append(q)
                where.append(i + f)
                f0, q0 = f, q
            elif (f - f0) * span < MIN_JOINT_STEP_RAD:
                raise ValueError(
                    f"segment {i}: the displacement stays above {max_step_m} m for joint steps "
                    f"below {MIN_JOINT_STEP_RAD} rad; it is not a displacement of the configurations"
                )
    return np.array(states), np.array(where)


def densify(waypoints: np.ndarray, displacement: Displacement, max_step_m: float = 0.01) -> np.ndarray:
    """Subdivide every segment until no link moves more than ``max_step_m`` between two
    consecutive configurations, as measured by ``displacement(q, q')`` (metres; with a
    relative slack of 1e-9 for rounding).

    Each segment is first cut uniformly into ``ceil(displacement(a, b) / max_step_m)``
    pieces, each measured.  From the first piece that moves a link too far on (the
    displacement along a joint-space line is not uniform: a link on an arc moves farther
    than the chord says) the steps are sized by the displacement rate of the last piece
    measured, aiming at PROPORTIONAL_TARGET of the step, each measured and shortened in
    proportion while too long: about 0.95 of the step each, where halving the uniform
    pieces would leave most far shorter than the step (and cost more checks).  The waypoints are
    kept, exactly; the result starts at the first and ends at the last.  Raises
    ``ValueError`` when the displacement function returns a negative or non-finite value,
    or does not shrink with the joint motion."""
    return _densify(waypoints, displacement, max_step_m)[0]


class RecheckResult(NamedTuple):
    """Outcome of :func:`recheck` (unpacks as ``ok, first_bad, n_checks``).

    ``first_bad`` is the path position of the first invalid configuration: the index of
    the segment's first waypoint plus the fraction along it (``2.25`` is a quarter of the
    way from waypoint 2 to waypoint 3; an invalid waypoint ``j`` gives exactly ``j``).
    ``None`` when the path is valid."""

    ok: bool
    first_bad: float | None
    n_checks: int


def recheck(
    waypoints: np.ndarray, is_valid: Validity, displacement: Displacement, max_step_m: float = 0.01
) -> RecheckResult:
    """Check the path densified to ``max_step_m`` (see :func:`densify`) in path order,
    waypoints included; stops at the first invalid configuration."""
    states, where = _densify(waypoints, displacement, max_step_m)
    for j, q in enumerate(states):
        if not is_valid(q):
            return RecheckResult(False, float(where[j]), j + 1)
    return RecheckResult(True, None, len(states))


def segment_is_valid_fine(
    a: np.ndarray, b: np.ndarray, is_valid: Validity, displacement: Displacement, max_step_m: float = 0.01
) -> bool:
    """:func:`recheck` of the one segment ``a -> b`` without its ends (both assumed checked:
    a planner checks its start and goal first), in :func:`bisection_order` instead of path
    order: the same configurations, so a True is a passed re-check, and a blocked segment
    is usually found after a few checks."""
    states = _densify(np.stack([a, b]), displacement, max_step_m)[0][1:-1]
    if not len(states):
        return True
    for i in bisection_order(len(states)):
        if not is_valid(states[i]):
            return False
    return True


def describe_position(pos: float) -> str:
    """``2.25`` -> ``'waypoint 2 + 25% of segment 2-3'``; ``3.0`` -> ``'waypoint 3'``."""
    i = int(math.floor(pos))
    frac = pos - i
    if frac < 5e-4:
        return f"waypoint {i}"
    return f"waypoint {i} + {100 * frac:.0f}% of segment {i}-{i + 1}"
