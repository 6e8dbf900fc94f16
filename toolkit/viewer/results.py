"""A results folder of ``toolkit run`` as the viewer reads it: its trials, its plots, and what a
trial needs to be run again (the same object, variant pipeline, seed and stages)."""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from ..errors import InputError

#: the column of a trial's outcome filter: "success" or its failed stage
ALL = "all"


@dataclass(frozen=True)
class TrialReplay:
    """What runs one trial again: ``obj`` a :class:`~toolkit.experiment.ObjectRef`."""

    obj: Any
    variant: str
    pipeline: dict[str, Any]
    seed: int
    stages: tuple[str, ...]


class ResultsFolder:
    """``trials.csv`` and ``config.resolved.yaml`` of a results folder, and its ``*.png``."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        table = self.path / "trials.csv"
        if not table.is_file():
            raise InputError(f"{self.path}: not a results folder (no trials.csv; toolkit run writes one)")
        try:
            with table.open(newline="") as f:
                self.rows = [r for r in csv.DictReader(f) if r.get("object")]
        except (OSError, csv.Error) as e:
            raise InputError(f"{table}: cannot read ({e})") from None
        cfg = self.path / "config.resolved.yaml"
        self.config: dict[str, Any] = {}
        if cfg.is_file():
            try:
                self.config = yaml.safe_load(cfg.read_text()) or {}
            except yaml.YAMLError as e:
                raise InputError(f"{cfg}: not valid YAML ({e})") from None
            if not isinstance(self.config, dict):
                raise InputError(f"{cfg}: expected a mapping (toolkit run writes one)")
        self.name = str(self.config.get("name") or self.path.name)
        self.plots = sorted(self.path.glob("*.png"))

    @staticmethod
    def outcome(row: dict[str, str]) -> str:
        return "success" if row.get("success") == "true" else (row.get("failed_stage") or "failed")

    def values(self, column: str) -> list[str]:
        """The distinct values of a column (``outcome``: success or the failed stage), in order."""
        seen: dict[str, None] = {}
        for r in self.rows:
            seen[self.outcome(r) if column == "outcome" else r.get(column, "")] = None
        return list(seen)

    def filtered(self, obj: str = ALL, variant: str = ALL, outcome: str = ALL) -> list[dict[str, str]]:
        return [r for r in self.rows
                if (obj == ALL or r["object"] == obj) and (variant == ALL or r["variant"] == variant)
                and (outcome == ALL or self.outcome(r) == outcome)]

    @staticmethod
    def key(row: dict[str, str]) -> str:
        return f"{row['object']} / {row['variant']} / trial {row['trial']}"

    def row(self, key: str) -> dict[str, str]:
        for r in self.rows:
            if self.key(r) == key:
                return r
        raise InputError(f"{self.path}: no trial {key!r}")

    def replay(self, row: dict[str, str]) -> TrialReplay:
        """The trial of ``row`` as it was run: raises InputError when the folder lacks what it needs."""
        try:
            return self._replay(row)
        except (KeyError, TypeError, ValueError, AttributeError) as e:
            raise InputError(f"{self.path}: trial {self.key(row)!r} cannot be run again ({type(e).__name__}: {e}; "
                             "a row still being written, or another version's folder)") from None

    def _replay(self, row: dict[str, str]) -> TrialReplay:
        from ..experiment import ObjectRef

        objects = {o.get("label"): o for o in self.config.get("objects") or []}
        variants = {v.get("name"): v for v in self.config.get("variants") or []}
        o, v = objects.get(row["object"]), variants.get(row["variant"])
        if o is None or v is None:
            raise InputError(f"{self.path / 'config.resolved.yaml'}: has no object {row['object']!r} or "
                             f"variant {row['variant']!r} (written by another version?)")
        views = {}
        if "paths" in o:
            ref, kind = str(o["paths"][0]), "views"
            views = {"paths": tuple(map(str, o["paths"])), "viewpoints": tuple(tuple(map(float, v)) for v in o["viewpoints"])}
        elif "path" in o:
            ref, kind = str(o["path"]), "file"
        elif o.get("kind") in ("catalog", "generated"):
            ref, kind = str(o["ref"]), o["kind"]
        else:
            raise InputError(f"{row['object']}: this object cannot be replayed in the viewer (kind {o.get('kind')!r})")
        obj = ObjectRef(label=str(o["label"]), ref=ref, scale=o.get("scale"), base_dir="", kind=kind,
                        mass_kg=o.get("mass"), friction=o.get("friction"), **views)
        return TrialReplay(obj, str(row["variant"]), dict(v["pipeline"]), int(row["seed"]),
                           tuple(self.config.get("stages") or ("contacts", "ik", "plan", "execute")))

    def table(self, rows: list[dict[str, str]], most: int = 30) -> str:
        """Markdown: the first ``most`` of ``rows`` with their outcome and key figures."""
        if not rows:
            return "*no trial matches*"
        head = "| object | variant | trial | outcome | quality | IK mm | held | ms |\n|---|---|---|---|---|---|---|---|"
        lines = [head]
        for r in rows[:most]:
            lines.append(f"| {r['object']} | {r['variant']} | {r['trial']} | {self.outcome(r)} | "
                         f"{_num(r.get('quality'), 4)} | {_num(r.get('ik_error_m'), 1, 1e3)} | {r.get('held', '')} | "
                         f"{_num(r.get('t_total_ms'), 0)} |")
        if len(rows) > most:
            lines.append(f"\n{len(rows) - most} more: narrow the filters")
        return "\n".join(lines)


def _num(v, digits: int, times: float = 1.0) -> str:
    if v in (None, ""):
        return ""
    try:
        return f"{float(v) * times:.{digits}f}"
    except ValueError:
        return str(v)
