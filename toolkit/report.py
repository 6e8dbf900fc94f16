"""Reports of a run, from ``trials.csv`` alone (records first, pictures from records).

``write_report(folder)`` writes, next to ``trials.csv``:

* ``summary.csv``: one row per object and variant, plus an ``all objects`` row per variant,
  in the form of the paper's Tables I-III: trials, crashed, FC grasp % (force closure found:
  ``failed_stage`` not in cloud/approach/slicing/triplets/force_closure and not a crash),
  IK % (of the FC trials; empty when IK did not run), path % (of the IK successes), then, when
  grasps were executed, lift % (of the planned grasps), held % (the 2 s hold, of the planned
  grasps: the execution's success) and disturbance % (every push held, of the held grasps),
  mean quality, the median holding margin (object weights, of the trials with an IK
  solution), and mean and median of each stage time. A stage's time statistics
  are over the trials that ran that stage (time > 0); ``t_contacts_ms`` is the contact search
  (cloud + normals + approach + slicing + triplets + grasp_search) and ``t_total_ms`` the query;
  then the paper's Table II and III columns: ``n_points_mean``, ``t_grasp_ms_mean`` (triplets +
  pairing + force closure) and ``t_paper_total_ms_mean`` (Grasp + IK + MP);
* when every object of the run is one of the paper's ten, a section (and LaTeX tables) with the
  paper's Tables I-III beside ours, cell by cell (``experiments/paper_reference.csv``);
* ``funnel.png``, ``stage_times.png``, ``ik_times.png`` (when IK ran), ``quality.png``;
* ``report.md`` (description, tables, figures) and ``tables.tex`` (booktabs).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from statistics import mean, median
from typing import Any

from .errors import InputError

FC_FAILURES = ("cloud", "approach", "slicing", "triplets", "force_closure", "crash")
CONTACT_STAGES = ("cloud", "normals", "approach", "slicing", "triplets", "grasp_search")
TIME_STAGES = CONTACT_STAGES + ("contacts", "ik", "planning", "execution", "total")
ALL = "all objects"
STRATEGY_COLUMNS = ("cloud", "approach", "slicer", "sampler", "pairing", "metric", "ik")
SUMMARY_COLUMNS = (
    "object", "variant", "trials", "crashed", "fc_grasps", "fc_pct", "ik_trials", "ik_success", "ik_pct",
    "path_pct", "lift_pct", "held_pct", "disturbance_pct", "quality_mean", "holding_margin_median",
    *[f"t_{s}_ms_{st}" for s in TIME_STAGES for st in ("mean", "median")],
    # the paper's Tables II and III: points searched; Grasp = triplets + pairing and force closure,
    # and its Total = Grasp + IK + MP (each a mean over the trials that ran it)
    "n_points_mean", "t_grasp_ms_mean", "t_paper_total_ms_mean",
)
STAGE_LABELS = {
    "cloud": "cloud", "normals": "normals", "approach": "approach axis", "slicing": "slicing",
    "triplets": "triplets", "grasp_search": "force-closure search", "ik": "IK", "planning": "planning",
    "execution": "execution", "other": "other (robot set-up, bookkeeping)",
}


# ----------------------------------------------------------------------------- records
@dataclass(frozen=True)
class Trial:
    """One row of trials.csv, typed."""

    object: str
    variant: str
    trial: int
    success: bool
    failed_stage: str
    quality: float | None
    ik_ran: bool
    ik_success: bool | None
    path_length: float | None
    lifted: bool | None
    times: dict[str, float]  # stage -> ms ("contacts" derived)
    strategies: dict[str, str]
    error: str
    held: bool | None = None
    disturbance_held: bool | None = None
    holding_margin: float | None = None
    n_points: float | None = None

    @property
    def fc(self) -> bool:
        return self.failed_stage not in FC_FAILURES

    @property
    def crashed(self) -> bool:
        return self.failed_stage == "crash"


def _num(s: str | None) -> float | None:
    if s is None or s == "":
        return None
    try:
        v = float(s)
    except ValueError:
        return None
    return v if math.isfinite(v) else None


def _bool(s: str | None) -> bool | None:
    return None if s in (None, "") else s.strip().lower() == "true"


def read_trials(path: Path) -> list[Trial]:
    """The rows of a trials.csv (first row per object/variant/trial)."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such file (run the experiment first)")
    out, seen = [], set()
    with open(path, newline="") as f:
        for r in csv.DictReader(f):
            key = (r.get("object"), r.get("variant"), r.get("trial"))
            if key in seen or None in key:
                continue
            seen.add(key)
            times = {s: _num(r.get(f"t_{s}_ms")) or 0.0 for s in TIME_STAGES if s != "contacts"}
            times["contacts"] = sum(times[s] for s in CONTACT_STAGES)
            ik_calls = _num(r.get("ik_calls")) or 0
            out.append(Trial(
                r["object"], r["variant"], int(r["trial"]), _bool(r.get("success")) or False, r.get("failed_stage") or "",
                _num(r.get("quality")), ik_calls > 0 or bool(r.get("ik_solver")), _bool(r.get("ik_success")),
                _num(r.get("path_length")), _bool(r.get("lifted")), times,
                {c: r.get(c, "") for c in STRATEGY_COLUMNS}, r.get("error", ""),
                _bool(r.get("held")), _bool(r.get("disturbance_held")), _num(r.get("holding_margin")),
                _num(r.get("n_points")),
            ))
    return out


def _ordered(values: Iterable[str]) -> list[str]:
    return list(dict.fromkeys(values))


def summarise(trials: list[Trial]) -> list[dict[str, Any]]:
    """summary.csv rows (numbers, None for not available), in the order of ``trials``."""
    variants = _ordered(t.variant for t in trials)
    objects = _ordered(t.object for t in trials)
    rows = []
    for v in variants:
        for o in objects + [ALL]:
            group = [t for t in trials if t.variant == v and (o == ALL or t.object == o)]
            if group:
                rows.append(_summary_row(o, v, group))
    return rows


def _pct(k: int, n: int) -> float | None:
    return 100.0 * k / n if n else None


def _summary_row(obj: str, variant: str, g: list[Trial]) -> dict[str, Any]:
    fc = [t for t in g if t.fc]
    ik_ran = [t for t in fc if t.ik_ran]
    ik_ok = sum(bool(t.ik_success) for t in ik_ran)
    plan = [t for t in g if t.path_length is not None]  # a path length is written for found paths only
    plan_ran = any(t.times.get("planning", 0.0) > 0 for t in g)
    lift = [t for t in g if t.lifted is not None]
    held = [t for t in lift if t.held]
    dist = [t for t in held if t.disturbance_held is not None]
    q = [t.quality for t in g if t.quality is not None]
    margins = [t.holding_margin for t in g if t.holding_margin is not None]
    row: dict[str, Any] = {
        "object": obj, "variant": variant, "trials": len(g), "crashed": sum(t.crashed for t in g),
        "fc_grasps": len(fc), "fc_pct": _pct(len(fc), len(g)),
        "ik_trials": len(ik_ran) if ik_ran else None, "ik_success": ik_ok if ik_ran else None,
        "ik_pct": _pct(ik_ok, len(fc)) if ik_ran else None,
        # as in the paper's tables, each rate is of the trials that passed the stage before
        "path_pct": _pct(len(plan), ik_ok) if plan_ran else None,
        "lift_pct": _pct(sum(bool(t.lifted) for t in lift), len(plan)) if lift else None,
        "held_pct": _pct(len(held), len(plan)) if lift else None,
        "disturbance_pct": _pct(sum(bool(t.disturbance_held) for t in dist), len(held)) if dist else None,
        "quality_mean": mean(q) if q else None,
        "holding_margin_median": median(margins) if margins else None,
    }
    ran = [t for t in g if not t.crashed]
    for s in TIME_STAGES:
        vals = [t.times[s] for t in ran if t.times[s] > 0]
        row[f"t_{s}_ms_mean"] = mean(vals) if vals else None
        row[f"t_{s}_ms_median"] = median(vals) if vals else None
    pts = [t.n_points for t in ran if t.n_points]
    row["n_points_mean"] = mean(pts) if pts else None
    grasp = [t.times["triplets"] + t.times["grasp_search"] for t in ran if t.times["triplets"] + t.times["grasp_search"] > 0]
    row["t_grasp_ms_mean"] = mean(grasp) if grasp else None
    parts = [row["t_grasp_ms_mean"], row["t_ik_ms_mean"], row["t_planning_ms_mean"]]
    row["t_paper_total_ms_mean"] = sum(x for x in parts if x is not None) if parts[0] is not None else None
    return row


def _fmt(v: Any, digits: int = 1) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return f"{v:.{digits}f}" if abs(v) >= 1e-3 or v == 0 else f"{v:.3g}"
    return str(v)


def write_summary(rows: list[dict[str, Any]], path: Path) -> Path:
    with open(path, "w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(SUMMARY_COLUMNS)
        for r in rows:
            w.writerow([_fmt(r[c], 4 if c == "quality_mean" else 1 if c.endswith("pct") else 3) for c in SUMMARY_COLUMNS])
    return path


# ----------------------------------------------------------------------------- figures
def _figure(w: float, h: float):
    from matplotlib.figure import Figure  # no pyplot: no global state, no display (Agg on savefig)

    return Figure(figsize=(w, h), dpi=110, layout="constrained")


def _colors(n: int) -> list:
    import matplotlib

    cmap = matplotlib.colormaps["tab10" if n <= 10 else "tab20"]
    return [cmap(i % cmap.N) for i in range(n)]


def plot_funnel(trials: list[Trial], path: Path) -> Path:
    """Per object (and all objects): % of trials with a force-closure grasp (light), with IK
    solved too (solid) and, when those stages ran, with a path (hatched), lifted (cross-hatched),
    held through the hold (grey) and through every push of the disturbance test (black), one
    bar per variant; each level is drawn over the one before."""
    from matplotlib.patches import Patch

    variants = _ordered(t.variant for t in trials)
    objects = _ordered(t.object for t in trials) + [ALL]
    any_ik = any(t.ik_ran for t in trials)
    any_path = any(t.times.get("planning", 0.0) > 0 for t in trials)
    any_lift = any(t.lifted is not None for t in trials)
    cols = _colors(len(variants))
    n_v = len(variants)
    fig = _figure(min(max(7.0, 2.5 + 0.17 * len(objects) * (n_v + 1)), 16.0), 4.8)
    ax = fig.add_subplot()
    width = 0.8 / n_v
    for j, v in enumerate(variants):
        fcp, ikp, pathp, liftp, heldp, distp = [], [], [], [], [], []
        for o in objects:
            g = [t for t in trials if t.variant == v and (o == ALL or t.object == o)]
            n = len(g) or 1
            fcp.append(100.0 * sum(t.fc for t in g) / n)
            ikp.append(100.0 * sum(t.fc and bool(t.ik_success) for t in g) / n)
            pathp.append(100.0 * sum(t.fc and bool(t.ik_success) and t.path_length is not None for t in g) / n)
            liftp.append(100.0 * sum(t.path_length is not None and bool(t.lifted) for t in g) / n)
            heldp.append(100.0 * sum(t.path_length is not None and bool(t.held) for t in g) / n)
            distp.append(100.0 * sum(t.path_length is not None and bool(t.held) and bool(t.disturbance_held) for t in g) / n)
        xs = [i + (j - (n_v - 1) / 2) * width for i in range(len(objects))]
        ax.bar(xs, fcp, width * 0.92, color=cols[j], alpha=0.35, edgecolor=cols[j], linewidth=0.8)
        if any_ik:
            ax.bar(xs, ikp, width * 0.92, color=cols[j])
        if any_path:
            ax.bar(xs, pathp, width * 0.92, color=cols[j], hatch="///", edgecolor="white", linewidth=0.0)
        if any_lift:
            ax.bar(xs, liftp, width * 0.92, facecolor="none", hatch="xx", edgecolor="black", linewidth=0.6)
            ax.bar(xs, heldp, width * 0.5, facecolor="0.55", edgecolor="black", linewidth=0.5)
            ax.bar(xs, distp, width * 0.5, facecolor="black", linewidth=0.0)
    ax.set_xticks(range(len(objects)))
    ax.set_xticklabels(objects, rotation=30, ha="right")
    for lab in ax.get_xticklabels():
        if lab.get_text() == ALL:
            lab.set_fontweight("bold")
    ax.axvline(len(objects) - 1.5, color="0.6", lw=0.8, ls="--")
    ax.set_ylim(0, 105)
    ax.set_ylabel("% of trials")
    ax.set_title("Success funnel per object and variant")
    ax.grid(axis="y", alpha=0.3)
    handles = [Patch(color=c, label=v) for c, v in zip(cols, variants)]
    handles += [Patch(facecolor="0.5", alpha=0.35, label="light: force closure")]
    if any_ik:
        handles += [Patch(facecolor="0.3", label="solid: force closure\n+ IK solved")]
    if any_path:
        handles += [Patch(facecolor="0.3", hatch="///", edgecolor="white", label="hatched: + path")]
    if any_lift:
        handles += [Patch(facecolor="none", hatch="xx", edgecolor="black", label="cross-hatched: + lifted"),
                    Patch(facecolor="0.55", edgecolor="black", label="grey: + held 2 s"),
                    Patch(facecolor="black", label="black: + every push held")]
    fig.legend(handles=handles, loc="outside right upper", title="variant", fontsize=8, title_fontsize=9)
    fig.savefig(path)
    return path


def plot_stage_times(trials: list[Trial], path: Path) -> Path:
    """Mean time per trial and stage, stacked, one bar per variant (all objects, crashes left out).
    ``other`` is the query total minus its stages (robot world set-up, bookkeeping)."""
    variants = _ordered(t.variant for t in trials)
    stages = ["cloud", "normals", "approach", "slicing", "triplets", "grasp_search", "ik", "planning", "execution"]
    means: dict[str, list[float]] = {s: [] for s in stages + ["other"]}
    totals = []
    for v in variants:
        g = [t for t in trials if t.variant == v and not t.crashed] or []
        n = len(g) or 1
        tot = sum(t.times["total"] for t in g) / n
        acc = 0.0
        for s in stages:
            m = sum(t.times[s] for t in g) / n
            means[s].append(m)
            acc += m
        means["other"].append(max(tot - acc, 0.0))
        totals.append(tot)
    shown = [s for s in stages + ["other"] if any(x > 0 for x in means[s])]
    unit, div = ("s", 1e3) if max(totals or [0]) > 5e3 else ("ms", 1.0)
    cols = _colors(len(shown))
    fig = _figure(9.0, 1.6 + 0.45 * len(variants))
    ax = fig.add_subplot()
    left = [0.0] * len(variants)
    for c, s in zip(cols, shown):
        vals = [x / div for x in means[s]]
        ax.barh(range(len(variants)), vals, left=left, color=c, label=STAGE_LABELS[s], height=0.6)
        left = [a + b for a, b in zip(left, vals)]
    for i, tot in enumerate(totals):
        ax.text(left[i], i, f"  {_nice(tot / div)} {unit}", va="center", fontsize=8)
    ax.set_yticks(range(len(variants)))
    ax.set_yticklabels(variants)
    ax.invert_yaxis()
    ax.set_xlabel(f"mean time per trial ({unit})")
    ax.set_xlim(0, max(left or [1]) * 1.18 or 1)
    ax.set_title("Where the time goes (all objects, mean per trial)")
    ax.grid(axis="x", alpha=0.3)
    fig.legend(loc="outside lower center", ncol=min(len(shown), 5), fontsize=8)
    fig.savefig(path)
    return path


def plot_ik_times(trials: list[Trial], path: Path) -> Path | None:
    """Distribution of t_ik_ms per IK solver among trials that reached IK (log scale)."""
    solvers = _ordered(t.strategies.get("ik") or "?" for t in trials if t.ik_ran)
    if not solvers:
        return None
    import numpy as np

    data, labels = [], []
    for s in solvers:
        g = [t for t in trials if t.ik_ran and (t.strategies.get("ik") or "?") == s]
        data.append([max(t.times["ik"], 1e-3) for t in g])
        ok = sum(bool(t.ik_success) for t in g)
        labels.append(f"{s}\nn={len(g)}, solved {100.0 * ok / len(g):.0f}%")
    fig = _figure(max(5.0, 1.3 * len(solvers) + 1.5), 4.4)
    ax = fig.add_subplot()
    ax.boxplot(data, showfliers=False, widths=0.5)
    rng = np.random.default_rng(0)
    cols = _colors(len(solvers))
    for i, (d, c) in enumerate(zip(data, cols), start=1):
        ax.scatter(i + rng.uniform(-0.15, 0.15, len(d)), d, s=9, color=c, alpha=0.6, zorder=3, linewidths=0)
    ax.set_xticks(range(1, len(solvers) + 1))
    ax.set_xticklabels(labels, fontsize=8)
    ax.set_yscale("log")
    _plain_log_ticks(ax, [x for d in data for x in d])
    ax.set_ylabel("IK time per trial (ms, log scale)")
    ax.set_xlabel("IK solver (trials whose search reached IK)")
    ax.set_title("IK time per solver: all candidates of a trial")
    ax.grid(axis="y", which="both", alpha=0.3)
    fig.savefig(path)
    return path


def _nice(x: float) -> str:
    return f"{x:.0f}" if x >= 100 else f"{x:.1f}" if x >= 10 else f"{x:.2f}"


def _plain_log_ticks(ax, values: list[float]) -> None:
    """Log axis with plain numbers (20, 50, 100) instead of 2x10^1; minor labels on short ranges."""
    from matplotlib.ticker import FuncFormatter, NullFormatter

    fmt = FuncFormatter(lambda v, _: f"{v:g}")
    ax.yaxis.set_major_formatter(fmt)
    if values and max(values) / max(min(values), 1e-9) < 30:
        ax.yaxis.set_minor_formatter(fmt)
    else:
        ax.yaxis.set_minor_formatter(NullFormatter())


def plot_quality(trials: list[Trial], path: Path) -> Path:
    """Histogram of the grasp quality per variant (trials with a grasp)."""
    import numpy as np

    variants = _ordered(t.variant for t in trials)
    metric = _ordered(t.strategies.get("metric") or "quality" for t in trials)
    q_all = [t.quality for t in trials if t.quality is not None]
    lo, hi = (min(q_all), max(q_all)) if q_all else (0.0, 1.0)
    if hi <= lo:
        hi = lo + 1e-3
    bins = np.linspace(lo, hi, 21)
    cols = _colors(len(variants))
    fig = _figure(7.0, 0.6 + 1.3 * len(variants))
    axes = fig.subplots(len(variants), 1, sharex=True, squeeze=False)[:, 0]
    for ax, v, c in zip(axes, variants, cols):
        q = [t.quality for t in trials if t.variant == v and t.quality is not None]
        if q:
            ax.hist(q, bins=bins, color=c, alpha=0.85)
            ax.axvline(float(np.median(q)), color="k", lw=1, ls="--")
        else:
            ax.text(0.5, 0.5, "no grasp found", transform=ax.transAxes, ha="center", va="center", color="0.4")
        n = sum(t.variant == v for t in trials)
        ax.set_ylabel("trials", fontsize=8)
        ax.text(0.99, 0.9, f"{v}  ({len(q)} grasps / {n} trials)", transform=ax.transAxes, ha="right", va="top", fontsize=8)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel(f"grasp quality ({', '.join(metric)} epsilon; dashed: median)")
    axes[0].set_title("Quality of the grasps found, per variant")
    fig.savefig(path)
    return path


# ----------------------------------------------------------------------------- documents
def _columns(rows: list[dict[str, Any]]) -> tuple[bool, bool, bool]:
    """(IK ran, planning ran, execution ran) in any of ``rows``."""
    return (
        any(r["ik_pct"] is not None for r in rows),
        any(r["path_pct"] is not None for r in rows),
        any(r["lift_pct"] is not None for r in rows),
    )


#: the summary tables' columns: (Markdown header, LaTeX header or None for Markdown only, the
#: stage that must have run for the column to show (index into _columns) or None, cell text)
_TABLE_COLUMNS = (
    ("trials", "Trials", None, lambda r: str(r["trials"])),
    ("crashed", None, None, lambda r: str(r["crashed"])),
    ("FC %", "FC (\\%)", None, lambda r: _fmt(r["fc_pct"])),
    ("IK % of FC", "IK (\\%)", 0, lambda r: _fmt(r["ik_pct"])),
    ("path % of IK", "Path (\\%)", 1, lambda r: _fmt(r["path_pct"])),
    ("lift % of path", "Lift (\\%)", 2, lambda r: _fmt(r["lift_pct"])),
    ("held % of path", "Held (\\%)", 2, lambda r: _fmt(r["held_pct"])),
    ("pushes held % of held", "Dist. (\\%)", 2, lambda r: _fmt(r["disturbance_pct"])),
    ("quality (mean)", "$Q$ (mean)", None, lambda r: _fmt(r["quality_mean"], 4)),
    ("holding margin (median)", None, 0, lambda r: _fmt(r["holding_margin_median"], 2)),
    ("contacts ms (mean)", "$t_\\mathrm{contacts}$ (ms)", None, lambda r: _fmt(r["t_contacts_ms_mean"])),
    ("IK ms (median)", "$t_\\mathrm{IK}$ (ms)", 0, lambda r: _fmt(r["t_ik_ms_median"])),
    ("planning ms (median)", "$t_\\mathrm{plan}$ (ms)", 1, lambda r: _fmt(r["t_planning_ms_median"])),
    ("total ms (mean)", "$t_\\mathrm{total}$ (ms)", None, lambda r: _fmt(r["t_total_ms_mean"])),
)


def _table_columns(stages: tuple[bool, bool, bool], tex: bool) -> list[tuple[str, Any]]:
    """(header, cell) of the columns to show, given which stages ran."""
    return [((th if tex else mh), cell) for mh, th, need, cell in _TABLE_COLUMNS
            if (need is None or stages[need]) and (th is not None or not tex)]


def _md_table(rows: list[dict[str, Any]], stages: tuple[bool, bool, bool]) -> str:
    cols = [("object", lambda r: r["object"] if r["object"] != ALL else f"**{ALL}**"), ("variant", lambda r: r["variant"])]
    cols += _table_columns(stages, tex=False)
    lines = ["| " + " | ".join(h for h, _ in cols) + " |", "|" + "|".join("---" if i < 2 else "---:" for i in range(len(cols))) + "|"]
    for r in rows:
        lines.append("| " + " | ".join((f(r) or "–") for _, f in cols) + " |")
    return "\n".join(lines)


def _tex(s: str) -> str:
    rep = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#", "_": r"\_",
           "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}", "^": r"\textasciicircum{}"}
    return "".join(rep.get(ch, ch) for ch in s)


def _booktabs(caption: str, label: str, header: list[str], body: list[list[str]], rule_before: set[int]) -> str:
    """A booktabs table: the first column left, the others right; a rule before the body rows
    in ``rule_before``; cells as given (TeX), empty ones ``--``."""
    out = ["\\begin{table}[t]", "\\centering", f"\\caption{{{caption}}}", f"\\label{{{label}}}",
           "\\begin{tabular}{l" + "r" * (len(header) - 1) + "}", "\\toprule", " & ".join(header) + " \\\\", "\\midrule"]
    for k, cells in enumerate(body):
        if k in rule_before:
            out.append("\\midrule")
        out.append(" & ".join(c if c else "--" for c in cells) + " \\\\")
    out += ["\\bottomrule", "\\end{tabular}", "\\end{table}", ""]
    return "\n".join(out)


def _tex_table(rows: list[dict[str, Any]], caption: str, label: str, first: str, stages: tuple[bool, bool, bool]) -> str:
    cols = _table_columns(stages, tex=True)
    body, rules = [], set()
    for r in rows:
        name = r["object"] if first == "Object" else r["variant"]
        if r["object"] == ALL and first == "Object":
            rules.add(len(body))
            name = "All objects"
        body.append([_tex(name)] + [f(r) for _, f in cols])
    return _booktabs(caption, label, [first] + [h for h, _ in cols], body, rules)


# ----------------------------------------------------------------------------- the paper's tables
#: the paper's Tables I-III as this report lays them out: (title, [(summary.csv key, column of
#: experiments/paper_reference.csv, the paper's header, digits)])
PAPER_TABLES = (
    ("Table I: success (%)", [("fc_pct", "fc_pct", "FC grasp", 1), ("ik_pct", "ik_pct", "IK solution", 1),
                              ("path_pct", "path_pct", "F-CP solution", 1)]),
    ("Table II: point-cloud treatment (ms)", [("n_points_mean", "n_points", "No. points", 0),
                                              ("t_normals_ms_mean", "normals_ms", "Ne", 1),
                                              ("t_approach_ms_mean", "approach_ms", "DA", 1),
                                              ("t_slicing_ms_mean", "slices_ms", "Slices", 1)]),
    ("Table III: grasp, IK and motion planning (ms)", [("t_grasp_ms_mean", "grasp_ms", "Grasp", 1),
                                                        ("t_ik_ms_mean", "ik_ms", "IK", 1),
                                                        ("t_planning_ms_mean", "mp_ms", "MP", 1),
                                                        ("t_paper_total_ms_mean", "total_ms", "Total", 1)]),
)
PAPER_NOTE = (
    "Each cell: ours / the paper's (ours minus the paper's). Rates as in the paper: FC of the trials, IK of "
    "the FC trials, path of the IK-solved trials; times are means over the trials that ran the stage, Grasp "
    "is triplets + pairing + force closure and Total is Grasp + IK + MP. Mean of objects is the paper's "
    "overall figure (the ten objects' values averaged); pooled counts every trial alike (the paper's from its "
    "30 trials per object; not for times). What differs: the hardware (the paper's 2016 computer), the "
    "objects (our catalog's meshes stand in for its GrabCAD models and YCB scans, 20,000 surface samples "
    "instead of its clouds), and our robot stages (our IK, collision model and path re-checks). The paper's "
    "own Totals of the football, the pan and the wood are not the sums of their rows (4397, 3554 and 1943)."
)


def read_paper_reference() -> dict[str, dict[str, float]]:
    """The paper's Tables I-III per object (``experiments/paper_reference.csv``)."""
    from .paths import data_dir

    with open(data_dir("experiments") / "paper_reference.csv", newline="") as f:
        return {r["object"]: {k: float(v) for k, v in r.items() if k != "object"} for r in csv.DictReader(f)}


def _paper_pooled(ref: dict[str, dict[str, float]], col: str) -> float | None:
    """The paper's pooled rate: every object's 30 trials alike, each rate of the stage before."""
    fc = [r["fc_pct"] / 100 for r in ref.values()]
    ik = [r["ik_pct"] / 100 for r in ref.values()]
    path = [r["path_pct"] / 100 for r in ref.values()]
    if col == "fc_pct":
        return 100 * sum(fc) / len(fc)
    if col == "ik_pct":
        return 100 * sum(a * b for a, b in zip(fc, ik)) / sum(fc)
    if col == "path_pct":
        return 100 * sum(a * b * c for a, b, c in zip(fc, ik, path)) / sum(a * b for a, b in zip(fc, ik))
    return None


def _vs(ours: float | None, paper: float | None, digits: int) -> str:
    o = "–" if ours is None else f"{ours:.{digits}f}"
    if paper is None:
        return o
    d = "" if ours is None else f" ({ours - paper:+.{digits}f})"
    return f"{o} / {paper:.{digits}f}{d}"


def paper_tables(rows: list[dict[str, Any]]) -> list[tuple[str, list[str], list[list[str]]]] | None:
    """Tables I-III of every variant beside the paper's: (title, header, body rows of cells),
    or None when some object of the run is not one of the paper's."""
    ref = read_paper_reference()
    objects = _ordered(r["object"] for r in rows if r["object"] != ALL)
    if not objects or not set(objects) <= set(ref):
        return None
    out = []
    for v in _ordered(r["variant"] for r in rows):
        mine = {r["object"]: r for r in rows if r["variant"] == v}
        for title, cols in PAPER_TABLES:
            body = [[o] + [_vs(mine[o][k], ref[o][c], d) for k, c, _, d in cols] for o in objects]
            means = []
            for k, c, _, d in cols:
                vals = [mine[o][k] for o in objects if mine[o][k] is not None]
                means.append(_vs(mean(vals) if vals else None, mean(ref[o][c] for o in objects), d))
            body.append(["mean of objects"] + means)
            body.append(["pooled"] + [_vs(mine[ALL][k], _paper_pooled({o: ref[o] for o in objects}, c), d)
                                      for k, c, _, d in cols])
            out.append((f"{title}, variant {v}", ["Object"] + [h for _, _, h, _ in cols], body))
    return out


def _label_id(s: str) -> str:
    import re

    return re.sub(r"[^A-Za-z0-9]+", "-", s).strip("-") or "x"


def write_tables_tex(rows: list[dict[str, Any]], path: Path, name: str) -> Path:
    stages = _columns(rows)
    variants = _ordered(r["variant"] for r in rows)
    note = ("FC: trials with a force-closure grasp; IK: of those, the ones whose whole-system IK was solved"
            + ("; path: of those, the ones with a collision-free path" if stages[1] else "")
            + ("; lift: of those, the ones whose lift held in physics" if stages[2] else "")
            + "; times: mean over the trials that ran the stage (IK and planning: median).")
    parts = ["% Generated by toolkit.report from trials.csv; needs \\usepackage{booktabs}.", ""]
    overall = [r for r in rows if r["object"] == ALL]
    parts.append(_tex_table(overall, f"{_tex(name)}: every variant over all objects. {note}",
                            f"tab:{_label_id(name)}-variants", "Variant", stages))
    for k, v in enumerate(variants):
        sub = [r for r in rows if r["variant"] == v]
        parts.append(_tex_table(sub, f"{_tex(name)}, variant {_tex(v)}: results per object. {note}",
                                f"tab:{_label_id(name)}-{_label_id(v)}", "Object", stages))
    for title, header, body in paper_tables(rows) or []:  # the two overall rows under a rule
        parts.append(_booktabs(f"{_tex(title)}. {_tex(PAPER_NOTE)}", f"tab:{_label_id(name)}-{_label_id(title)}",
                               [_tex(h) for h in header], [[_tex(c) for c in cells] for cells in body], {len(body) - 2}))
    path.write_text("\n".join(parts))
    return path


def write_report_md(trials: list[Trial], rows: list[dict[str, Any]], pngs: dict[str, Path | None], folder: Path,
                    name: str | None = None) -> Path:
    variants = _ordered(t.variant for t in trials)
    objects = _ordered(t.object for t in trials)
    per = {}
    for t in trials:
        per[(t.object, t.variant)] = per.get((t.object, t.variant), 0) + 1
    n_lo, n_hi = min(per.values()), max(per.values())
    stages = _columns(rows)
    ik, plan, lift = stages
    crashed = [t for t in trials if t.crashed]
    ran = ["contact search"] + (["whole-system IK"] if ik else []) + (["motion planning"] if plan else []) + (
        ["execution in physics"] if lift else [])
    lines = [
        f"# Experiment `{name or folder.name}`",
        "",
        f"From `trials.csv`: {len(trials)} trials = {len(objects)} objects x {len(variants)} variants x "
        + (f"{n_lo} trials" if n_lo == n_hi else f"{n_lo}-{n_hi} trials (the run is not complete)")
        + f"; {sum(t.success for t in trials)} succeeded, {len(crashed)} crashed."
        + (f" Stages: {', '.join(ran[:-1])} and {ran[-1]}." if len(ran) > 1 else " Stage: contact search."),
        "The full configuration of every variant is in [config.resolved.yaml](config.resolved.yaml).",
        "",
        f"**Objects:** {', '.join(objects)}.",
        "",
        "**Variants** (strategy per family):",
        "",
        "| variant | cloud | approach | slicer | sampler | pairing | metric | ik |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for v in variants:
        s = next(t.strategies for t in trials if t.variant == v)
        lines.append(f"| {v} | " + " | ".join(s.get(c) or "–" for c in STRATEGY_COLUMNS) + " |")
    lines += [
        "",
        "## Summary",
        "",
        "FC %: trials with a force-closure grasp. IK % of FC: of those, the trials in which some candidate's "
        "IK was solved (PyBullet forward kinematics within 5 mm, no collision). "
        + ("Path % of IK: of the IK-solved trials, those with a collision-free path from home (re-checked at 1 cm "
           "of link motion). " if plan else "")
        + ("Lift % of path: of those, the trials whose object rose 10 cm with the hands in physics; held %: "
           "those still in the hands (within 2 cm) after the 2 s hold, the execution's success; pushes held % of "
           "held: of the held, those that kept every push of the disturbance test (a fraction of the weight along "
           "each axis). " if lift else "")
        + ("Holding margin: at the IK solution, the force in object weights the fingertips resist on top of the "
           "weight along the worst axis, inside their friction cones with the rated finger torque (negative: the "
           "weight alone is too much). " if ik else "")
        + "Times in ms: contact search (cloud to force-closure search) mean, IK"
        + (" and planning" if plan else "") + " median, whole query mean, each over the trials that ran the stage. "
        "All rows are in `summary.csv`, LaTeX in `tables.tex`.",
        "",
        _md_table([r for r in rows if r["object"] == ALL], stages),
        "",
        "### Per object",
        "",
        _md_table([r for r in rows if r["object"] != ALL], stages),
        "",
    ]
    tables = paper_tables(rows)
    if tables:
        lines += ["## Beside the paper: Tables I-III", "", PAPER_NOTE, ""]
        for title, header, body in tables:
            lines += [f"### {title}", "", "| " + " | ".join(header) + " |",
                      "|---|" + "---:|" * (len(header) - 1)]
            lines += ["| " + " | ".join(c if k < len(body) - 2 else f"**{c}**" if i == 0 else c for i, c in enumerate(cells)) + " |"
                      for k, cells in enumerate(body)]
            lines.append("")
    lines += [
        "## Figures",
        "",
    ]
    desc = {
        "funnel": "Success funnel per object and variant: light bars are the trials with a force-closure grasp"
        + (", solid bars those where IK was also solved." if ik else "."),
        "stage_times": "Mean time per trial by stage (stacked), all objects; 'other' is the rest of the query "
        "(robot world set-up, bookkeeping).",
        "ik_times": "IK time per trial for each solver, among the trials whose search reached IK (log scale; "
        "a trial tries up to search.max_candidates candidates).",
        "quality": "Quality of the grasps found, per variant (dashed: median).",
    }
    for k, p in pngs.items():
        if p is not None:
            lines += [f"### {k.replace('_', ' ')}", "", desc[k], "", f"![{k}]({p.name})", ""]
    if crashed:
        lines += ["## Crashed trials", "", "| object | variant | trial | error |", "|---|---|---:|---|"]
        for t in crashed[:20]:
            lines.append(f"| {t.object} | {t.variant} | {t.trial} | {t.error.replace('|', '/')} |")
        if len(crashed) > 20:
            lines.append(f"| ... | | | {len(crashed) - 20} more in trials.csv |")
        lines.append("")
    path = folder / "report.md"
    path.write_text("\n".join(lines))
    return path


def write_report(folder: str | Path, objects: list[str] | None = None, variants: list[str] | None = None) -> Path:
    """summary.csv, plots, report.md and tables.tex from ``folder/trials.csv``; returns report.md.

    ``objects``/``variants`` give the order of rows and bars (the experiment's); otherwise the
    order of first appearance in the CSV, which for parallel runs is the order trials ended."""
    folder = Path(folder)
    trials = read_trials(folder / "trials.csv")
    if not trials:
        raise InputError(f"{folder / 'trials.csv'}: no trials yet")
    rank_o = {o: i for i, o in enumerate(objects or [])}
    rank_v = {v: i for i, v in enumerate(variants or [])}
    trials.sort(key=lambda t: (rank_v.get(t.variant, len(rank_v)), rank_o.get(t.object, len(rank_o)), t.trial))
    rows = summarise(trials)
    write_summary(rows, folder / "summary.csv")
    pngs = {
        "funnel": plot_funnel(trials, folder / "funnel.png"),
        "stage_times": plot_stage_times(trials, folder / "stage_times.png"),
        "ik_times": plot_ik_times(trials, folder / "ik_times.png"),
        "quality": plot_quality(trials, folder / "quality.png"),
    }
    if pngs["ik_times"] is None and (folder / "ik_times.png").exists():
        (folder / "ik_times.png").unlink()  # a stale picture of an earlier run
    name = experiment_name(folder)
    write_tables_tex(rows, folder / "tables.tex", name)
    return write_report_md(trials, rows, pngs, folder, name)


def experiment_name(folder: Path) -> str:
    """The experiment's ``name:`` from ``folder/config.resolved.yaml``, else the folder's name
    (the output folder may be named otherwise, with ``output:``)."""
    import yaml

    try:
        name = yaml.safe_load((folder / "config.resolved.yaml").read_text()).get("name")
    except (OSError, AttributeError, yaml.YAMLError):
        name = None
    return str(name) if name else folder.name
