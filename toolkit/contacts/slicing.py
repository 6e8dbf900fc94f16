"""Slicers (paper Section V-B): two sets of slices, one per hand, at the two extremes along a."""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import Field

from .families import SLICER
from ..registry import Strategy, StrategyConfig
from .types import Cloud, SearchContext, Slice, SliceSet


def _slab_indices(order: np.ndarray, s_sorted: np.ndarray, centres: np.ndarray, half: float) -> list[np.ndarray]:
    lo = np.searchsorted(s_sorted, centres - half, side="left")
    hi = np.searchsorted(s_sorted, centres + half, side="right")
    return [np.sort(order[a:b]) for a, b in zip(lo, hi)]


@SLICER.register("planar")
class PlanarSlicer(Strategy):
    """The paper's slicer: a plane normal to a at each extreme, stepped by d towards O.

    Points within ``thickness_m / 2`` of a plane form a slice; at most ``max_slices``
    slices per extreme (default: as deep as the finger length, ``floor(L / d) + 1``),
    never past the barycenter O."""

    class Config(StrategyConfig):
        name: Literal["planar"] = "planar"
        step_m: float = Field(0.01, gt=0, description="d: distance between consecutive planes")
        thickness_m: float = Field(0.004, gt=0, description="slab width around each plane")
        max_slices: int | None = Field(None, ge=1, description="MaxSlice; None: from the finger length")

    def max_slices(self, ctx: SearchContext) -> int:
        c = self.config
        if c.max_slices is not None:
            return c.max_slices
        return int(np.floor(ctx.hand.finger_length_m / c.step_m + 1e-9)) + 1

    def compute(self, cloud: Cloud, axis: np.ndarray, origin: np.ndarray, ctx: SearchContext) -> dict[str, SliceSet]:
        c = self.config
        if len(cloud) == 0:
            return {side: SliceSet(side, axis, ()) for side in ("right", "left")}
        s = (cloud.points - origin) @ axis
        order = np.argsort(s, kind="stable")
        s_sorted = s[order]
        k = np.arange(self.max_slices(ctx))
        out = {}
        for side, extreme, sign in (("right", s_sorted[-1], -1.0), ("left", s_sorted[0], 1.0)):
            centres = extreme + sign * k * c.step_m
            keep = centres * np.sign(extreme) - c.thickness_m / 2 > 0  # the whole slab on this side of O
            offsets = (k * c.step_m)[keep]
            idx = _slab_indices(order, s_sorted, centres[keep], c.thickness_m / 2)
            slices = tuple(Slice(int(i), float(off), ix.astype(np.int64)) for i, (off, ix) in enumerate(zip(offsets, idx)))
            out[side] = SliceSet(side, axis, slices)
        return out
