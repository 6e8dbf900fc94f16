"""Algorithm 1 end to end: object -> cloud -> approach axes -> slices -> triplets -> grasp search,
then the robot stages (IK, planning, execution) on each candidate until one passes.

``Pipeline`` is validated configuration (one block per strategy family);
``run_query`` runs one query and returns a :class:`toolkit.result.GraspResult`.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from .cloud import Cloud
from .contacts.search import SearchCounts, candidate_grasps
from .contacts.types import SearchContext
from .errors import ConfigError
from .objects import CloudConfig, LoadedObject, load_object, make_cloud
from .registry import FAMILIES, StrategyConfig, format_validation_error
from .result import GraspResult, SearchTrace, Timings
from .robot.description import RobotDescription, default_description

STAGES = ("contacts", "ik", "plan", "execute")
# failed_stage values in pipeline order
FAIL_ORDER = ("cloud", "approach", "slicing", "triplets", "force_closure", "ik", "planning", "execution")


class SearchConfig(BaseModel):
    """Budgets of the grasp search (the ``search:`` block)."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    max_pairs_per_axis: int = Field(200_000, ge=1, description="most triplet pairs tested per approach axis")
    max_hulls_per_axis: int = Field(400, ge=1, description="most exact Q1 hulls built per approach axis")
    time_budget_s: float = Field(60.0, gt=0, description="wall-clock safety net for the whole query")
    max_candidates: int = Field(50, ge=1, description="most accepted grasps handed to IK/planning")
    order: Literal["pairing", "best_bound"] = Field(
        "pairing",
        description="within a block of ~4000 pairs: the pairing's order (paper), or the highest Q1 bound first",
    )
    # Measured on 44 catalog queries (11 objects x 4 seeds, stages up to IK): with 0.03 IK was
    # found for 36 against 35 with 0, and the duck's solved queries took 5-9 IK calls against
    # 11-36 (a triplet's neighbours usually fail the same way: the arm or the palm cannot get there)
    ik_exclusion_radius_m: float = Field(
        0.03, ge=0.0, le=0.2,
        description="after a hand's IK fails for a triplet, skip the triplets whose contacts are all within this "
        "of it (0: only that triplet)",
    )
    # The pan's rim pinch of seed 0 (bench plan --seeds 4 --execute) had IK but no path: the
    # first IK solution's forearm meets its wrist at every pre-grasp retreat; the next solution
    # of the same contacts has a path (planned 42 -> 43 of 44)
    ik_alternatives: int = Field(
        2, ge=0, le=10,
        description="when a candidate's plan fails: further IK solutions of the same contacts, per hand, that are "
        "planned before the search moves on (0: none)",
    )


DEFAULTS: dict[str, dict[str, Any]] = {
    # fixed_v, not the paper's closest_to_v: on 22 queries (11 catalog objects x 2 seeds,
    # cross_slice, analytic IK) IK was solved for 18 with fixed_v against 14 with closest_to_v,
    # whose PCA axis tilts on box-like objects so that one hand's extreme is next to the table.
    "approach": {"name": "fixed_v"},
    "slicer": {"name": "planar"},
    "sampler": {"name": "cross_slice"},
    "pairing": {"name": "level_by_level"},
    "metric": {"name": "ferrari_canny"},
    "ik": {"name": "analytic"},
    "planner": {"name": "rrt_connect"},
}
STRATEGY_FAMILIES = tuple(DEFAULTS)
PIPELINE_KEYS = ("cloud", "search", "execution") + STRATEGY_FAMILIES


@dataclass(frozen=True)
class Pipeline:
    cloud: CloudConfig
    search: SearchConfig
    strategies: dict[str, dict[str, Any]]  # family -> raw spec (validated lazily for robot families)
    where: str = "pipeline"  # how error messages name this block (e.g. "exp.yaml:variants[1]")
    execution: dict[str, Any] = field(default_factory=dict)  # ExecutionConfig parameters (validated)

    def config(self, family: str) -> StrategyConfig:
        return FAMILIES[family].config(self.strategies[family], where=f"{self.where}.{family}")

    def build(self, family: str):
        cfg = self.config(family)
        return FAMILIES[family].get(cfg.name)(cfg)

    def as_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"cloud": self.cloud.model_dump(), "search": self.search.model_dump()}
        if self.execution:
            out["execution"] = dict(self.execution)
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
    execution = _mapping(raw.get("execution", {}), f"{where}.execution")
    if execution:
        from .robot.execution import ExecutionConfig

        try:
            ExecutionConfig(**execution)
        except ValidationError as e:
            raise ConfigError(format_validation_error(f"{where}.execution", e)) from None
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
    p = Pipeline(cloud, search, strategies, where, execution)
    for fam in ("approach", "slicer", "sampler", "pairing", "metric") + (("ik", "planner") if validate_robot else ()):
        p.config(fam)
    return p


def override(p: Pipeline, family: str, name: str) -> Pipeline:
    """The pipeline with ``family`` switched to strategy ``name`` (default parameters)."""
    s = dict(p.strategies)
    s[family] = {"name": name}
    q = replace(p, strategies=s)
    q.config(family)
    return q


def _mapping(v: Any, where: str) -> dict:
    if not isinstance(v, Mapping):
        raise ConfigError(f"{where}: expected a mapping, got {type(v).__name__} {v!r}")
    return dict(v)


class LazyTriplets:
    """The triplets of one slice set, sampled the first time a level is asked for."""

    def __init__(self, make, n_levels: int):
        self._make, self._n = make, n_levels
        self._levels: dict[int, object] = {}
        self.elapsed_s = 0.0

    def __len__(self) -> int:
        return self._n

    def __getitem__(self, k: int):
        if k not in self._levels:
            t = time.perf_counter()
            self._levels[k] = self._make(k)
            self.elapsed_s += time.perf_counter() - t
        return self._levels[k]

    @property
    def n_triplets(self) -> int:
        return sum(len(t) for t in self._levels.values())


@dataclass
class _Progress:
    deepest: int = -1  # index into FAIL_ORDER of the deepest stage passed

    def passed(self, stage: str) -> None:
        self.deepest = max(self.deepest, FAIL_ORDER.index(stage))

    def failed_stage(self) -> str:
        return FAIL_ORDER[min(self.deepest + 1, len(FAIL_ORDER) - 1)]


def stages_upto(last: str) -> tuple[str, ...]:
    if last not in STAGES:
        raise ConfigError(f"--stages: unknown stage {last!r}; allowed: {', '.join(STAGES)}")
    return STAGES[: STAGES.index(last) + 1]


def run_query(
    obj: LoadedObject | str,
    pipeline: Pipeline | None = None,
    seed: int = 0,
    stages: tuple[str, ...] | str = "contacts",
    description: RobotDescription | None = None,
    scale: float | None = None,
    record: bool = False,
) -> GraspResult:
    """One bimanual grasp query (Algorithm 1 with Algorithm 3's downstream checks).
    ``record``: render frames of the execution (``result.frames``) in a world loaded with the
    robot's visual meshes (the process's shared world, kept for the pictures of the result)."""
    t_start = time.perf_counter()
    pipeline = pipeline or resolve_pipeline()
    stages = stages_upto(stages) if isinstance(stages, str) else tuple(stages)
    description = description or default_description()
    if isinstance(obj, str):
        obj = load_object(obj, scale=scale, position=description.object_position)
    robot = None
    if len(stages) > 1:
        try:
            from .robot_stages import RobotStages  # the simulator only when a robot stage is asked for
        except ImportError:
            raise ConfigError(
                f"stage {stages[1]!r} needs the robot stages, which this version does not have yet; "
                "use --stages contacts"
            ) from None

        robot = RobotStages.create(obj, pipeline, description, stages, seed, record=record)

    ss = np.random.SeedSequence(seed)
    rng_cloud, rng_sampler = (np.random.default_rng(s) for s in ss.spawn(2))
    timings = Timings()
    counts: dict[str, int] = dict.fromkeys(
        ("slices_right", "slices_left", "triplets_right", "triplets_left", "pairs_tested", "fc_pairs", "ik_calls"), 0
    )
    result = GraspResult.start(obj, seed, stages)
    prog = _Progress()

    td: dict[str, float] = {}
    pts, normals, _ = make_cloud(obj, pipeline.cloud, rng_cloud, td)
    timings.cloud, timings.normals = td["cloud"], td["normals"]
    if pipeline.cloud.bottom_clearance_m > 0:  # fingers cannot get under what the object rests on
        keep = pts[:, 2] > pts[:, 2].min() + pipeline.cloud.bottom_clearance_m
        pts, normals = pts[keep], normals[keep]
    cloud = Cloud(pts, normals)
    result.n_points = len(cloud)
    prog.passed("cloud")

    ctx = SearchContext.from_description(description)
    approach = pipeline.build("approach")
    slicer = pipeline.build("slicer")
    sampler = pipeline.build("sampler")
    # a sampler that prefers some triplets (cross_slice: the end caps) may offer other passes
    # (cross_slice: a pinch, a looser end-cap test), searched in turn when the passes before
    # found no grasp: none the robot can take with robot stages, none in force closure without
    # (on single-view scans the mask then has one in 30 of 30 seeds instead of 23, the pan in
    # 8 instead of 0; a query the first pass answers is unchanged)
    passes = sampler.passes(robot is not None) if hasattr(sampler, "passes") else [sampler]
    pairing = pipeline.build("pairing")
    metric = pipeline.build("metric")

    t = time.perf_counter()
    ap = approach.compute(cloud, ctx)
    timings.approach = (time.perf_counter() - t) * 1e3
    prog.passed("approach")

    sc = SearchCounts()
    deadline = t_start + pipeline.search.time_budget_s
    goal = FAIL_ORDER.index(_last_fail_stage(stages))
    try:
        for i_pass, sampler in enumerate(passes):
            n_candidates = 0  # each pass has the candidate budget
            if i_pass and robot is not None:
                robot.new_pass()
            for axis in ap.axes:
                if result.approach_axis is None:
                    result.approach_axis = axis
                t = time.perf_counter()
                sets = slicer.compute(cloud, axis, ap.origin, ctx)
                timings.slicing += (time.perf_counter() - t) * 1e3
                nonempty = {s: [x for x in sets[s].slices if len(x.indices) > 0] for s in sets}
                counts["slices_right"] += len(nonempty["right"])
                counts["slices_left"] += len(nonempty["left"])
                if not nonempty["right"] or not nonempty["left"]:
                    continue
                prog.passed("slicing")
                r_dir = ctx.robot_direction(ap.origin, axis)
                trip = {
                    s: LazyTriplets(lambda k, s=s: sampler.sample_slice(cloud, sets[s], k, r_dir, ctx, rng_sampler), len(sets[s].slices))
                    for s in ("right", "left")
                }
                order = pairing.order(len(trip["right"]), len(trip["left"]))
                s_before = sc.search_s
                gen = candidate_grasps(
                    cloud, trip["right"], trip["left"], order, metric, axis, sc, deadline,
                    pipeline.search.max_pairs_per_axis, pipeline.search.max_hulls_per_axis,
                    best_bound_first=pipeline.search.order == "best_bound",
                    exclude=(lambda t: robot.excluded(t, cloud.points)) if robot is not None else None,
                )
                if result.trace is None or result.grasp is None:
                    result.trace = SearchTrace(cloud, axis, ap.origin, r_dir, sets)
                for grasp in gen:
                    prog.passed("force_closure")
                    if result.grasp is None or robot is None:
                        result.grasp, result.approach_axis = grasp, axis
                        result.trace = SearchTrace(cloud, axis, ap.origin, r_dir, sets)
                    if robot is None:
                        break
                    ok = robot.try_candidate(grasp, result, timings, counts, prog)
                    n_candidates += 1
                    if ok or robot.stop or n_candidates >= pipeline.search.max_candidates:
                        if ok or robot.stop:  # report the grasp that was executed, held or not
                            result.grasp, result.approach_axis = grasp, axis
                            result.trace = SearchTrace(cloud, axis, ap.origin, r_dir, sets)
                        break
                t_trip = trip["right"].elapsed_s + trip["left"].elapsed_s
                timings.triplets += t_trip * 1e3
                timings.grasp_search += (sc.search_s - s_before) * 1e3
                nr, nl = trip["right"].n_triplets, trip["left"].n_triplets
                counts["triplets_right"] += nr
                counts["triplets_left"] += nl
                if nr and nl:
                    prog.passed("triplets")
                if prog.deepest >= goal or n_candidates >= pipeline.search.max_candidates or (robot is not None and robot.stop):
                    break
                if time.perf_counter() > deadline:
                    break
            if prog.deepest >= goal or (robot is not None and robot.stop) or time.perf_counter() > deadline:
                break
        if robot is not None and prog.deepest < goal:
            fallback = robot.try_fallback(result, timings, prog, counts)
            if fallback is not None:
                result.grasp, result.approach_axis = fallback, fallback.axis
    finally:
        if robot is not None:
            result.frames = robot.frames
            robot.close()
    counts["pairs_tested"], counts["fc_pairs"] = sc.pairs_tested, sc.fc_pairs
    result.counts = counts
    result.success = prog.deepest >= goal
    result.failed_stage = None if result.success else prog.failed_stage()
    timings.total = (time.perf_counter() - t_start) * 1e3
    result.timings = timings
    return result


def _last_fail_stage(stages: tuple[str, ...]) -> str:
    return {"contacts": "force_closure", "ik": "ik", "plan": "planning", "execute": "execution"}[stages[-1]]
