"""The contact search's strategy families: one protocol and one registry each.

A strategy is chosen by name in its family's block of a pipeline (``approach: {name: fixed_v}``).
:class:`~toolkit.registry.Registry` refuses a class without its protocol's methods.  The
registries hold what has been imported: read them through :mod:`toolkit.strategies`, which
imports every built-in strategy first.  Arrays are world frame, metres.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from ..registry import Registry
from .types import Approach, Cloud, Quality, SearchContext, SliceSet, Triplets


@runtime_checkable
class ApproachStrategy(Protocol):
    def compute(self, cloud: Cloud, ctx: SearchContext) -> Approach:
        """The approach axes to try, in order, and the barycenter."""


@runtime_checkable
class SlicerStrategy(Protocol):
    def compute(self, cloud: Cloud, axis: np.ndarray, origin: np.ndarray, ctx: SearchContext) -> dict[str, SliceSet]:
        """``{"right": SliceSet, "left": SliceSet}``: the slices at the +axis and -axis extremes."""


@runtime_checkable
class SamplerStrategy(Protocol):
    def sample_slice(self, cloud: Cloud, slices: SliceSet, level: int, r_dir: np.ndarray, ctx: SearchContext,
                     rng: np.random.Generator) -> Triplets:
        """The (thumb, index, middle) triplets of one hand at one slice level."""

    def passes(self, robot: bool = True) -> list[SamplerStrategy]:
        """The samplers of the search's passes, in order, this one's first (``robot``: the
        query has robot stages, whose failures a later, looser pass may get round)."""


@runtime_checkable
class PairingStrategy(Protocol):
    def order(self, n_right: int, n_left: int) -> list[tuple[int, int]]:
        """The (right level, left level) pairs to search, in order, none twice."""


@runtime_checkable
class MetricStrategy(Protocol):
    def evaluate(self, points: np.ndarray, normals: np.ndarray, object_center: np.ndarray, object_radius: float,
                 screen: bool = False) -> Quality:
        """Quality of the contacts ``points`` (k, 3) with outward unit ``normals`` (k, 3); 0
        without force closure.  ``screen``: a value below the threshold may be an upper bound."""

    def wrench_screen(self):
        """A :class:`~toolkit.contacts.metric.WrenchScreen` when the search may screen pairs in
        wrench space for this metric (vectorised bounds, hull facets), else None."""


APPROACH = Registry("approach", "approach axis a and the order in which axes are tried", ApproachStrategy)
SLICER = Registry("slicer", "two sets of slices, one per hand", SlicerStrategy)
SAMPLER = Registry("sampler", "thumb-index-middle triplets per slice", SamplerStrategy)
PAIRING = Registry("pairing", "order in which right/left slice levels are paired", PairingStrategy)
METRIC = Registry("metric", "force-closure test and grasp quality", MetricStrategy)
