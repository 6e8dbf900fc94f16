"""Strategy registries: one per family, strategies chosen by short name.

A strategy is a class with a nested pydantic ``Config`` (frozen, ``extra="forbid"``)
whose first field is ``name``.  It is registered with a decorator::

    @APPROACH.register("closest_to_v")
    class ClosestToV:
        class Config(StrategyConfig):
            name: Literal["closest_to_v"] = "closest_to_v"
        def __init__(self, config: Config): self.config = config

``REGISTRY.build({"name": "closest_to_v", ...})`` validates the parameters and
builds the strategy; a typo names the family, the key and what is allowed.
Strategies from other packages register through the ``toolkit.strategies``
entry-point group (each entry point is a module imported for its decorators).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping
from typing import Any, TypeVar

import pydantic
from pydantic import BaseModel, ConfigDict

from .errors import ConfigError

T = TypeVar("T")


class StrategyConfig(BaseModel):
    """Base of every strategy's parameters: immutable, unknown keys rejected."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)
    name: str


def format_validation_error(prefix: str, err: pydantic.ValidationError) -> str:
    """One line naming each offending key, e.g. ``sampler.nmax: Input should be ...``."""
    parts = []
    for e in err.errors():
        loc = ".".join(str(x) for x in e["loc"])
        key = f"{prefix}.{loc}" if prefix and loc else (prefix or loc)
        msg = e["msg"]
        if e["type"] == "extra_forbidden":
            msg = "unknown key"
        parts.append(f"{key}: {msg}")
    return "; ".join(parts)


class Registry:
    """Named strategies of one family (``approach``, ``slicer``, ``ik`` ...)."""

    def __init__(self, family: str, doc: str = ""):
        self.family = family
        self.doc = doc
        self._classes: dict[str, type] = {}

    def register(self, name: str) -> Callable[[type[T]], type[T]]:
        def deco(cls: type[T]) -> type[T]:
            if name in self._classes:
                raise ValueError(f"{self.family} strategy {name!r} is registered twice")
            config = getattr(cls, "Config", None)
            if config is None or not issubclass(config, StrategyConfig):
                raise TypeError(f"{cls.__name__} needs a nested Config(StrategyConfig)")
            cls.strategy_name = name  # type: ignore[attr-defined]
            cls.family = self.family  # type: ignore[attr-defined]
            self._classes[name] = cls
            return cls

        return deco

    def names(self) -> list[str]:
        _load_plugins()
        return sorted(self._classes)

    def get(self, name: str, where: str | None = None) -> type:
        _load_plugins()
        try:
            return self._classes[name]
        except KeyError:
            raise ConfigError(
                f"{where or self.family}: unknown strategy {name!r}; known: {', '.join(self.names())}"
            ) from None

    def config(self, spec: Mapping[str, Any] | StrategyConfig | str, where: str | None = None) -> StrategyConfig:
        """Validate ``spec`` (a mapping with ``name``, a bare name, or a Config)."""
        where = where or self.family
        if isinstance(spec, StrategyConfig):
            return spec
        if isinstance(spec, str):
            spec = {"name": spec}
        if not isinstance(spec, Mapping):
            raise ConfigError(f"{where}: expected a mapping with a 'name' key, got {type(spec).__name__}")
        if "name" not in spec:
            raise ConfigError(f"{where}.name: missing; known: {', '.join(self.names())}")
        cls = self.get(spec["name"], where) if isinstance(spec["name"], str) else None
        if cls is None:
            raise ConfigError(f"{where}.name: expected a string, got {spec['name']!r}")
        try:
            return cls.Config(**dict(spec))
        except pydantic.ValidationError as err:
            allowed = ", ".join(cls.Config.model_fields)
            raise ConfigError(f"{format_validation_error(where, err)} (allowed keys: {allowed})") from None

    def build(self, spec: Mapping[str, Any] | StrategyConfig | str, where: str | None = None) -> Any:
        cfg = self.config(spec, where)
        return self.get(cfg.name)(cfg)

    def describe(self) -> Iterator[tuple[str, str, dict[str, Any]]]:
        """(name, first docstring line, {param: default}) for every strategy."""
        for name in self.names():
            cls = self._classes[name]
            doc = [" ".join((cls.__doc__ or "").strip().split("\n\n")[0].split())]
            params = {
                k: (None if f.is_required() else f.get_default(call_default_factory=True))
                for k, f in cls.Config.model_fields.items()
                if k != "name"
            }
            yield name, (doc[0] if doc else ""), params


APPROACH = Registry("approach", "approach axis a and the order in which axes are tried")
SLICER = Registry("slicer", "two sets of slices, one per hand")
SAMPLER = Registry("sampler", "thumb-index-middle triplets per slice")
PAIRING = Registry("pairing", "order in which right/left slice levels are paired")
METRIC = Registry("metric", "force-closure test and grasp quality")
IK = Registry("ik", "whole-system inverse kinematics")
PLANNER = Registry("planner", "motion planning from home to the grasp")

FAMILIES: dict[str, Registry] = {
    r.family: r for r in (APPROACH, SLICER, SAMPLER, PAIRING, METRIC, IK, PLANNER)
}

_plugins_loaded = False


def _load_plugins() -> None:
    """Import the built-in strategies and any ``toolkit.strategies`` entry points."""
    global _plugins_loaded
    if _plugins_loaded:
        return
    _plugins_loaded = True
    from . import strategies  # noqa: F401  (registers the built-in strategies)

    from importlib.metadata import entry_points

    for ep in entry_points(group="toolkit.strategies"):
        try:
            ep.load()
        except Exception as exc:  # a broken plugin must not take the toolkit down
            import warnings

            warnings.warn(f"toolkit plugin {ep.name!r} failed to load: {exc}", stacklevel=2)
