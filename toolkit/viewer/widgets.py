"""GUI widgets built from a strategy's pydantic config, and the spec read back from them.

Each field of a :class:`~toolkit.registry.StrategyConfig` but ``name`` becomes one widget:
a boolean a checkbox, a number a number box with the field's bounds, a ``Literal`` of strings a
dropdown, anything else (optional values, lists, tuples) a text box holding YAML.  The values
are read back as a spec (``{"name": ..., key: value}``) and validated by the family's registry,
so a bad value gives the one-line message the command line gives.
"""

from __future__ import annotations

import math
import typing
from dataclasses import dataclass
from typing import Any, Literal

import annotated_types
import yaml

from ..errors import ConfigError


@dataclass
class FieldWidget:
    key: str
    kind: Literal["bool", "int", "float", "choice", "yaml"]
    handle: Any

    def value(self) -> Any:
        v = self.handle.value
        if self.kind == "int":
            return int(v)
        if self.kind == "float":
            return float(v)
        if self.kind == "yaml":
            try:
                return yaml.safe_load(v) if str(v).strip() else None
            except yaml.YAMLError:
                raise ConfigError(f"{self.key}: not a YAML value: {v!r}") from None
        return v


def bounds(field) -> tuple[float | None, float | None]:
    """(min, max) of a pydantic field from its ge/gt/le/lt constraints (None: unbounded)."""
    lo = hi = None
    for m in field.metadata:
        if isinstance(m, annotated_types.Ge):
            lo = m.ge
        elif isinstance(m, annotated_types.Gt):
            lo = m.gt
        elif isinstance(m, annotated_types.Le):
            hi = m.le
        elif isinstance(m, annotated_types.Lt):
            hi = m.lt
    return lo, hi


def kind_of(annotation) -> tuple[str, tuple]:
    """The widget kind of a field's annotation, and the choices of a Literal."""
    if annotation is bool:
        return "bool", ()
    if annotation is int:
        return "int", ()
    if annotation is float:
        return "float", ()
    if typing.get_origin(annotation) is Literal:
        args = typing.get_args(annotation)
        if all(isinstance(a, str) for a in args):
            return "choice", args
    return "yaml", ()


def add_fields(gui, config_cls, values: dict[str, Any] | None = None) -> list[FieldWidget]:
    """One widget per field of ``config_cls`` but ``name``, showing ``values`` (else the defaults)."""
    out = []
    values = values or {}
    for key, f in config_cls.model_fields.items():
        if key == "name":
            continue
        default = values.get(key, None if f.is_required() else f.get_default(call_default_factory=True))
        kind, choices = kind_of(f.annotation)
        hint = f.description
        if kind == "bool":
            h = gui.add_checkbox(key, initial_value=bool(default), hint=hint)
        elif kind in ("int", "float") and default is not None:
            lo, hi = bounds(f)
            step = 1 if kind == "int" else _step(float(default), lo, hi)
            h = gui.add_number(key, initial_value=int(default) if kind == "int" else float(default), min=lo, max=hi,
                               step=step, hint=hint)
        elif kind == "choice":
            h = gui.add_dropdown(key, options=list(choices), initial_value=str(default), hint=hint)
        else:
            kind = "yaml"
            h = gui.add_text(key, initial_value=_yaml(default), hint=hint)
        out.append(FieldWidget(key, kind, h))
    return out


def read_spec(name: str, widgets: list[FieldWidget]) -> dict[str, Any]:
    return {"name": name, **{w.key: w.value() for w in widgets}}


def _step(default: float, lo: float | None, hi: float | None) -> float:
    """A step two orders of magnitude below the default (number boxes round typed values to
    it); a default of 0 gets 1e-4, fine enough for small lengths and dampings."""
    if default == 0:
        return 1e-4
    return 10.0 ** (math.floor(math.log10(abs(default))) - 2)


def _yaml(v: Any) -> str:
    if v is None:
        return "null"
    if isinstance(v, tuple):
        v = list(v)
    return yaml.safe_dump(v, default_flow_style=True).strip().removesuffix("...").strip()
