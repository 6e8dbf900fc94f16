"""The strategy mechanism: a registry per family, strategies chosen by short name.

A strategy is a :class:`Strategy` subclass with a nested pydantic ``Config`` (frozen,
``extra="forbid"``) whose first field is ``name``, registered with its family's decorator::

    @APPROACH.register("closest_to_v")
    class ClosestToV(Strategy):
        class Config(StrategyConfig):
            name: Literal["closest_to_v"] = "closest_to_v"
        def compute(self, cloud, ctx): ...

``REGISTRY.build({"name": "closest_to_v", ...})`` validates the parameters and builds the
strategy; a typo names the family, the key and what is allowed.  Each family's registry and
protocol live with its code (:mod:`toolkit.contacts.families`, :mod:`toolkit.planning.family`,
:mod:`toolkit.robot.families`); :mod:`toolkit.strategies` imports every built-in strategy (and
the ``toolkit.strategies`` entry points of other packages), so that is where the filled
registries are read from.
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


class Strategy:
    """Base of every registered strategy: it keeps its validated ``config`` and computes
    nothing when built (cheap to build, compare and print)."""

    strategy_name: str = ""  # set by Registry.register
    family: str = ""

    def __init__(self, config: StrategyConfig):
        self.config = config

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.config!r})"


def did_you_mean(word: str, choices) -> str:
    """`` (did you mean 'x'?)`` for the closest of ``choices`` to a mistyped ``word``, else ``''``."""
    import difflib

    close = difflib.get_close_matches(str(word), [str(c) for c in choices], n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""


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
    """Named strategies of one family (``approach``, ``slicer``, ``ik`` ...).

    ``protocol``: the family's :class:`typing.Protocol` (runtime-checkable); a class that
    does not have its methods cannot be registered."""

    def __init__(self, family: str, doc: str = "", protocol: type | None = None):
        self.family = family
        self.doc = doc
        self.protocol = protocol
        self._classes: dict[str, type] = {}

    def register(self, name: str) -> Callable[[type[T]], type[T]]:
        def deco(cls: type[T]) -> type[T]:
            if name in self._classes:
                raise ValueError(f"{self.family} strategy {name!r} is registered twice")
            config = getattr(cls, "Config", None)
            if config is None or not issubclass(config, StrategyConfig):
                raise TypeError(f"{cls.__name__} needs a nested Config(StrategyConfig)")
            if not issubclass(cls, Strategy):
                raise TypeError(f"{cls.__name__} must subclass toolkit.registry.Strategy")
            if self.protocol is not None and not issubclass(cls, self.protocol):
                missing = [m for m in _protocol_methods(self.protocol) if not callable(getattr(cls, m, None))]
                raise TypeError(f"{cls.__name__} is not a {self.family} strategy: it lacks {', '.join(missing)}")
            cls.strategy_name = name  # type: ignore[attr-defined]
            cls.family = self.family  # type: ignore[attr-defined]
            self._classes[name] = cls
            return cls

        return deco

    def names(self) -> list[str]:
        return sorted(self._classes)

    def get(self, name: str, where: str | None = None) -> type:
        try:
            return self._classes[name]
        except KeyError:
            raise ConfigError(
                f"{where or self.family}: unknown strategy {name!r}{did_you_mean(name, self.names())}; "
                f"known: {', '.join(self.names())}"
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
            allowed = list(cls.Config.model_fields)
            unknown = [str(e["loc"][-1]) for e in err.errors() if e["type"] == "extra_forbidden" and e["loc"]]
            hint = did_you_mean(unknown[0], allowed) if unknown else ""
            raise ConfigError(f"{format_validation_error(where, err)}{hint} (allowed keys: {', '.join(allowed)})") from None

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


def _protocol_methods(protocol: type) -> list[str]:
    return sorted(n for n, v in vars(protocol).items() if callable(v) and not n.startswith("_"))
