"""Experiment files: objects x variants x trials, validated before anything runs.

An experiment file (shared/INTERFACE.md, "Experiment files") is YAML::

    name: ablation
    objects: [rugbyball, meshes/part.stl, {path: scan.ply, scale: 0.001}]
    trials: 10
    seed: 0
    stages: ik                   # contacts | ik | plan | execute (the deepest stage run)
    pipeline: {search: {max_candidates: 5}, metric: {mu: 0.4}}
    variants:                    # each overrides blocks of pipeline:
      - {name: dls, ik: {name: dls, time_budget_s: 0.5}}
    grid:                        # dotted paths -> values; cartesian product, names like mu=0.3
      pipeline.metric.mu: [0.3, 0.6]
    executor: {name: process, workers: 2}
    output: results/ablation

Resolution rules (all documented here, relied on by :mod:`toolkit.runner`):

* ``objects``: a catalog name (``toolkit objects``) or a mesh / point-cloud path, relative to the
  experiment file's folder; ``{path: ..., scale: ..., mass: ..., friction: ...}`` adds a scale and
  the object's true mass (kg) and Coulomb friction, which physics uses (default: the catalog's, or
  1 kg and 0.4 for a file). A path that exists wins over a catalog name. Each object is labelled
  by its catalog name or file stem (``@scale`` appended when a scale is given, then ``[m=2,mu=0.3]``
  when a mass or friction is); labels must be unique. The same object with another mass or
  friction keeps its trial seeds (an ablation over the true friction sees the same contacts).
* ``variants``: a block that names a different strategy replaces the pipeline's block; a block
  with the same name, or without ``name``, updates its parameters (``cloud`` and ``search`` are
  always updated). A bare string is a strategy name (``ik: dls``).
* ``grid``: keys ``pipeline.<block>.<parameter>`` (``pipeline.ik.name`` switches the strategy),
  values a non-empty list. The variants are the cartesian product of the grid values (keys in
  file order), applied after the variant's own overrides when ``variants:`` is also given. Names
  are ``<param>=<value>`` (``<block>=<value>`` for ``name``; ``<block>.<param>=`` when two keys
  share a parameter name) joined by ``,`` and prefixed by the variant's name (``dls,mu=0.3``).
  Neither ``variants`` nor ``grid``: one variant named ``default``.
* ``executor``: ``serial`` (the default), ``process`` (``workers`` default: every core) or
  ``ray`` (needs ``pip install -e .[ray]``). Ray's ``address``: ``local`` (the default: a private
  local instance with ``workers`` CPUs, shut down at the end), ``auto`` (the cluster this machine
  is set up for, ``RAY_ADDRESS`` or ``ray start``'s, else a private local instance) or
  ``HOST:PORT`` / ``ray://HOST:PORT`` (that cluster, which must be running).
  :class:`toolkit.runner.RayExecutor` has the details.
* ``output``: default ``results/<name>``; a relative ``output`` is relative to the current
  working directory (as every path on the command line), not to the experiment file.
* Trial seeds: trial ``t`` of an object gets ``SeedSequence(seed, spawn_key=(crc32(label), t))``,
  the same in every variant, and unchanged when objects are added, removed or reordered (the
  label without its mass and friction).

Every error is one :class:`~toolkit.errors.ConfigError` line naming the file and the key path,
e.g. ``ablation.yaml:variants[2].ik.name: unknown ik strategy 'nope'; known: analytic, dls, ...``.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import re
import zlib
from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from .errors import ConfigError, InputError
from .registry import did_you_mean
from .catalog import MAX_FRICTION
from .pipeline import PIPELINE_KEYS, ROBOT_FAMILIES, STAGES, STRATEGY_FAMILIES, Pipeline, resolve_pipeline

#: stages an experiment can run up to
AVAILABLE_STAGES = STAGES
DEFAULT_STAGES = "ik"
DEFAULT_VARIANT = "default"
#: blocks whose variant overrides always update parameters (never replace the block)
_MERGED_BLOCKS = ("cloud", "search")
_ROBOT_FAMILIES = {"ik": "ik", "plan": "planner", "execute": "controller"}  # stage -> strategy family it needs
_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.=+\-,]*$")
#: executor.address: local, auto, HOST:PORT ([IPv6]:PORT) or ray://HOST[:PORT] (Ray Client)
_RAY_ADDRESS_RE = re.compile(r"^(local|auto|([^\s:/\[\]]+|\[[0-9A-Fa-f:.]+\]):\d+|ray://([^\s:/\[\]]+|\[[0-9A-Fa-f:.]+\])(:\d+)?)$")
TOP_KEYS = ("name", "objects", "trials", "seed", "stages", "pipeline", "variants", "grid", "executor", "output")


# ----------------------------------------------------------------------------- file model
RAY_MISSING = "executor ray needs `pip install -e .[ray]` (ray is not installed)"


def ray_available() -> bool:
    """Whether ray can be imported, found without importing it (that is slow)."""
    import importlib.util

    try:
        return importlib.util.find_spec("ray") is not None
    except ValueError:  # a module "ray" without a spec
        return False


class ExecutorSpec(BaseModel):
    """How trials are run (the ``executor:`` block)."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)
    name: Literal["serial", "process", "ray"] = "serial"
    workers: int | None = Field(
        None, ge=1, description="process/ray: parallel trials (default: every core; a Ray cluster: its CPUs)"
    )
    address: str | None = Field(
        None, min_length=1,
        description="ray: local (the default: a private local instance), auto (the running cluster, else local) "
        "or HOST:PORT / ray://HOST:PORT",
    )


class ObjectSpec(BaseModel):
    """One entry of ``objects:`` in its long form."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)
    path: str | None = Field(None, min_length=1)
    paths: list[str] | None = Field(None, min_length=1, description="point-cloud files: views of one object, fused")
    viewpoints: list[list[float]] | None = Field(None, description="with paths: each file's camera position (its coordinates)")
    scale: float | None = Field(None, gt=0, allow_inf_nan=False)
    mass: float | None = Field(None, gt=0, allow_inf_nan=False, description="kg")
    friction: float | None = Field(None, gt=0, le=MAX_FRICTION, allow_inf_nan=False, description="Coulomb coefficient")


class ExperimentFile(BaseModel):
    """The top level of an experiment file; lists and mappings are checked item by item below."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)
    name: str = Field(min_length=1)
    objects: list[Any] = Field(min_length=1)
    trials: int = Field(ge=1)
    seed: int = Field(0, ge=0)
    stages: str = DEFAULT_STAGES
    pipeline: dict[str, Any] = Field(default_factory=dict)
    variants: list[Any] = Field(default_factory=list)
    grid: dict[str, list[Any]] = Field(default_factory=dict)
    executor: ExecutorSpec = ExecutorSpec()
    output: str | None = None


# ----------------------------------------------------------------------------- resolved values
#: most objects a process keeps loaded (ObjectRef.load), least recently used dropped first
MAX_LOADED_OBJECTS = 32
_LOADED: dict["ObjectRef", Any] = {}


@dataclass(frozen=True)
class ObjectRef:
    """An object of the experiment, resolved (not loaded): what a worker needs to load it."""

    label: str  # unique within the experiment; the ``object`` column of trials.csv
    ref: str  # as written in the file
    scale: float | None
    base_dir: str  # the experiment file's folder (relative paths)
    kind: Literal["catalog", "file", "generated", "views"]
    mass_kg: float | None = None  # the object's true mass and friction (None: the catalog's or the default)
    friction: float | None = None
    seed_label: str | None = None  # the label the trial seeds come from (default: label)
    paths: tuple[str, ...] | None = None  # kind views: the files (as written) and their viewpoints
    viewpoints: tuple[tuple[float, ...], ...] | None = None

    def load(self):
        """The :class:`~toolkit.objects.LoadedObject` (placed at the workspace point), loaded once
        per process and then shared, as the immutable value it is: by the validation and every
        trial of a serial run, by every trial of a worker (a file changed meanwhile is not read
        again by that process)."""
        obj = _LOADED.pop(self, None)
        if obj is None and self.kind == "views":
            from .objects import load_views

            obj = load_views(list(self.paths), [list(v) for v in self.viewpoints], scale=self.scale,
                             base_dir=Path(self.base_dir), mass_kg=self.mass_kg, friction=self.friction)
        elif obj is None:
            from .objects import load_object

            obj = load_object(self.ref, scale=self.scale, base_dir=Path(self.base_dir), mass_kg=self.mass_kg,
                              friction=self.friction)
        _LOADED[self] = obj  # most recently used last
        while len(_LOADED) > MAX_LOADED_OBJECTS:
            del _LOADED[next(iter(_LOADED))]
        return obj

    def as_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"label": self.label, "ref": self.ref, "kind": self.kind}
        if self.kind == "file":
            d["path"] = str(Path(self.base_dir) / self.ref) if not Path(self.ref).is_absolute() else self.ref
        if self.kind == "views":
            d["paths"] = [str(Path(self.base_dir) / p) if not Path(p).is_absolute() else p for p in self.paths]
            d["viewpoints"] = [list(v) for v in self.viewpoints]
        if self.scale is not None:
            d["scale"] = self.scale
        if self.mass_kg is not None:
            d["mass"] = self.mass_kg
        if self.friction is not None:
            d["friction"] = self.friction
        return d


@dataclass(frozen=True)
class Variant:
    name: str
    pipeline: Pipeline

    def config(self) -> dict[str, Any]:
        """The full pipeline with every default filled in (plain YAML/JSON types)."""
        return _plain(self.pipeline.as_dict())

    def strategy_names(self) -> dict[str, str]:
        """family -> strategy name (``cloud`` is surface or scan)."""
        names = {"cloud": self.pipeline.cloud.name}
        names.update({fam: str(self.pipeline.strategies[fam].get("name", "")) for fam in STRATEGY_FAMILIES})
        return names


@dataclass(frozen=True)
class Experiment:
    path: Path  # the experiment file (absolute)
    name: str
    objects: tuple[ObjectRef, ...]
    variants: tuple[Variant, ...]
    trials: int
    seed: int
    stages: tuple[str, ...]  # e.g. ("contacts", "ik")
    executor: ExecutorSpec
    output: Path  # absolute

    @property
    def n_trials(self) -> int:
        return len(self.objects) * len(self.variants) * self.trials

    def trial_seed(self, obj: ObjectRef | str, trial: int) -> int:
        """The seed of trial ``trial`` of an object: the same in every variant (uint32)."""
        label = (obj.seed_label or obj.label) if isinstance(obj, ObjectRef) else obj
        ss = np.random.SeedSequence(self.seed, spawn_key=(zlib.crc32(label.encode()), int(trial)))
        return int(ss.generate_state(1, dtype=np.uint32)[0])

    def summary(self) -> str:
        """One line: N objects x M variants x T trials = K trials."""
        def n(k: int, what: str) -> str:
            return f"{k} {what}" if k == 1 else f"{k} {what}s"

        return (
            f"{self.path.name}: {n(len(self.objects), 'object')} x {n(len(self.variants), 'variant')} x "
            f"{n(self.trials, 'trial')} = {n(self.n_trials, 'trial')} (stages {'+'.join(self.stages)}, "
            f"executor {self.executor.name}, output {_display_path(self.output)})"
        )

    def resolved(self) -> dict[str, Any]:
        """The full expanded configuration (``config.resolved.yaml``)."""
        return {
            "name": self.name,
            "experiment_file": str(self.path),
            "objects": [o.as_dict() for o in self.objects],
            "trials": self.trials,
            "seed": self.seed,
            "stages": list(self.stages),
            "executor": self.executor.model_dump(),
            "output": str(self.output),
            "variants": [{"name": v.name, "pipeline": v.config()} for v in self.variants],
        }


# ----------------------------------------------------------------------------- loading
def load_experiment(path: str | os.PathLike, check_objects: bool = True, cwd: str | os.PathLike | None = None) -> Experiment:
    """Read and validate an experiment file; every problem is one ConfigError line.

    ``check_objects`` also loads every object once (a catalog mesh or a file that exists and
    reads); ``cwd`` is the folder a relative ``output`` is taken from (default: the current one)."""
    path = shipped_experiment(Path(path))
    where = str(path)
    raw = read_yaml(path)
    return build_experiment(raw, path, check_objects=check_objects, cwd=cwd, where=where)


def shipped_experiments() -> list[str]:
    """The names of the experiment files that come with the toolkit (``experiments/``)."""
    from .paths import data_dir

    return sorted(p.stem for p in data_dir("experiments").glob("*.yaml"))


def shipped_experiment(path: Path) -> Path:
    """``path`` if it exists; else, for a bare name (``ablation``, ``ablation.yaml``) or the
    checkout's own ``experiments/NAME.yaml`` asked for from another folder, the toolkit's copy of
    that experiment (an installed package has no checkout).  Anything else comes back as given."""
    from .paths import data_dir

    if path.exists():
        return path
    bare = len(path.parts) == 1 or (len(path.parts) == 2 and path.parts[0] == "experiments")
    name = path.name if path.suffix else f"{path.name}.yaml"
    shipped = data_dir("experiments") / name
    return shipped if bare and shipped.is_file() else path


def build_experiment(raw: Mapping[str, Any], path: Path, check_objects: bool = True,
                     cwd: str | os.PathLike | None = None, where: str | None = None) -> Experiment:
    """Validate an experiment given as a mapping (``path`` locates relative object paths)."""
    where = where or str(path)
    if not isinstance(raw, Mapping):
        raise ConfigError(f"{where}: expected a mapping at the top level, got {type(raw).__name__}")
    raw = dict(raw)
    stage = raw.get("stages", DEFAULT_STAGES)
    if stage not in AVAILABLE_STAGES:
        raise ConfigError(
            f"{where}:stages: unknown stage {stage!r}{did_you_mean(stage, AVAILABLE_STAGES)}; allowed: {', '.join(AVAILABLE_STAGES)}"
        )
    if isinstance(raw.get("executor"), str):
        raw["executor"] = {"name": raw["executor"]}
    try:
        f = ExperimentFile(**raw)
    except ValidationError as e:
        raise ConfigError(_format(where, e, ExperimentFile)) from None
    if not _NAME_RE.match(f.name) or len(f.name) > 100:
        raise ConfigError(f"{where}:name: {f.name!r} is not usable as a folder name; use letters, digits and _ . - +")
    stages = STAGES[: STAGES.index(f.stages) + 1]
    base_dir = path.resolve().parent

    if f.executor.address is not None and f.executor.name != "ray":
        raise ConfigError(f"{where}:executor.address: only executor ray takes an address (this one is {f.executor.name})")
    if f.executor.address is not None and not _RAY_ADDRESS_RE.match(f.executor.address):
        raise ConfigError(
            f"{where}:executor.address: {f.executor.address!r}; expected local, auto, HOST:PORT or ray://HOST:PORT"
        )
    if f.executor.name == "ray" and not ray_available():
        raise ConfigError(f"{where}:executor.name: {RAY_MISSING}")

    objects = _objects(f.objects, base_dir, where, check_objects, stages)
    variants = _variants(f, where, stages)
    out = Path(f.output) if f.output is not None else Path("results") / f.name
    if not out.is_absolute():
        out = Path(cwd or os.getcwd()) / out
    if out.exists() and not out.is_dir():
        raise ConfigError(f"{where}:output: {out} exists and is not a folder")
    return Experiment(path.resolve(), f.name, objects, variants, f.trials, f.seed, stages, f.executor, out)


def _unique_key_loader():
    """A yaml.SafeLoader that rejects duplicate keys (a silent override is more often a typo)."""
    import yaml

    class Loader(yaml.SafeLoader):
        pass

    def construct_mapping(loader, node, deep=False):
        seen = set()
        for key_node, _ in node.value:
            key = loader.construct_object(key_node, deep=deep)
            if key in seen:
                raise yaml.constructor.ConstructorError(None, None, f"duplicate key {key!r}", key_node.start_mark)
            seen.add(key)
        return yaml.SafeLoader.construct_mapping(loader, node, deep)

    Loader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, construct_mapping)
    return Loader


def read_yaml(path: Path) -> Any:
    import yaml

    if not path.exists():
        raise ConfigError(f"{path}: no such experiment file (the toolkit's own: {', '.join(shipped_experiments())})")
    if path.is_dir():
        raise ConfigError(f"{path}: is a folder, expected an experiment file (.yaml)")
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"{path}: cannot read ({getattr(e, 'strerror', None) or e})") from None
    try:
        data = yaml.load(text, Loader=_unique_key_loader())  # noqa: S506 (a SafeLoader subclass)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        line = f" line {mark.line + 1}:" if mark else ""
        raise ConfigError(f"{path}:{line} not valid YAML ({getattr(e, 'problem', None) or e})") from None
    if data is None:
        raise ConfigError(f"{path}: the file is empty; expected name, objects, trials (see toolkit.experiment)")
    return data


# ----------------------------------------------------------------------------- objects
def _objects(items: list[Any], base_dir: Path, where: str, check: bool, stages: tuple[str, ...]) -> tuple[ObjectRef, ...]:
    from .catalog import catalog_names
    from .generated import parse_name

    names = catalog_names()
    refs: list[ObjectRef] = []
    for i, item in enumerate(items):
        key = f"{where}:objects[{i}]"
        if isinstance(item, str):
            if not item:
                raise ConfigError(f"{key}: empty object name")
            spec = ObjectSpec(path=item)
        elif isinstance(item, Mapping):
            try:
                spec = ObjectSpec(**item)
            except ValidationError as e:
                raise ConfigError(_format(key, e, ObjectSpec, sep=".")) from None
        else:
            raise ConfigError(f"{key}: expected a catalog name, a path or {{path: ..., scale: ..., mass: ..., friction: ...}}, got {item!r}")
        if (spec.path is None) == (spec.paths is None):
            raise ConfigError(f"{key}: give path (one object) or paths (views of one object), not both or neither")
        if spec.paths is not None:
            vps = spec.viewpoints or []
            if len(vps) != len(spec.paths):
                raise ConfigError(f"{key}.viewpoints: {len(vps)} viewpoints for {len(spec.paths)} paths; give one per file")
            for j, (f, v) in enumerate(zip(spec.paths, vps)):
                if not (base_dir / f if not Path(f).is_absolute() else Path(f)).exists():
                    raise ConfigError(f"{key}.paths[{j}]: {f!r}: no such file")
                if len(v) != 3:
                    raise ConfigError(f"{key}.viewpoints[{j}]: expected [x, y, z], got {v!r}")
            label = "+".join(Path(f).stem for f in spec.paths)
            if spec.scale is not None:
                label = f"{label}@{spec.scale:g}"
            refs.append(ObjectRef(label, spec.paths[0], spec.scale, str(base_dir), "views", spec.mass, spec.friction,
                                  paths=tuple(spec.paths), viewpoints=tuple(tuple(float(x) for x in v) for v in vps)))
            continue
        if spec.viewpoints is not None:
            raise ConfigError(f"{key}.viewpoints: only with paths (several views of one object)")
        p = Path(spec.path)
        full = p if p.is_absolute() else base_dir / p
        if full.exists():
            kind, label = "file", p.stem
        elif spec.path in names:
            kind, label = "catalog", spec.path
        elif parse_name(spec.path) is not None:  # a shape of toolkit bench e2e's generated set
            kind, label = "generated", spec.path
        else:
            raise ConfigError(
                f"{key}: {spec.path!r}: no such file ({full}){did_you_mean(spec.path, names)}, not a catalog object "
                f"(known: {', '.join(names)}) and "
                "not a generated shape (gen<seed>-<k>-<kind>, as toolkit bench e2e names them)"
            )
        if spec.scale is not None:
            label = f"{label}@{spec.scale:g}"
        refs.append(ObjectRef(label, spec.path, spec.scale, str(base_dir), kind, spec.mass, spec.friction))
    # unique labels: fall back on the path as written, then refuse true duplicates
    labels = [r.label for r in refs]
    for i, r in enumerate(refs):
        if labels.count(r.label) > 1 and r.kind == "file":
            lab = r.ref + (f"@{r.scale:g}" if r.scale is not None else "")
            refs[i] = replace(r, label=lab)
    for i, r in enumerate(refs):  # the physical properties, after the label the seeds come from
        props = [f"m={r.mass_kg:g}"] if r.mass_kg is not None else []
        props += [f"mu={r.friction:g}"] if r.friction is not None else []
        if props:
            refs[i] = replace(r, label=f"{r.label}[{','.join(props)}]", seed_label=r.label)
    seen: dict[str, int] = {}
    for i, r in enumerate(refs):
        if r.label in seen:
            raise ConfigError(f"{where}:objects[{i}]: {r.ref!r} is listed twice (also objects[{seen[r.label]}])")
        seen[r.label] = i
    if check:
        for i, r in enumerate(refs):
            try:
                r.load()
            except InputError as e:
                raise ConfigError(f"{where}:objects[{i}]: {e}") from None
    return tuple(refs)


# ----------------------------------------------------------------------------- variants
def _variants(f: ExperimentFile, where: str, stages: tuple[str, ...]) -> tuple[Variant, ...]:
    robot = tuple(fam for st, fam in _ROBOT_FAMILIES.items() if st in stages)
    base = _check_pipeline(f.pipeline, f"{where}:pipeline", robot)
    base_raw = _normalise(f.pipeline, f"{where}:pipeline")

    named: list[tuple[str, dict[str, Any], str]] = []  # (name, raw pipeline, where)
    seen: dict[str, int] = {}
    for i, v in enumerate(f.variants):
        key = f"{where}:variants[{i}]"
        if not isinstance(v, Mapping):
            raise ConfigError(f"{key}: expected a mapping {{name: ..., <block>: {{...}}}}, got {v!r}")
        extra = sorted(set(v) - {"name", *PIPELINE_KEYS}, key=str)
        if extra:
            raise ConfigError(f"{key}.{extra[0]}: unknown key; allowed: name, {', '.join(PIPELINE_KEYS)}")
        name = v.get("name")
        if not isinstance(name, str) or not name.strip():
            raise ConfigError(f"{key}.name: missing; every variant needs a name (a non-empty string)")
        if not _NAME_RE.match(name):
            raise ConfigError(f"{key}.name: {name!r}: use letters, digits and _ . = + - , (no spaces)")
        if name in seen:
            raise ConfigError(f"{key}.name: duplicate variant name {name!r} (also variants[{seen[name]}])")
        seen[name] = i
        over = _normalise({k: val for k, val in v.items() if k != "name"}, key)
        named.append((name, _apply(base_raw, over), key))
    if not named:
        named = [(DEFAULT_VARIANT, base_raw, f"{where}:pipeline")]

    points = _grid_points(f.grid, where)
    out: list[tuple[str, dict[str, Any], str]] = []
    if points:
        for (vname, vraw, _), (label, over) in itertools.product(named, points):
            name = label if not f.variants else f"{vname},{label}"
            out.append((name, _apply(vraw, over), f"{where}:grid[{name}]"))
        names = [n for n, _, _ in out]
        dup = next((n for n in names if names.count(n) > 1), None)
        if dup is not None:
            raise ConfigError(f"{where}:grid: two grid points are both named {dup!r} (repeated values?)")
    else:
        out = named
    variants = []
    for name, raw, key in out:
        variants.append(Variant(name, base if raw is base_raw else _check_pipeline(raw, key, robot)))
    return tuple(variants)


def _check_pipeline(raw: Mapping[str, Any], where: str, robot: tuple[str, ...]) -> Pipeline:
    """resolve_pipeline, plus the robot families the stages need; unknown names name ``.name``."""
    from .strategies import FAMILIES

    if not isinstance(raw, Mapping):
        raise ConfigError(f"{where}: expected a mapping, got {type(raw).__name__}")
    for fam in STRATEGY_FAMILIES:
        spec = raw.get(fam)
        name = spec if isinstance(spec, str) else spec.get("name") if isinstance(spec, Mapping) else None
        if name is None or (fam not in robot and not FAMILIES[fam].names()):
            continue  # e.g. no planner registered yet, and no stage needs one
        if not isinstance(name, str):
            raise ConfigError(f"{where}.{fam}.name: expected a string, got {name!r}")
        known = FAMILIES[fam].names()
        if name not in known:
            raise ConfigError(f"{where}.{fam}.name: unknown {fam} strategy {name!r}{did_you_mean(name, known)}; "
                              f"known: {', '.join(known)}")
    p = resolve_pipeline(dict(raw), where=where, validate_robot=False)
    for fam in ROBOT_FAMILIES:  # as validate_robot=True would, but a family no stage needs may
        if fam in robot or FAMILIES[fam].names():  # still have nothing registered
            p.config(fam)
    return p


def _normalise(raw: Mapping[str, Any], where: str) -> dict[str, Any]:
    """Blocks as dicts (a bare string is a strategy name); unknown blocks rejected."""
    out = {}
    for k, v in raw.items():
        if k not in PIPELINE_KEYS:
            raise ConfigError(f"{where}.{k}: unknown key; allowed: {', '.join(PIPELINE_KEYS)}")
        if isinstance(v, str) and k in STRATEGY_FAMILIES:
            v = {"name": v}
        if not isinstance(v, Mapping):
            raise ConfigError(f"{where}.{k}: expected a mapping (or a strategy name), got {v!r}")
        out[k] = dict(v)
    return out


def _apply(base: Mapping[str, dict], over: Mapping[str, dict]) -> dict[str, dict]:
    """``base`` with the blocks of ``over``: a different strategy name replaces the block, the
    same name or no name updates its parameters."""
    out = {k: dict(v) for k, v in base.items()}
    for k, block in over.items():
        cur = out.get(k)
        if cur is None or k in _MERGED_BLOCKS:
            out[k] = {**(cur or {}), **block}
        elif "name" in block and "name" in cur and block["name"] != cur["name"]:
            out[k] = dict(block)
        elif "name" in block and "name" not in cur:
            from .pipeline import DEFAULTS

            same = DEFAULTS.get(k, {}).get("name") == block["name"]
            out[k] = {**cur, **block} if same else dict(block)
        else:
            out[k] = {**cur, **block}
    return out


def _grid_points(grid: Mapping[str, list[Any]], where: str) -> list[tuple[str, dict[str, dict]]]:
    """[(label, overrides)] for the cartesian product of the grid values, keys in file order."""
    if not grid:
        return []
    axes = []
    for key, values in grid.items():
        k = f"{where}:grid.{key}"
        parts = key.split(".")
        if len(parts) != 3 or parts[0] != "pipeline" or parts[1] not in PIPELINE_KEYS or not parts[2]:
            raise ConfigError(
                f"{k}: expected a key pipeline.<block>.<parameter> (e.g. pipeline.metric.mu); "
                f"blocks: {', '.join(PIPELINE_KEYS)}"
            )
        if not values:
            raise ConfigError(f"{k}: expected a non-empty list of values")
        for j, v in enumerate(values):
            if isinstance(v, Mapping):
                raise ConfigError(f"{k}[{j}]: expected a value (number, string, list), got a mapping")
        axes.append((parts[1], parts[2], values))
    params = [p for _, p, _ in axes]
    points = []
    for combo in itertools.product(*(vals for _, _, vals in axes)):
        labels, over = [], {}
        for (block, param, _), val in zip(axes, combo):
            if param == "name":
                lab = block
            else:
                lab = param if params.count(param) == 1 else f"{block}.{param}"
            labels.append(f"{lab}={_label(val)}")
            over.setdefault(block, {})[param] = val
        points.append((",".join(labels), over))
    return points


def _label(v: Any) -> str:
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else str(v)
    if isinstance(v, (int, str)):
        return str(v)
    return json.dumps(v, separators=(",", ":"))


# ----------------------------------------------------------------------------- helpers
def _format(where: str, err: ValidationError, model: type[BaseModel], sep: str = ":") -> str:
    """One line: the first error with its key path (``file:variants[2].name: ...``), and how many more."""
    errs = err.errors()
    e = errs[0]
    loc = ""
    for x in e["loc"]:
        loc += f"[{x}]" if isinstance(x, int) else (f".{x}" if loc else str(x))
    key = f"{where}{sep}{loc}" if loc else where
    msg = e["msg"]
    if e["type"] == "extra_forbidden":
        sub = model
        for x in e["loc"][:-1]:
            ann = sub.model_fields.get(str(x)) if isinstance(x, str) else None
            sub = ann.annotation if ann is not None and isinstance(ann.annotation, type) and issubclass(ann.annotation, BaseModel) else sub
        msg = f"unknown key; allowed: {', '.join(sub.model_fields)}"
    elif e["type"] == "missing":
        msg = "missing (required)"
    more = f" (and {len(errs) - 1} more)" if len(errs) > 1 else ""
    return f"{key}: {msg}{more}"


def _plain(v: Any) -> Any:
    """YAML/JSON-safe copy (tuples -> lists, numpy scalars -> Python)."""
    if isinstance(v, Mapping):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, np.generic):
        return v.item()
    return v


def _display_path(p: Path) -> str:
    try:
        return str(p.relative_to(Path.cwd()))
    except ValueError:
        return str(p)
