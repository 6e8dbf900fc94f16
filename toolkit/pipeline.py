"""A query's configuration: one block per strategy family, plus the cloud and the search.

``resolve_pipeline`` validates a ``pipeline:`` block (YAML, ``--config``) into a
:class:`Pipeline`; :func:`toolkit.query.run_query` runs a query with it.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, PositiveFloat, ValidationError

from .errors import ConfigError
from .objects import CloudConfig
from .registry import StrategyConfig, did_you_mean, format_validation_error
from .strategies import FAMILIES

STAGES = ("contacts", "ik", "plan", "execute")
# failed_stage values in pipeline order
FAIL_ORDER = ("cloud", "approach", "slicing", "triplets", "force_closure", "ik", "planning", "execution")


class SearchConfig(BaseModel):
    """Budgets and policies of the grasp search, Algorithm 3's loop (the ``search:`` block)."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    max_pairs_per_axis: int = Field(200_000, ge=1, description="most triplet pairs tested per approach axis")
    max_hulls_per_axis: int = Field(400, ge=1, description="most exact Q1 hulls built per approach axis")
    time_budget_s: float = Field(60.0, gt=0, description="wall-clock safety net for the whole query")
    max_candidates: int = Field(
        50, ge=1, description="most accepted grasps handed to IK/planning (not counting pairs the holding bound "
        "refuses before IK)")
    order: Literal["pairing", "best_bound"] = Field(
        "pairing",
        description="within a block of ~4000 pairs: the pairing's order (paper), or the highest Q1 bound first",
    )
    # a triplet's neighbours usually fail the same way: the arm or the palm cannot get there
    ik_exclusion_radius_m: float = Field(
        0.03, ge=0.0, le=0.2,
        description="after a hand's IK fails for a triplet, skip the triplets whose contacts are all within this "
        "of it (0: only that triplet)",
    )
    # another arm branch or hand shape may reach the pre-grasp where the first solution folds
    # the forearm onto the wrist
    ik_alternatives: int = Field(
        2, ge=0, le=10,
        description="when a candidate's plan fails: further IK solutions of the same contacts, per hand, that are "
        "planned before the search moves on (0: none)",
    )
    screen_holding: bool = Field(
        True, description="with stage execute: before planning, refuse IK solutions whose holding margin fails the "
        "metric's thresholds (metric holding: gravity_threshold, disturbance_threshold); the search moves on",
    )
    execute_unholdable: bool = Field(
        False, description="a refused solution may still be executed: after screen_max_skips refusals the screen is "
        "off, and when the search ends without an execution the refused ones are planned, largest margin first",
    )
    rank_holdable: int = Field(
        3, ge=1, le=20, description="with stage execute: collect this many IK solutions that pass the holding screen, "
        "then plan and execute them by margin, largest first (1: the first that passes)",
    )
    # A fingertip's normal force is the finger torque over its lever: [0.07, 0.035] refused no
    # pair whose IK solution passed the screen on generated shapes (README). Off by default:
    # it saves IK calls, not time, and the search then reaches fewer holdable grasps.
    contact_screen_levers_m: tuple[PositiveFloat, PositiveFloat] | None = Field(
        None, description="with screen_holding: before IK, refuse a force-closure pair whose contacts fail the "
        "holding thresholds even with each index and middle fingertip pressing the finger torque over the first "
        "lever (m) and each thumb over the second (e.g. [0.07, 0.035]; null: no pre-screen; larger levers refuse more)",
    )
    max_refused_pairs: int = Field(
        100, ge=1, description="most force-closure pairs the holding bound refuses before IK in one pass of the "
        "search; then the pass ends as when max_candidates were handed on",
    )
    screen_max_skips: int = Field(
        5, ge=0, description="with execute_unholdable: after this many refused solutions the screen is off (the next "
        "IK solution is planned and executed, its verdict the physical one)",
    )


DEFAULTS: dict[str, dict[str, Any]] = {
    # fixed_v, not the paper's closest_to_v: the PCA axis tilts on box-like objects so that one
    # hand's extreme is next to the table (README: the default pipeline)
    "approach": {"name": "fixed_v"},
    "slicer": {"name": "planar"},
    "sampler": {"name": "cross_slice"},
    "pairing": {"name": "level_by_level"},
    "metric": {"name": "ferrari_canny"},
    "ik": {"name": "analytic"},
    "planner": {"name": "rrt_connect"},
    "controller": {"name": "squeeze_offset"},
    # a cloud file's collision and physics model for the robot stages (meshes are their own)
    "reconstruction": {"name": "hull"},
}
STRATEGY_FAMILIES = tuple(DEFAULTS)
ROBOT_FAMILIES = ("ik", "planner", "controller")  # validated when a robot stage is run
PIPELINE_KEYS = ("cloud", "search") + STRATEGY_FAMILIES
#: the block of earlier versions, and where its keys went
_MOVED = {"execution": "the execution block is gone: its parameters are the controller's (controller: {name: "
                       "balanced_grip, ...}), the holding screen is search.screen_holding and search.screen_max_skips, "
                       "and the friction is the object's (--friction, objects: [{path, friction}])"}


@dataclass(frozen=True)
class Pipeline:
    cloud: CloudConfig
    search: SearchConfig
    strategies: dict[str, dict[str, Any]]  # family -> raw spec (validated lazily for robot families)
    where: str = "pipeline"  # how error messages name this block (e.g. "exp.yaml:variants[1]")

    def config(self, family: str) -> StrategyConfig:
        return FAMILIES[family].config(self.strategies[family], where=f"{self.where}.{family}")

    def build(self, family: str):
        cfg = self.config(family)
        return FAMILIES[family].get(cfg.name)(cfg)

    def build_metric(self, friction: float):
        """The metric with the object's ``friction`` where its block leaves ``mu`` unset (None):
        the force-closure test assumes the object's friction unless told otherwise."""
        cfg = self.config("metric")
        if "mu" in type(cfg).model_fields and getattr(cfg, "mu") is None:
            cfg = cfg.model_copy(update={"mu": float(friction)})
        return FAMILIES["metric"].get(cfg.name)(cfg)

    def as_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"cloud": self.cloud.model_dump(), "search": self.search.model_dump()}
        for fam in STRATEGY_FAMILIES:
            try:
                out[fam] = self.config(fam).model_dump()
            except ConfigError:
                out[fam] = dict(self.strategies[fam])
        return out


def resolve_pipeline(raw: Mapping[str, Any] | None = None, where: str = "pipeline", validate_robot: bool = False) -> Pipeline:
    """Validate a ``pipeline:`` block, filling defaults; errors name the key at fault.

    A block that names a different strategy replaces the default block; one that gives
    only parameters (no ``name``) updates the default strategy's parameters."""
    raw = dict(raw or {})
    moved = sorted(set(raw) & set(_MOVED))
    if moved:
        raise ConfigError(f"{where}.{moved[0]}: {_MOVED[moved[0]]}")
    unknown = set(raw) - set(PIPELINE_KEYS)
    if unknown:
        raise ConfigError(f"{where}.{sorted(unknown)[0]}: unknown key; allowed: {', '.join(PIPELINE_KEYS)}")
    try:
        cloud = CloudConfig(**_mapping(raw.get("cloud", {}), f"{where}.cloud"))
    except ValidationError as e:
        raise ConfigError(format_validation_error(f"{where}.cloud", e)) from None
    try:
        search = SearchConfig(**_mapping(raw.get("search", {}), f"{where}.search"))
    except ValidationError as e:
        raise ConfigError(format_validation_error(f"{where}.search", e)) from None
    strategies = {}
    for fam in STRATEGY_FAMILIES:
        spec = raw.get(fam)
        if spec is None:
            spec = DEFAULTS[fam]
        elif isinstance(spec, str):
            spec = {"name": spec}
        else:
            spec = _mapping(spec, f"{where}.{fam}")
            if "name" not in spec:
                spec = {**DEFAULTS[fam], **spec}
        strategies[fam] = dict(spec)
    p = Pipeline(cloud, search, strategies, where)
    for fam in STRATEGY_FAMILIES:
        if validate_robot or fam not in ROBOT_FAMILIES:
            p.config(fam)
    return p


def override(p: Pipeline, family: str, name: str) -> Pipeline:
    """The pipeline with ``family`` switched to strategy ``name`` (default parameters)."""
    s = dict(p.strategies)
    s[family] = {"name": name}
    q = replace(p, strategies=s)
    q.config(family)
    return q


def with_params(p: Pipeline, family: str, where: str, **params: Any) -> Pipeline:
    """The pipeline with ``params`` set in ``family``'s block (validated: errors name ``where``)."""
    s = dict(p.strategies)
    s[family] = {**s[family], **params}
    q = replace(p, strategies=s)
    try:
        q.config(family)
    except ConfigError as e:
        raise ConfigError(f"{where}: {e}") from None
    return q


def _mapping(v: Any, where: str) -> dict:
    if not isinstance(v, Mapping):
        raise ConfigError(f"{where}: expected a mapping, got {type(v).__name__} {v!r}")
    return dict(v)




def stages_upto(last: str) -> tuple[str, ...]:
    if last not in STAGES:
        raise ConfigError(f"--stages: unknown stage {last!r}{did_you_mean(last, STAGES)}; allowed: {', '.join(STAGES)}")
    return STAGES[: STAGES.index(last) + 1]
