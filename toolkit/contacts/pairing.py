"""Pairing strategies: the order in which right/left slice levels are combined (Fig. 5)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from .families import PAIRING
from ..registry import Strategy, StrategyConfig


@PAIRING.register("level_by_level")
class LevelByLevel(Strategy):
    """The paper's Fig. 5: slice levels paired outward-in, both hands at the same level first:
    (0,0), (1,1), (0,1), (1,0), (2,2), (1,2), (2,1), (0,2), (2,0) ... (by deepest level, then
    level gap), so the grasping points stay as level as possible; at most ``max_level_gap`` apart."""

    class Config(StrategyConfig):
        name: Literal["level_by_level"] = "level_by_level"
        max_level_gap: int | None = Field(None, ge=0, description="skip level pairs further apart; None: no limit")

    def order(self, n_right: int, n_left: int) -> list[tuple[int, int]]:
        pairs = [(i, j) for i in range(n_right) for j in range(n_left)]
        gap = self.config.max_level_gap
        if gap is not None:
            pairs = [(i, j) for i, j in pairs if abs(i - j) <= gap]
        return sorted(pairs, key=lambda p: (max(p), abs(p[0] - p[1]), p[0]))


@PAIRING.register("same_level")
class SameLevel(Strategy):
    """Only level pairs (i, i): both hands exactly as deep into the object."""

    class Config(StrategyConfig):
        name: Literal["same_level"] = "same_level"

    def order(self, n_right: int, n_left: int) -> list[tuple[int, int]]:
        return [(i, i) for i in range(min(n_right, n_left))]
