"""Triplet samplers (paper Section V-C, Algorithm 2, eqs. 2-5).

A sampler turns one hand's set of slices into candidate (thumb, index, middle)
triplets per slice level.  Thumb points have normals pointing away from the
robot, finger points towards it (Fig. 4).  Every candidate satisfies

* ``d_min <= d_ij <= d_max_ij`` for the three fingertip pairs (eq. 3),
* triangle area ``A <= A_hand`` (eq. 2),
* shape quality ``Q = (b+c-a)(c+a-b)(a+b-c)/(abc) >= mQ`` (eqs. 4-5).
"""

from __future__ import annotations

from math import comb
from typing import Literal

import numpy as np
from pydantic import Field

from .families import SAMPLER
from ..registry import Strategy, StrategyConfig
from .types import Cloud, SearchContext, SliceSet, Triplets, empty_triplets

MIN_BATCH = 64  # fewest drawn combinations checked per numpy pass
LENGTH_TABLE_MAX = 250_000  # most pair distances tabulated per slice (else computed per draw)
FLAT_CAP_AXIAL = 0.9  # an end-cap point whose normal . the axis out of its end is at least this lies on a flat end face


def split_thumb_fingers(cloud: Cloud, indices: np.ndarray, r_dir: np.ndarray, margin: float) -> tuple[np.ndarray, np.ndarray]:
    """Cloud indices for the thumb (normal . r < -margin) and the fingers (> margin)."""
    d = cloud.normals[indices] @ r_dir
    return indices[d < -margin], indices[d > margin]


def split_flat_cap(cloud: Cloud, thumb_ix: np.ndarray, finger_ix: np.ndarray, d: np.ndarray, margin: float,
                   outward: np.ndarray, min_axial: float) -> tuple[np.ndarray, np.ndarray]:
    """Thumb and finger points of an end cap whose normals face neither way along ``d``
    (``|n . d| <= margin``, ``n . outward >= max(min_axial, FLAT_CAP_AXIAL)``: the flat end face
    of a box), told apart by where they lie instead: the thumb on the side of the cap the thumb
    normals face (``(p - c) . d < 0``, ``c`` the centre of the cap's points in ``finger_ix``),
    the fingers on the other.  The normal rule leaves such a face no thumb and no fingers
    (plane-fit normals lend it some, blended at its edges)."""
    N, P = cloud.normals, cloud.points
    lim = max(min_axial, FLAT_CAP_AXIAL)
    cap = finger_ix[(np.abs(N[finger_ix] @ d) <= margin) & (N[finger_ix] @ outward >= lim)]
    if len(cap) < 3:
        return cap[:0], cap[:0]
    c = P[cap].mean(axis=0)
    t = thumb_ix[(np.abs(N[thumb_ix] @ d) <= margin) & (N[thumb_ix] @ outward >= lim)]
    return t[(P[t] - c) @ d < 0], cap[(P[cap] - c) @ d > 0]


def outward_axis(slices: SliceSet) -> np.ndarray:
    """The approach axis pointing out of this hand's end of the object."""
    return np.asarray(slices.axis, dtype=float) * (1.0 if slices.side == "right" else -1.0)


def triangle_checks(p_t: np.ndarray, p_a: np.ndarray, p_b: np.ndarray, ctx: SearchContext, min_quality: float):
    """Vectorised eqs. (2)-(5) for m candidate triangles; each argument (m, 3).

    Returns (ok mask (m,), area (m,), Q (m,), d (m, 3) as thumb-a, thumb-b, a-b)."""
    d = np.stack(
        [np.linalg.norm(p_t - p_a, axis=1), np.linalg.norm(p_t - p_b, axis=1), np.linalg.norm(p_a - p_b, axis=1)],
        axis=1,
    )
    ok, area, q = length_checks(d[:, 0], d[:, 1], d[:, 2], ctx, min_quality)
    return ok, area, q, d


def length_checks(a: np.ndarray, b: np.ndarray, c: np.ndarray, ctx: SearchContext, min_quality: float):
    """Eqs. (2)-(5) from the side lengths of m triangles: ``a`` thumb-f, ``b`` thumb-f', ``c``
    f-f' (each (m,)).  Returns (ok (m,), area (m,), Q (m,)).  The area is Heron's,
    16 A^2 = (a+b+c)(b+c-a)(c+a-b)(a+b-c), which shares its last three factors with Q."""
    h = ctx.hand
    dmin, dmax = h.d_min, h.d_max
    # the draw labels the finger nearer the thumb the index (on the Allegro, as on a human hand,
    # the thumb sits beside it), so thumb-index is the shorter of the two thumb distances and
    # thumb-middle the longer: this test is exact for the labels.
    ok = (a >= dmin[0]) & (b >= dmin[1]) & (c >= dmin[2]) & (c <= dmax[2])
    ok &= (np.minimum(a, b) <= dmax[0]) & (np.maximum(a, b) <= dmax[1])
    prod = (b + c - a) * (c + a - b) * (a + b - c)
    with np.errstate(invalid="ignore", divide="ignore"):
        q = prod / (a * b * c)
    q = np.nan_to_num(q, nan=0.0)
    area = 0.25 * np.sqrt(np.maximum((a + b + c) * prod, 0.0))
    ok &= (area <= h.area_max_m2) & (q >= min_quality)
    return ok, area, q


def _decode_ids(ids: np.ndarray, n_pairs: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Combination IDs ``t * n_pairs + r`` to (thumb t, finger lo, finger hi), lo < hi, where
    r enumerates the finger pairs as (0,1), (0,2), (1,2), (0,3) ...: r = hi (hi - 1) / 2 + lo."""
    t, r = np.divmod(ids, n_pairs)
    hi = ((1.0 + np.sqrt(1.0 + 8.0 * r)) / 2.0).astype(np.int64)
    hi -= hi * (hi - 1) // 2 > r  # the float root may round up or down by one
    hi += (hi + 1) * hi // 2 <= r
    return t, r - hi * (hi - 1) // 2, hi


class _TripletSampler(Strategy):
    """Shared machinery: Algorithm 2's random draw with IDs, batched in numpy."""

    def __init__(self, config):
        super().__init__(config)
        self._caps: dict = {}  # (test, slices id, cloud id) -> (answer, slices, cloud): _per_hand

    def passes(self, robot: bool = True) -> list["_TripletSampler"]:
        """One pass: this sampler (a sampler with looser fallbacks overrides this)."""
        return [self]

    # the per-slice point pools; the cross-slice sampler overrides the finger pool
    def thumb_direction(self, r_dir: np.ndarray) -> np.ndarray:
        """The direction thumb normals point against: -r_dir with thumb_normals 'toward'."""
        return r_dir if self.config.thumb_normals == "away" else -r_dir

    def pools(self, cloud: Cloud, slices: SliceSet, level: int, r_dir: np.ndarray):
        ix = slices.slices[level].indices
        return split_thumb_fingers(cloud, ix, self.thumb_direction(r_dir), self.config.normal_margin)

    def draw(self, cloud, st, sf, ctx, rng, n_wanted: int, max_draws: int):
        """Draw distinct (thumb, f, f') combinations at random until ``n_wanted`` pass the checks
        or ``max_draws`` combinations were drawn or every combination was seen.
        Returns (idx (m,3) thumb,index,middle, triangle quality Q (m,)) in draw order.

        Algorithm 2 draws with an ID per combination and CheckId so that none is drawn twice:
        that is a prefix of a uniformly random order of the IDs, so the draws are taken at once
        as ``rng.choice(total, max_draws, replace=False)`` (Floyd's method in numpy: no bitmap,
        no per-batch dedup) and checked in batches sized by the share that passed so far (twice
        what that rate says the rest needs, at least MIN_BATCH): a slice where few pass costs a
        few numpy passes, a slice where most pass stops after the first."""
        nt_, nf = len(st), len(sf)
        n_pairs = nf * (nf - 1) // 2
        total = nt_ * n_pairs
        n_draw = int(min(total, max_draws))
        if n_wanted <= 0 or n_draw <= 0:
            return np.zeros((0, 3), dtype=np.int64), np.zeros(0)
        ids = rng.choice(total, size=n_draw, replace=False)
        P = cloud.points
        # the side lengths of every (thumb, finger) and (finger, finger) pair, once per slice,
        # when that is cheaper than computing them for the draws
        D_tf = D_ff = None
        if nt_ * nf + nf * nf <= min(LENGTH_TABLE_MAX, 3 * n_draw):
            Pt, Pf = P[st], P[sf]
            D_tf = np.sqrt(((Pt[:, None, :] - Pf[None, :, :]) ** 2).sum(axis=2))
            D_ff = np.sqrt(((Pf[:, None, :] - Pf[None, :, :]) ** 2).sum(axis=2))
        out_idx, out_q = [], []
        n_ok, drawn = 0, 0
        while n_ok < n_wanted and drawn < n_draw:
            rate = (n_ok + 1) / (drawn + 1) if drawn else 1.0
            b = int(min(max(2 * (n_wanted - n_ok) / rate, MIN_BATCH), n_draw - drawn))
            t, lo, hi = _decode_ids(ids[drawn : drawn + b], n_pairs)
            drawn += b
            it, ia, ib = st[t], sf[lo], sf[hi]
            if D_tf is None:
                ok, _, q, d = triangle_checks(P[it], P[ia], P[ib], ctx, self.config.min_quality)
                d_ta, d_tb = d[:, 0], d[:, 1]
            else:  # the side lengths looked up
                d_ta, d_tb = D_tf[t, lo], D_tf[t, hi]
                ok, _, q = length_checks(d_ta, d_tb, D_ff[lo, hi], ctx, self.config.min_quality)
            if self.config.max_normal_dot < 1.0:  # the thumb must oppose both fingers
                Nn = cloud.normals
                ok &= (Nn[it] * Nn[ia]).sum(axis=1) <= self.config.max_normal_dot
                ok &= (Nn[it] * Nn[ib]).sum(axis=1) <= self.config.max_normal_dot
            it, ia, ib, q = it[ok], ia[ok], ib[ok], q[ok]
            swap = d_tb[ok] < d_ta[ok]  # the index is the finger nearer the thumb
            ii, im = np.where(swap, ib, ia), np.where(swap, ia, ib)
            take = slice(0, n_wanted - n_ok)
            out_idx.append(np.stack([it[take], ii[take], im[take]], axis=1))
            out_q.append(q[take])
            n_ok += len(out_q[-1])
        return np.concatenate(out_idx).astype(np.int64), np.concatenate(out_q)

    def n_target(self, st, sf) -> int:
        return int(min(len(st) * comb(len(sf), 2), self.config.nmax))

    def sample_slice(self, cloud: Cloud, slices: SliceSet, level: int, r_dir: np.ndarray, ctx: SearchContext, rng: np.random.Generator) -> Triplets:
        """Triplets of one slice level (the search asks for levels lazily, in pairing order)."""
        st, sf = self.pools(cloud, slices, level, r_dir)
        if len(st) == 0 or len(sf) < 2:
            return empty_triplets(slices.side, level)
        outward = outward_axis(slices)
        lim = self.config.min_axial_normal
        if lim > 0.0 and self.skips_thin_walls and self._thin_wall(cloud, slices, outward):
            return empty_triplets(slices.side, level)
        if lim > -1.0 and self._end_cap_visible(cloud, slices, r_dir, outward):
            # min_axial_normal is a test of each point on its own: the pools keep the points that
            # pass it, so the draws (uniform over the combinations left, as rejection would give)
            # are not spent on combinations it would reject, and a level without an end-cap thumb
            # costs nothing
            N = cloud.normals
            st, sf = st[N[st] @ outward >= lim], sf[N[sf] @ outward >= lim]
            if len(st) == 0 or len(sf) < 2:
                return empty_triplets(slices.side, level)
        # (else the filter would leave this hand nothing: it samples as the paper does)
        return self.sample_level(cloud, slices.side, level, st, sf, ctx, rng)

    skips_thin_walls = False  # set by cross_slice's passes() when a pinch pass follows this one

    def _per_hand(self, test: str, cloud: Cloud, slices: SliceSet, compute) -> bool:
        """``compute()`` once per (test, this hand's slices, cloud); the slices and cloud are
        held with the answer, so their ids are not reused while it is kept."""
        key = (test, id(slices), id(cloud))
        hit = self._caps.get(key)
        if hit is None:
            if len(self._caps) >= 12:  # one query's two hands (three tests each), and the one before
                self._caps.clear()
            hit = self._caps[key] = (bool(compute()), slices, cloud)
        return hit[0]

    def _thin_wall(self, cloud: Cloud, slices: SliceSet, outward: np.ndarray) -> bool:
        """Whether this hand's end of the object is a thin wall: its slices hold at least
        ``thin_wall_ratio`` points whose normal faces back into the object along the axis per
        point facing out of it (a wall's two faces; a solid end shows its outer face only)."""

        def compute() -> bool:
            m = self.config.normal_margin
            ix = [sl.indices for sl in slices.slices if len(sl.indices)]
            d = cloud.normals[np.concatenate(ix)] @ outward if ix else np.zeros(0)
            n_out, n_back = int((d > m).sum()), int((d < -m).sum())
            return n_out > 0 and n_back >= self.config.thin_wall_ratio * n_out

        return self._per_hand("thin_wall", cloud, slices, compute)

    def _end_cap_visible(self, cloud: Cloud, slices: SliceSet, r_dir: np.ndarray, outward: np.ndarray,
                         by_normals: bool = False) -> bool:
        """Whether some level of this hand's slices has a thumb point and two finger points
        that pass ``min_axial_normal`` (``by_normals``: among the points the normal rule alone
        gives).  A partial scan may not see an end cap at all (a box seen from the front shows
        no end face): the end-cap preference then falls back to every point, for the whole hand,
        so that clouds that do show the caps sample exactly as before."""
        lim = self.config.min_axial_normal
        pools = self._normal_pools if by_normals else self.pools

        def compute() -> bool:
            N = cloud.normals
            for level in range(len(slices.slices)):
                st, sf = pools(cloud, slices, level, r_dir)
                if (N[st] @ outward >= lim).any() and (N[sf] @ outward >= lim).sum() >= 2:
                    return True
            return False

        return self._per_hand("end_cap_by_normals" if by_normals else "end_cap", cloud, slices, compute)

    def sample(self, cloud: Cloud, slices: SliceSet, r_dir: np.ndarray, ctx: SearchContext, rng: np.random.Generator) -> list[Triplets]:
        """Triplets of every level of ``slices``, in level order."""
        return [self.sample_slice(cloud, slices, k, r_dir, ctx, rng) for k in range(len(slices.slices))]

    def sample_level(self, cloud, side, level, st, sf, ctx, rng) -> Triplets:
        n = self.n_target(st, sf)
        idx, q = self.draw(cloud, st, sf, ctx, rng, n, self.config.max_draw_factor * n)
        return Triplets(side, level, idx, -np.arange(len(idx), dtype=float))


class _Common(StrategyConfig):
    nmax: int = Field(200, ge=1, description="nmax: most triplets kept per slice")
    min_quality: float = Field(0.5, ge=0.0, le=1.0, description="mQ: minimum triangle quality, eq. (5)")
    normal_margin: float = Field(
        0.2, ge=0.0, lt=1.0, description="|n . r| below this: neither thumb nor finger point (paper: 0)"
    )
    max_draw_factor: int = Field(20, ge=1, description="stop after this many draws per wanted triplet")
    max_normal_dot: float = Field(
        1.0, ge=-1.0, le=1.0, description="thumb normal . finger normal at most this (1: no test; 0: >= 90 deg apart)"
    )
    # Default "toward": with the arms of this robot the wrist, and so the thumb, is on the robot's
    # side of the object, so IK reaches far more of these triplets (force closure is found either
    # way).  "away" is the paper's rule for its own robot (Fig. 4).
    thumb_normals: Literal["away", "toward"] = Field(
        "toward", description="thumb points: normals towards the robot (default) or away from it (paper)"
    )
    min_axial_normal: float = Field(
        -1.0, ge=-1.0, le=1.0,
        description="every contact normal . the approach axis out of its end at least this (-1: no test)",
    )


@SAMPLER.register("random")
class RandomSampler(_TripletSampler):
    """Algorithm 2 as written: random distinct triplets from one slice, kept by eqs. (2)-(5),
    at most nmax per slice, tested in the order drawn."""

    class Config(_Common):
        name: Literal["random"] = "random"


@SAMPLER.register("opposed")
class OpposedSampler(_TripletSampler):
    """Draws ``pool_factor`` x nmax valid triplets like ``random``, keeps the nmax whose
    thumb normal best opposes the two finger normals (score -n_t . (n_i + n_m) / 2 plus
    the triangle quality), best first.  Opposed normals squeeze the object, so far fewer
    pairs are tested before a force-closure grasp."""

    class Config(_Common):
        name: Literal["opposed"] = "opposed"
        max_normal_dot: float = Field(
            0.5, ge=-1.0, le=1.0, description="thumb normal . finger normal at most this (0.5: >= 60 deg apart)"
        )
        pool_factor: int = Field(4, ge=1, description="candidates drawn per triplet kept")
        quality_weight: float = Field(0.25, ge=0.0, description="weight of the triangle quality in the score")

    def sample_level(self, cloud, side, level, st, sf, ctx, rng) -> Triplets:
        n = self.n_target(st, sf)
        pool = n * self.config.pool_factor
        idx, q = self.draw(cloud, st, sf, ctx, rng, pool, self.config.max_draw_factor * pool)
        if len(idx) == 0:
            return empty_triplets(side, level)
        N = cloud.normals
        score = -(N[idx[:, 0]] * (N[idx[:, 1]] + N[idx[:, 2]])).sum(axis=1) / 2 + self.config.quality_weight * q
        order = np.argsort(-score, kind="stable")[:n]
        return Triplets(side, level, idx[order], score[order])


@SAMPLER.register("cross_slice")
class CrossSliceSampler(_TripletSampler):
    """The paper's future work: the thumb point comes from the slice, the two finger points
    may come from the slices up to ``neighbours`` levels away (same extreme), so the fingers
    can contact where the thumb's slice has no good finger points."""

    class Config(_Common):
        name: Literal["cross_slice"] = "cross_slice"
        neighbours: int = Field(1, ge=0, description="finger points from slices within this many levels")
        # The end caps first: the Allegro hand reaches the end cap of an object, pads pressing
        # inward along the axis, far more often than its sides, and the more directly the normals
        # face out along the axis, the more often.
        min_axial_normal: float = Field(
            0.4, ge=-1.0, le=1.0,
            description="every contact normal . the approach axis out of its end at least this (-1: no test)",
        )
        # On a thin rim or shell (the pan, the mask) no end-cap triplet is reachable: the relaxed
        # test admits the sides too.  0.4 goes first: the end caps are what the hand reaches most
        # often, which counts most when the candidate budget is small.
        relaxed_min_axial_normal: float | None = Field(
            0.0, ge=-1.0, le=1.0,
            description="with robot stages: when no candidate of min_axial_normal's search was taken, the search runs "
            "again with this (None: it does not)",
        )
        split: Literal["robot", "axis"] = Field(
            "robot", description="thumb and finger points told apart by their normal along the robot direction "
            "(thumb_normals; the paper's rule) or along the approach axis: thumb normals out of the object's end, "
            "finger normals back into it (a pinch across a thin wall: thumb outside, fingers inside)"
        )
        # On thin walls (the pan, the mask) the pinch, thumb outside and fingers inside, reaches
        # what the end-cap and relaxed passes do not (the reverse pinch, thumb inside, does not).
        pinch_pass: bool = Field(
            True, description="with robot stages: when no candidate of this sampler's own pass was taken, a pass "
            "with split: axis and no min_axial_normal test, before the relaxed one (convex solids have no finger "
            "points there: it costs them nothing)"
        )
        # A thin wall's end shows both its faces, about one point facing back per point facing
        # out; a solid end shows its outer face, few facing back.  0.6 lies between the two, and
        # the end-cap pass does not reach a thin wall's end.
        thin_wall_ratio: float = Field(
            0.6, gt=0.0, description="with robot stages and pinch_pass: a hand whose slices hold this many points "
            "facing back into the object along the axis per point facing out of it (a thin wall) gets no end-cap "
            "triplets (min_axial_normal > 0): the search goes straight to the pinch pass"
        )

        # 2: on a rim the index and middle side by side need 3.5 cm along it, more than the
        # +-1 cm of one neighbouring slice.
        fallback_neighbours: int | None = Field(
            2, ge=0, description="with robot stages: the later passes (pinch, relaxed) draw finger points from this "
            "many levels around the thumb's (None: neighbours)",
        )

    def passes(self, robot: bool = True) -> list["CrossSliceSampler"]:
        """The samplers of the search's passes, in order: with robot stages this one (a copy
        that leaves thin walls to the pinch pass when there is one), then :meth:`fallbacks`.
        Without (``robot=False``), this sampler itself, which samples thin walls too, then
        :meth:`fallbacks` (searched when it finds no grasp in force closure)."""
        rest = self.fallbacks()
        if not robot:
            return [self, *rest]
        first = CrossSliceSampler(self.config)
        first.skips_thin_walls = any(x.config.split == "axis" for x in rest)
        return [first, *rest]

    def relaxed(self) -> "CrossSliceSampler | None":
        """The sampler of the search's second pass (``relaxed_min_axial_normal``), or None."""
        lim = self.config.relaxed_min_axial_normal
        if lim is None or lim >= self.config.min_axial_normal:
            return None
        return CrossSliceSampler(self.config.model_copy(update={"min_axial_normal": lim, "pinch_pass": False, **self._wider()}))

    def _wider(self) -> dict:
        """The later passes' neighbours (``fallback_neighbours``)."""
        nb = self.config.fallback_neighbours
        return {} if nb is None else {"neighbours": nb}

    def pinch(self) -> "CrossSliceSampler | None":
        """The sampler of the search's pinch pass (``pinch_pass``), or None."""
        if not self.config.pinch_pass or self.config.split == "axis":
            return None
        update = {"split": "axis", "min_axial_normal": -1.0, "relaxed_min_axial_normal": None, "pinch_pass": False, **self._wider()}
        return CrossSliceSampler(self.config.model_copy(update=update))

    def fallbacks(self) -> list["CrossSliceSampler"]:
        """The samplers of the passes after this one's, in order: the pinch, then the relaxed
        end-cap test.  The pinch goes first: on the thin walls the end-cap pass leaves unsolved it
        is the likelier to succeed, and the passes together can outlast the query's time budget."""
        return [x for x in (self.pinch(), self.relaxed()) if x is not None]

    def pools(self, cloud, slices, level, r_dir):
        """The thumb and finger points of a level: by their normals (``split``), and in an end-cap
        pass whose hand has no end-cap points by that rule, the flat end face's by position
        (:func:`split_flat_cap`)."""
        st, sf = self._normal_pools(cloud, slices, level, r_dir)
        lim, out = self.config.min_axial_normal, outward_axis(slices)
        if self.config.split == "robot" and lim > 0.0 and not self._end_cap_visible(cloud, slices, r_dir, out, by_normals=True):
            ct, cf = split_flat_cap(cloud, slices.slices[level].indices, self._finger_levels(slices, level),
                                    self.thumb_direction(r_dir), self.config.normal_margin, out, lim)
            st, sf = np.union1d(st, ct), np.union1d(sf, cf)
        return st, sf

    def _finger_levels(self, slices, level) -> np.ndarray:
        k = self.config.neighbours
        lv = range(max(0, level - k), min(len(slices.slices), level + k + 1))
        return np.unique(np.concatenate([slices.slices[j].indices for j in lv]))

    def _normal_pools(self, cloud, slices, level, r_dir):
        m = self.config.normal_margin
        if self.config.split == "axis":
            # thumb: normal . outward > m (the outer face of the end); fingers: < -m (the inner face)
            d = -outward_axis(slices)
        else:
            d = self.thumb_direction(r_dir)
        st, _ = split_thumb_fingers(cloud, slices.slices[level].indices, d, m)
        _, sf = split_thumb_fingers(cloud, self._finger_levels(slices, level), d, m)
        return st, sf
