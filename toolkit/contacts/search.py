"""findgrasp / CompGrasp (paper Section V-D, Algorithm 3): pair right and left triplets,
level by level, and yield those whose quality passes the threshold, best order first.

The caller decides whether a candidate is the grasp (IK, planning ...): the search
is a generator, so a rejected candidate simply lets it go on (Algorithm 3's loop).  What the
caller learns reaches the search as :class:`TripletExclusion`: the triplets that can no longer
be part of a grasp.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from .metric import force_closure_gate, hull_nearest_facets, primitive_wrenches, weak_directions
from .types import Cloud, Grasp, Triplets

SCREEN_CHUNK = 4096  # pairs screened per vectorised block
#: a hull below the threshold lends the screen the normals of up to this many of its facets
#: nearest the origin (those nearer than the threshold) ...
LEARN_PER_HULL = 16
#: ... and the screen keeps the latest this many
LEARN_MAX = 128
#: a pair the exact gate finds not in force closure lends the screen the direction its NNLS
#: proves no wrench reaches along (:func:`force_closure_gate`); the latest this many are kept,
#: apart from the hulls' normals (which they would otherwise push out)
LEARN_FROM_GATES = True
GATE_LEARN_MAX = 64
#: pairs past the gate get the Q1 of circumscribed 4-edge cones (an upper bound) before the hull
BOUND_CONES = True
#: ... and when that bound passes, weak directions are looked for along this many of its
#: nearest facets (:func:`weak_directions`) before the exact hull is built
WEAK_SEEDS = 2
#: ... and before the bound, along this many of the learned normals the pair reaches least along
PRE_SEEDS = 1
#: subset sizes weak directions are looked for with, smallest (cheapest) first
WEAK_TOPS = (12, 16)


@dataclass
class SearchCounts:
    pairs_tested: int = 0  # right/left triplet pairs whose quality was bounded or computed
    fc_pairs: int = 0  # pairs in force closure with quality >= threshold (handed on)
    hulls: int = 0  # qhull hulls of the cone wrenches built (exact Q1)
    bound_hulls: int = 0  # qhull hulls of the circumscribed 4-edge cones built (upper bounds of Q1)
    weak_found: int = 0  # pairs rejected by a weak direction (no exact hull needed)
    search_s: float = 0.0  # time spent in this search (metric + bookkeeping)


@dataclass
class TripletExclusion:
    """The triplets the search skips: those for which a hand's IK failed, and, with a positive
    ``radius_m``, those each of whose three contacts lies within that radius of the same
    finger's contact in a failed triplet (the neighbours of a failure usually fail the same
    way: the arm or the palm cannot get there).  ``points``: the searched cloud (n, 3)."""

    points: np.ndarray
    radius_m: float = 0.0
    _failed: dict = field(default_factory=lambda: {"right": set(), "left": set()})
    _failed_pts: dict = field(default_factory=lambda: {"right": [], "left": []})  # (9,) per failure
    _masks: dict = field(default_factory=dict)  # id(triplets) -> (failures seen, triplets, mask)

    def add(self, side: str, cloud_indices, contact_points: np.ndarray) -> None:
        """A failed triplet of ``side``: its three cloud indices and contact points (3, 3)."""
        self._failed[side].add(tuple(int(i) for i in cloud_indices))
        self._failed_pts[side].append(np.asarray(contact_points, float).ravel())

    def new_pass(self) -> None:
        """A new pass of the search (a looser sampler): the failed triplets stay excluded,
        their neighbourhoods no longer (the looser triplets next to them are what it is for)."""
        self._failed_pts = {s: [] for s in self._failed}
        self._masks.clear()

    def excluded(self, triplets: Triplets) -> np.ndarray:
        """(m,) bool: the rows of ``triplets`` (one hand, one level) the search skips."""
        failed = self._failed[triplets.side]
        hit = self._masks.get(id(triplets))
        if hit is not None and hit[0] == len(failed) and hit[1] is triplets:
            return hit[2]
        mask = np.zeros(len(triplets), dtype=bool)
        if failed:
            mask = np.fromiter((tuple(int(i) for i in row) in failed for row in triplets.idx), bool, len(triplets))
            pts = self._failed_pts[triplets.side]
            if self.radius_m > 0 and pts and len(triplets):
                T = self.points[triplets.idx].reshape(len(triplets), 3, 3)  # (m, finger, xyz)
                F = np.array(pts).reshape(-1, 3, 3)
                d = np.linalg.norm(T[:, None] - F[None], axis=3).max(axis=2)  # (m, failed)
                mask |= (d <= self.radius_m).any(axis=1)
        self._masks[id(triplets)] = (len(failed), triplets, mask)
        return mask


def _grasp(cloud: Cloud, tr: Triplets, tl: Triplets, a: int, b: int, q, axis) -> Grasp:
    idx = np.concatenate([tr.idx[a], tl.idx[b]])
    return Grasp(cloud.points[idx].copy(), cloud.normals[idx].copy(), idx, (tr.level, tl.level), q, axis)


def candidate_grasps(
    cloud: Cloud,
    right: list[Triplets],
    left: list[Triplets],
    level_pairs: list[tuple[int, int]],
    metric,
    axis: np.ndarray,
    counts: SearchCounts,
    deadline: float,
    max_pairs: int,
    max_hulls: int,
    best_bound_first: bool = False,
    exclude: TripletExclusion | None = None,
) -> Iterator[Grasp]:
    """Yield accepted grasps in the order of ``level_pairs`` then (right row, left column).

    Stops after ``max_pairs`` pairs or ``max_hulls`` hulls (counted in ``counts`` from the
    values it has on entry, so one budget can span several calls) or at ``deadline``.

    For the Ferrari-Canny metric with torques about the object, the support function
    of every triplet's cone wrenches is computed once, so the upper bound of Q1 for all
    pairs of a level pair is one vectorised max/min; only pairs whose bound reaches the
    threshold get the exact gate, then the Q1 of circumscribed 4-edge cones (24 wrenches, an
    upper bound far cheaper than the hull), then a hull.  A hull below the threshold
    (either kind) lends the screen the normals of its facets nearer the origin than the
    threshold: along such a normal the pair's Q1 is at most its
    wrenches' support, so a later pair that reaches no farther along one of them is rejected
    without a hull (an object whose grasps share a weak direction, like the pan's, then needs
    few hulls; the grasps found are the same).  Before either hull, a pair is
    also rejected when a weak direction is found for it (:func:`weak_directions`: the hull of its
    12 (then 16) wrenches reaching farthest along a seed lends facet normals, and along one of them no
    wrench reaches the threshold), seeded first by the learned normal it reaches least along,
    then by the bound's nearest facets (once a hull has been below the threshold: a first pair
    that passes its bound is most often accepted).  A first pair rejected by its bound costs no
    hull of 48 wrenches.  Other metrics are evaluated pair by pair.

    ``exclude``, when given, is asked before each block for the triplets that can no longer be
    part of a grasp (their hand's IK failed): their pairs are skipped without a hull."""
    o, radius = cloud.barycenter, cloud.radius
    pairs_end, hulls_end = counts.pairs_tested + max_pairs, counts.hulls + max_hulls

    def spent() -> bool:
        return counts.pairs_tested >= pairs_end or counts.hulls >= hulls_end or time.perf_counter() > deadline

    P, N = cloud.points, cloud.normals
    screen = metric.wrench_screen()
    fast = screen is not None
    if fast:
        origin, scale = screen.frame(P[:6], o, radius)
        U = screen.directions
        thr = screen.threshold
        # facet normals of hulls below the threshold, then the gates' directions (two ring buffers)
        learned = np.zeros((LEARN_MAX + GATE_LEARN_MAX, 6))
        n_hull = n_gate = n_learned = 0
        in_use, in_use_at = learned[:0], 0  # the learned normals gathered, and n_learned then

        # a 4-sided pyramid of half-width mu * sqrt(2) circumscribes the friction cone, so it holds
        # every linearised cone: the Q1 of its 24 wrenches (a hull far cheaper than of 48) bounds
        # the grasp's from above
        bound_cones = BOUND_CONES and screen.cone_edges > 4

        def supports(t: Triplets) -> tuple[np.ndarray, np.ndarray]:
            pts = P[t.idx.reshape(-1)]
            nrm = N[t.idx.reshape(-1)]
            W = screen.wrenches(pts, nrm, origin, scale).reshape(len(t), -1, 6)  # (m, 3E, 6)
            return W, (W @ U.T).max(axis=1)  # (m, 3E, 6), (m, K)

        def bound_wrenches(idx: np.ndarray) -> np.ndarray:
            """(24, 6) circumscribed-cone wrenches of the six contacts ``idx``."""
            return primitive_wrenches(P[idx], N[idx], screen.mu * np.sqrt(2.0), 4, origin, scale)

        def learn(normals: np.ndarray, gate: bool = False) -> None:
            nonlocal n_hull, n_gate, n_learned
            for u in normals:
                if gate:
                    learned[LEARN_MAX + n_gate % GATE_LEARN_MAX] = u
                    n_gate += 1
                else:
                    learned[n_hull % LEARN_MAX] = u
                    n_hull += 1
                n_learned += 1

        def current() -> np.ndarray:
            nonlocal in_use, in_use_at
            if in_use_at != n_learned:
                in_use = np.concatenate([learned[: min(n_hull, LEARN_MAX)],
                                         learned[LEARN_MAX : LEARN_MAX + min(n_gate, GATE_LEARN_MAX)]])
                in_use_at = n_learned
            return in_use

        def learned_screen(Wa: np.ndarray, Wb: np.ndarray, ha: np.ndarray, hb: np.ndarray) -> np.ndarray:
            """(h,) bool: the pairs (``Wa[ha]``, ``Wb[hb]``) that reach the threshold along every
            learned normal (a pair's support is the larger of its two triplets')."""
            L = current()
            ua, ia = np.unique(ha, return_inverse=True)
            ub, ib = np.unique(hb, return_inverse=True)
            Sa = (Wa[ua] @ L.T).max(axis=1)  # (rows, learned)
            Sb = (Wb[ub] @ L.T).max(axis=1)
            return np.maximum(Sa[ia], Sb[ib]).min(axis=1) >= thr

        cache: dict[tuple[str, int], tuple[np.ndarray, np.ndarray]] = {}

    for i, j in level_pairs:
        tr = right[i]
        if len(tr) == 0:  # (the lists may sample a level when it is first asked for: the left
            continue  # level of a pair whose right one is empty is not asked for)
        tl = left[j]
        if len(tl) == 0:
            continue
        if fast:
            t0 = time.perf_counter()
            for key, t in ((("r", i), tr), (("l", j), tl)):
                if key not in cache:
                    cache[key] = supports(t)
            (Wr, Hr), (Wl, Hl) = cache[("r", i)], cache[("l", j)]
            rows_per = max(1, SCREEN_CHUNK // len(tl))
            for r0 in range(0, len(tr), rows_per):
                if spent():
                    counts.search_s += time.perf_counter() - t0
                    return
                upper = np.maximum(Hr[r0 : r0 + rows_per, None, :], Hl[None, :, :]).min(axis=2)
                if exclude is not None:
                    upper[exclude.excluded(tr)[r0 : r0 + rows_per]] = -np.inf
                    upper[:, exclude.excluded(tl)] = -np.inf
                base = counts.pairs_tested
                flat = upper.reshape(-1)
                hits = np.flatnonzero(flat >= thr)
                if best_bound_first:  # within the block, the loosest-bounded (most promising) pairs first
                    hits = hits[np.argsort(-flat[hits], kind="stable")]
                # the learned normals reject most pairs of a marginal object: all the block's at once,
                # again after each learning, so the loop below meets few pairs they reject
                pos, screened = 0, 0
                while pos < len(hits):
                    if n_learned != screened:
                        rest = hits[pos:]
                        hits, pos, screened = rest[learned_screen(Wr, Wl, r0 + rest // len(tl), rest % len(tl))], 0, n_learned
                        continue
                    h = hits[pos]
                    pos += 1
                    if counts.hulls >= hulls_end or time.perf_counter() > deadline:
                        counts.pairs_tested = base + (upper.size if best_bound_first else int(h))
                        counts.search_s += time.perf_counter() - t0
                        return
                    a, b = r0 + h // len(tl), h % len(tl)
                    if exclude is not None and (exclude.excluded(tr)[a] or exclude.excluded(tl)[b]):
                        continue  # a hand's IK failed for this triplet since the block was screened
                    W = np.concatenate([Wr[a], Wl[b]])
                    if n_learned:
                        L = current()
                        along = (W @ L.T).max(axis=0)
                        if float(along.min()) < thr:
                            continue  # as weak as a grasp already rejected, along one of its facets
                    closed, away = force_closure_gate(W)
                    if not closed:
                        if away is not None and LEARN_FROM_GATES:
                            learn(away[None], gate=True)
                        continue
                    if n_learned and PRE_SEEDS:
                        weak = weak_directions(W, L[np.argsort(along, kind="stable")[:PRE_SEEDS]], thr, WEAK_TOPS, LEARN_PER_HULL)
                        if len(weak):
                            counts.weak_found += 1
                            learn(weak)
                            continue
                    if bound_cones:  # (also on the first pair: a marginal object's first pair is most
                        # often rejected by this bound, at less than the exact hull's cost)
                        counts.bound_hulls += 1
                        C = bound_wrenches(np.concatenate([tr.idx[a], tl.idx[b]]))
                        bound, near, dist = hull_nearest_facets(C, LEARN_PER_HULL)
                        if bound < thr:
                            learn(near[dist < thr])
                            continue
                        # (not on a first pair that passes its bound: it is most often accepted, and
                        # the search would only add to its cost)
                        weak = weak_directions(W, near[:WEAK_SEEDS], thr, WEAK_TOPS, LEARN_PER_HULL) if n_learned else ()
                        if len(weak):  # Q1 < thr for certain: no exact hull
                            counts.weak_found += 1
                            learn(weak)
                            continue
                    counts.hulls += 1
                    value, near, dist = hull_nearest_facets(W, LEARN_PER_HULL)
                    if value < thr:
                        learn(near[dist < thr])
                        continue
                    counts.fc_pairs += 1
                    counts.pairs_tested = base + (upper.size if best_bound_first else int(h) + 1)
                    counts.search_s += time.perf_counter() - t0
                    yield _grasp(cloud, tr, tl, a, b, screen.quality(value, True, origin, scale), axis)
                    t0 = time.perf_counter()
                counts.pairs_tested = base + upper.size
            counts.search_s += time.perf_counter() - t0
        else:
            for a in range(len(tr)):
                for b in range(len(tl)):
                    if spent():
                        return
                    if exclude is not None and (exclude.excluded(tr)[a] or exclude.excluded(tl)[b]):
                        continue
                    t0 = time.perf_counter()
                    idx = np.concatenate([tr.idx[a], tl.idx[b]])
                    q = metric.evaluate(P[idx], N[idx], o, radius, screen=True)
                    counts.pairs_tested += 1
                    counts.search_s += time.perf_counter() - t0
                    if q.accepted:
                        counts.fc_pairs += 1
                        yield _grasp(cloud, tr, tl, a, b, q, axis)
