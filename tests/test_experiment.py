"""Experiment files, `toolkit validate` / `toolkit run`, trials.csv, resume, executors, reports.

The command line is exercised as a user meets it (``python -m toolkit`` in a subprocess): exit 2
with one line naming the file and key, no traceback; a tiny golden run whose CSV is checked.
"""

from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]

# the documented columns of trials.csv (toolkit/runner.py), spelled out: this is the contract
TIMINGS = ("cloud", "normals", "approach", "slicing", "triplets", "grasp_search", "ik", "planning", "execution", "total")
COLUMNS = [
    "object", "variant", "trial", "seed", "success", "failed_stage", "quality", "force_closure",
    "ik_solver", "ik_success", "ik_error_m", "ik_iterations", "path_length", "lifted",
    *[f"t_{s}_ms" for s in TIMINGS],
    "slices_right", "slices_left", "triplets_right", "triplets_left", "pairs_tested", "fc_pairs", "ik_calls",
    "n_points", "error", "cloud", "approach", "slicer", "sampler", "pairing", "metric", "ik",
    "holding_margin", "holding_worst", "held", "directions_held", "disturbance_held", "max_slip_m",
]


def toolkit(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "toolkit", *args], cwd=cwd, capture_output=True, text=True, timeout=600
    )


def assert_clean_error(p: subprocess.CompletedProcess, *needles: str) -> None:
    assert p.returncode == 2, (p.returncode, p.stdout, p.stderr)
    assert "Traceback" not in p.stderr, p.stderr
    lines = [ln for ln in p.stderr.splitlines() if ln.strip() and not ln.startswith("pybullet build time")]
    assert len(lines) == 1, p.stderr
    for n in needles:
        assert n in lines[0], lines[0]


def write(path: Path, doc: dict) -> Path:
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def read_rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def untimed(rows: list[dict[str, str]]) -> dict[tuple, dict[str, str]]:
    return {(r["object"], r["variant"], r["trial"]): {k: v for k, v in r.items() if not k.startswith("t_")} for r in rows}


GOLDEN = {
    "name": "golden",
    "objects": ["rugbyball", "wheel"],
    "trials": 2,
    "seed": 7,
    "stages": "contacts",
    "pipeline": {"metric": {"mu": 0.4, "threshold": 0.03}},
    "variants": [
        {"name": "random", "sampler": {"name": "random"}},
        {"name": "cross", "sampler": {"name": "cross_slice"}},
    ],
    "executor": {"name": "serial"},
}


# ----------------------------------------------------------------------------- validation
BASE = {"name": "bad", "objects": ["rugbyball"], "trials": 2, "stages": "contacts"}


@pytest.mark.parametrize(
    "patch, needles",
    [
        ({"trails": 3}, ["bad.yaml:trails", "unknown key", "trials"]),
        ({"stages": "ik", "variants": [{"name": "a"}, {"name": "b"}, {"name": "c", "ik": {"name": "nope"}}]},
         ["bad.yaml:variants[2].ik.name", "'nope'", "transpose", "analytic"]),
        ({"variants": [{"name": "a", "sampler": {"name": "randm"}}]}, ["bad.yaml:variants[0].sampler.name", "cross_slice"]),
        ({"trials": "thirty"}, ["bad.yaml:trials", "integer"]),
        ({"pipeline": {"metric": {"mu": "high"}}}, ["bad.yaml:pipeline.metric.mu", "number"]),
        ({"variants": [{"name": "a", "search": {"max_candidates": 0}}]}, ["bad.yaml:variants[0].search.max_candidates"]),
        ({"objects": ["rugbyball", "no/such/part.stl"]}, ["bad.yaml:objects[1]", "no/such/part.stl", "rugbyball"]),
        ({"objects": [{"path": "rugbyball", "scael": 2}]}, ["bad.yaml:objects[0].scael", "unknown key"]),
        ({"variants": [{"name": "a"}, {"name": "b"}, {"name": "a"}]}, ["bad.yaml:variants[2].name", "duplicate", "'a'"]),
        ({"variants": [{"name": "a", "ikk": {"name": "dls"}}]}, ["bad.yaml:variants[0].ikk", "unknown key", "ik"]),
        ({"stages": "lift"}, ["bad.yaml:stages", "'lift'", "contacts, ik, plan, execute"]),
        ({"stages": "execute", "variants": [{"name": "a", "planner": {"name": "rrt"}}]},
         ["bad.yaml:variants[0].planner", "'rrt'", "rrt_connect"]),
        ({"executor": {"name": "threads"}}, ["bad.yaml:executor.name", "serial", "process", "ray"]),
        ({"executor": {"name": "process", "address": "auto"}}, ["bad.yaml:executor.address", "only executor ray"]),
        ({"executor": {"name": "ray", "address": "10.0.0.1"}}, ["bad.yaml:executor.address", "local, auto, HOST:PORT"]),
        ({"grid": {"metric.mu": [0.3]}}, ["bad.yaml:grid.metric.mu", "pipeline.<block>.<parameter>"]),
        ({"grid": {"pipeline.metric.mu": [0.3, "x"]}}, ["bad.yaml:grid[mu=x].metric.mu"]),
        ({"stages": "execute", "variants": [{"name": "a", "controller": {"name": "pid"}}]},
         ["bad.yaml:variants[0].controller", "'pid'", "balanced_grip", "equal_grip"]),
        ({"stages": "execute", "pipeline": {"controller": {"lfit_m": 0.1}}},
         ["bad.yaml:pipeline.controller.lfit_m", "unknown key", "lift_m"]),
        ({"pipeline": {"execution": {"lift_m": 0.1}}}, ["bad.yaml:pipeline.execution", "controller:", "search.screen_holding"]),
        ({"objects": [{"path": "rugbyball", "friction": 2.0}]}, ["bad.yaml:objects[0].friction", "1.5"]),
        ({"objects": [{"path": "rugbyball", "mass": -1}]}, ["bad.yaml:objects[0].mass", "greater than 0"]),
    ],
    ids=["unknown-key", "unknown-ik", "unknown-sampler", "wrong-type", "wrong-param-type", "out-of-range",
         "missing-object-file", "object-unknown-key", "duplicate-variant", "variant-unknown-block", "stage-unknown",
         "planner-unknown", "unknown-executor", "address-not-ray", "address-format", "grid-key", "grid-value",
         "controller-unknown", "controller-unknown-key", "execution-block-moved", "friction-too-high", "mass-negative"],
)
def test_validate_rejects_with_one_line_naming_the_key(tmp_path, patch, needles):
    exp = write(tmp_path / "bad.yaml", {**BASE, **patch})
    assert_clean_error(toolkit("validate", str(exp), cwd=tmp_path), *needles)


def test_run_rejects_before_running_anything(tmp_path):
    exp = write(tmp_path / "bad.yaml", {**BASE, "stages": "ik", "variants": [{"name": "x", "ik": {"name": "nope"}}]})
    assert_clean_error(toolkit("run", str(exp), cwd=tmp_path), "bad.yaml:variants[0].ik.name", "nope")
    assert not (tmp_path / "results").exists()
    assert_clean_error(toolkit("run", "missing.yaml", cwd=tmp_path), "missing.yaml", "no such")
    (tmp_path / "broken.yaml").write_text("name: x\nobjects: [rugbyball\n")
    assert_clean_error(toolkit("validate", "broken.yaml", cwd=tmp_path), "broken.yaml", "YAML")


def toolkit_without_ray(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    """``toolkit ARGS`` as on a machine without ray (importing it fails, whether installed or not)."""
    code = "import sys; sys.modules['ray'] = None; sys.argv = ['toolkit', *sys.argv[1:]]; from toolkit.cli import main; main()"
    return subprocess.run([sys.executable, "-c", code, *args], cwd=cwd, capture_output=True, text=True, timeout=600)


def test_ray_without_ray_is_a_clear_error(tmp_path):
    exp = write(tmp_path / "bad.yaml", {**BASE, "executor": {"name": "ray", "address": "auto"}})
    assert_clean_error(toolkit_without_ray("validate", str(exp), cwd=tmp_path), "bad.yaml:executor", "pip install -e .[ray]")
    assert_clean_error(toolkit_without_ray("run", str(exp), cwd=tmp_path), "bad.yaml:executor", "pip install -e .[ray]")
    ok = write(tmp_path / "ok.yaml", {**BASE, "name": "ok"})
    assert_clean_error(toolkit_without_ray("run", str(ok), "--executor", "ray", cwd=tmp_path), "executor ray", "pip install -e .[ray]")
    assert not (tmp_path / "results").exists()


def test_ray_is_imported_only_by_the_ray_executor(tmp_path):
    """ray takes ~0.6 s to import: validating any experiment (ray's included) and the serial and
    process executors never import it."""
    doc = {**GOLDEN, "name": "r", "objects": ["rugbyball"], "trials": 1, "variants": GOLDEN["variants"][:1]}
    write(tmp_path / "s.yaml", {**doc, "output": "s"})
    write(tmp_path / "p.yaml", {**doc, "output": "p", "executor": {"name": "process", "workers": 1}})
    write(tmp_path / "onray.yaml", {**doc, "executor": {"name": "ray", "address": "auto"}})
    code = (
        "import sys, toolkit.cli, toolkit.bench, toolkit.report\n"
        "from toolkit.experiment import load_experiment, ray_available\n"
        "from toolkit.runner import run\n"
        "if __name__ == '__main__':\n"
        "    if ray_available():  # a ray experiment validates without importing ray\n"
        "        load_experiment('onray.yaml')\n"
        "    for f in ('s.yaml', 'p.yaml'):\n"
        "        assert run(f, progress=False, report=False).n_run == 1\n"
        "    print('ray' in sys.modules)\n"
    )
    (tmp_path / "probe.py").write_text(code)
    p = subprocess.run([sys.executable, "probe.py"], cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip().splitlines()[-1] == "False"


def test_validate_prints_the_size_of_the_run(tmp_path):
    exp = write(tmp_path / "ok.yaml", {**GOLDEN, "objects": ["rugbyball", "wheel", "bunny"], "trials": 5})
    p = toolkit("validate", str(exp), cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip().splitlines()[-1].startswith("ok.yaml: 3 objects x 2 variants x 5 trials = 30 trials")
    assert not (tmp_path / "results").exists()


def test_shipped_experiment_files_are_valid():
    from toolkit.experiment import load_experiment
    from toolkit.catalog import catalog_names

    quick = load_experiment(REPO / "experiments" / "quick.yaml")
    assert quick.n_trials <= 16 and quick.stages[-1] == "ik"
    paper = load_experiment(REPO / "experiments" / "paper.yaml")
    assert len(paper.objects) == 10 and paper.trials == 30
    (v,) = paper.variants
    cfg = v.config()
    assert cfg["metric"]["mu"] == 0.4 and cfg["metric"]["threshold"] == 0.03 and cfg["ik"]["name"] == "transpose"
    abl = load_experiment(REPO / "experiments" / "ablation.yaml")
    assert {o.label for o in abl.objects} == set(catalog_names())
    assert {v.config()["ik"]["name"] for v in abl.variants} == {"transpose", "dls", "pybullet", "lm", "analytic"}
    assert abl.stages == ("contacts", "ik") and abl.executor.name == "process"
    smp = load_experiment(REPO / "experiments" / "samplers.yaml")
    assert {o.label for o in smp.objects} == set(catalog_names())
    assert {v.config()["sampler"]["name"] for v in smp.variants} == {"cross_slice", "opposed", "random"}
    assert {v.config()["ik"]["name"] for v in smp.variants} == {"analytic"}


# ----------------------------------------------------------------------------- model
def test_grid_expands_into_named_variants(tmp_path):
    from toolkit.experiment import build_experiment

    raw = {**BASE, "stages": "ik", "grid": {"pipeline.metric.mu": [0.3, 0.6], "pipeline.ik.name": ["dls", "analytic"]}}
    exp = build_experiment(raw, tmp_path / "g.yaml", check_objects=False)
    assert [v.name for v in exp.variants] == ["mu=0.3,ik=dls", "mu=0.3,ik=analytic", "mu=0.6,ik=dls", "mu=0.6,ik=analytic"]
    cfgs = {v.name: v.config() for v in exp.variants}
    assert cfgs["mu=0.6,ik=dls"]["metric"]["mu"] == 0.6 and cfgs["mu=0.6,ik=dls"]["ik"]["name"] == "dls"
    assert cfgs["mu=0.3,ik=analytic"]["metric"]["threshold"] == 0.03  # defaults filled in

    raw["variants"] = [{"name": "rand", "sampler": "random"}, {"name": "cross"}]
    raw["grid"] = {"pipeline.metric.mu": [0.3, 0.4]}
    exp = build_experiment(raw, tmp_path / "g.yaml", check_objects=False)
    assert [v.name for v in exp.variants] == ["rand,mu=0.3", "rand,mu=0.4", "cross,mu=0.3", "cross,mu=0.4"]
    assert exp.variants[1].config()["sampler"]["name"] == "random"
    assert exp.n_trials == 1 * 4 * 2


def test_variant_blocks_override_the_pipeline(tmp_path):
    from toolkit.experiment import build_experiment

    raw = {**BASE, "stages": "ik", "pipeline": {"ik": {"name": "transpose", "max_iterations": 100}, "search": {"max_candidates": 3}},
           "variants": [{"name": "t", "ik": {"time_budget_s": 0.5}}, {"name": "d", "ik": {"name": "dls"}},
                        {"name": "s", "search": {"max_pairs_per_axis": 10}}]}
    t, d, s = (v.config() for v in build_experiment(raw, tmp_path / "v.yaml", check_objects=False).variants)
    assert t["ik"]["name"] == "transpose" and t["ik"]["max_iterations"] == 100 and t["ik"]["time_budget_s"] == 0.5
    assert d["ik"]["name"] == "dls" and d["ik"]["max_iterations"] == 150  # another strategy: its own defaults
    assert s["search"]["max_candidates"] == 3 and s["search"]["max_pairs_per_axis"] == 10


def test_trial_seeds_are_shared_by_variants_and_stable(tmp_path):
    from toolkit.experiment import build_experiment
    from toolkit.runner import tasks_for

    raw = {**GOLDEN, "objects": ["rugbyball", "wheel"]}
    exp = build_experiment(raw, tmp_path / "s.yaml", check_objects=False)
    tasks = tasks_for(exp)
    by = {}
    for t in tasks:
        by.setdefault((t.obj.label, t.trial), set()).add(t.seed)
    assert all(len(s) == 1 for s in by.values())  # the same seed in every variant
    assert len({next(iter(s)) for s in by.values()}) == len(by)  # different across objects and trials
    # objects added in front do not change the others' seeds
    exp2 = build_experiment({**raw, "objects": ["bunny", "rugbyball", "wheel"]}, tmp_path / "s.yaml", check_objects=False)
    assert exp2.trial_seed("wheel", 1) == exp.trial_seed("wheel", 1)
    ss = np.random.SeedSequence(7, spawn_key=(__import__("zlib").crc32(b"wheel"), 1))
    assert exp.trial_seed("wheel", 1) == int(ss.generate_state(1, dtype=np.uint32)[0])


def test_objects_carry_their_mass_and_friction_and_keep_their_seeds(tmp_path):
    """An ablation over the true friction: the same object listed with two frictions gets two
    labels, the same trial seeds as the plain object, and loads with each friction and mass."""
    from toolkit.experiment import build_experiment

    raw = {**GOLDEN, "objects": ["rugbyball", {"path": "rugbyball", "friction": 0.3},
                                 {"path": "rugbyball", "friction": 0.6, "mass": 2.0}]}
    exp = build_experiment(raw, tmp_path / "f.yaml")
    assert [o.label for o in exp.objects] == ["rugbyball", "rugbyball[mu=0.3]", "rugbyball[m=2,mu=0.6]"]
    assert len({exp.trial_seed(o, 1) for o in exp.objects}) == 1
    plain, low, heavy = (o.load() for o in exp.objects)
    assert (plain.friction, plain.mass_kg) == (0.4, 0.44)
    assert (low.friction, low.mass_kg) == (0.3, 0.44) and (heavy.friction, heavy.mass_kg) == (0.6, 2.0)
    resolved = exp.resolved()["objects"]
    assert resolved[2]["friction"] == 0.6 and resolved[2]["mass"] == 2.0 and "friction" not in resolved[0]


# ----------------------------------------------------------------------------- golden run
@pytest.fixture(scope="module")
def golden(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("golden")
    write(d / "golden.yaml", GOLDEN)
    p = toolkit("run", "golden.yaml", cwd=d)
    assert p.returncode == 0, p.stderr  # every trial found a force-closure grasp
    assert "Traceback" not in p.stderr
    return d


def test_golden_run_writes_the_documented_records(golden):
    out = golden / "results" / "golden"  # output: default, relative to the current folder
    with open(out / "trials.csv", newline="") as f:
        assert next(csv.reader(f)) == COLUMNS
    rows = read_rows(out / "trials.csv")
    assert len(rows) == 2 * 2 * 2
    assert {(r["object"], r["variant"], r["trial"]) for r in rows} == {
        (o, v, str(t)) for o in ("rugbyball", "wheel") for v in ("random", "cross") for t in (0, 1)
    }
    seeds = {}
    for r in rows:
        seeds.setdefault((r["object"], r["trial"]), set()).add(r["seed"])
        assert r["success"] == "true" and r["failed_stage"] == "" and r["error"] == ""
        assert r["force_closure"] == "true" and float(r["quality"]) >= 0.03
        assert r["ik_solver"] == "" and r["path_length"] == "" and r["lifted"] == ""
        assert float(r["t_total_ms"]) > 0 and int(r["n_points"]) > 1000 and int(r["fc_pairs"]) >= 1
        assert r["sampler"] == {"random": "random", "cross": "cross_slice"}[r["variant"]]
        assert r["metric"] == "ferrari_canny" and r["approach"] == "fixed_v"
    assert all(len(s) == 1 for s in seeds.values())

    summary = read_rows(out / "summary.csv")
    assert [(r["object"], r["variant"]) for r in summary] == [
        (o, v) for v in ("random", "cross") for o in ("rugbyball", "wheel", "all objects")
    ]
    for r in summary:
        assert r["fc_pct"] == "100.0" and r["ik_pct"] == "" and r["path_pct"] == "" and r["lift_pct"] == ""
        assert r["trials"] == ("4" if r["object"] == "all objects" else "2")
        assert float(r["t_total_ms_mean"]) > 0 and float(r["t_grasp_search_ms_median"]) > 0
    for name in ("funnel.png", "stage_times.png", "quality.png"):
        assert (out / name).stat().st_size > 5000
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not (out / "ik_times.png").exists()  # no IK in a contacts run
    md = (out / "report.md").read_text()
    assert "![funnel](funnel.png)" in md and "| **all objects** | random |" in md
    tex = (out / "tables.tex").read_text()
    assert "\\toprule" in tex and "\\bottomrule" in tex and "All objects" in tex
    resolved = yaml.safe_load((out / "config.resolved.yaml").read_text())
    assert [v["name"] for v in resolved["variants"]] == ["random", "cross"]
    assert resolved["variants"][0]["pipeline"]["metric"]["cone_edges"] == 8  # defaults written out


def test_resume_runs_only_what_is_missing(golden):
    out = golden / "results" / "golden"
    before = (out / "trials.csv").read_bytes()
    full = untimed(read_rows(out / "trials.csv"))
    p = toolkit("run", "golden.yaml", cwd=golden)
    assert p.returncode == 0, p.stderr
    assert (out / "trials.csv").read_bytes() == before  # nothing ran again

    lines = before.decode().splitlines(keepends=True)
    gone = next(csv.DictReader([lines[0], lines[3]]))
    (out / "trials.csv").write_text("".join(lines[:3] + lines[4:]))
    p = toolkit("run", "golden.yaml", cwd=golden)
    assert p.returncode == 0, p.stderr
    rows = read_rows(out / "trials.csv")
    assert len(rows) == 8
    assert untimed(rows[-1:]) == untimed([gone])  # exactly that trial, with the same outcome

    # a row cut short (the run was killed mid-write) is dropped and run again
    data = (out / "trials.csv").read_bytes()
    (out / "trials.csv").write_bytes(data[: len(data) - 40])
    p = toolkit("run", "golden.yaml", cwd=golden)
    assert p.returncode == 0, p.stderr
    rows = read_rows(out / "trials.csv")
    assert len(rows) == 8 and all(len(r) == len(COLUMNS) and None not in r.values() for r in rows)
    assert untimed(rows) == full


def test_resume_refuses_a_changed_variant(golden, tmp_path):
    exp = {**GOLDEN, "output": str(golden / "results" / "golden"),
           "variants": [{"name": "random", "sampler": {"name": "random", "nmax": 50}}, GOLDEN["variants"][1]]}
    write(tmp_path / "changed.yaml", exp)
    assert_clean_error(toolkit("run", "changed.yaml", cwd=tmp_path), "variant 'random' changed", "sampler.nmax")


# ----------------------------------------------------------------------------- crashes
def test_a_trial_that_raises_is_recorded_and_the_run_goes_on(tmp_path):
    import trimesh

    # a mesh that loads (4 vertices, 2 faces, 0.5 m across) but is flat: its cloud cannot be searched
    trimesh.Trimesh([[0, 0, 0], [0.5, 0, 0], [0.5, 0.5, 0], [0, 0.5, 0]], [[0, 1, 2], [0, 2, 3]]).export(tmp_path / "sheet.obj")
    write(tmp_path / "crash.yaml", {**BASE, "name": "crash", "objects": ["sheet.obj", "rugbyball"], "executor": "serial"})
    p = toolkit("run", "crash.yaml", cwd=tmp_path)
    assert p.returncode == 1, p.stderr  # some trials failed: a result, not an error
    assert "Traceback" not in p.stderr and "2 crashed" in p.stdout
    rows = read_rows(tmp_path / "results" / "crash" / "trials.csv")
    assert len(rows) == 4
    for r in rows:
        if r["object"] == "sheet":
            assert r["failed_stage"] == "crash" and r["success"] == "false" and "flat" in r["error"]
        else:
            assert r["success"] == "true" and r["error"] == ""
    md = (tmp_path / "results" / "crash" / "report.md").read_text()
    assert "## Crashed trials" in md and "2 crashed" in md


def test_an_exception_inside_run_query_becomes_a_crash_row(tmp_path, monkeypatch):
    import toolkit.query
    from toolkit.runner import run

    real = toolkit.query.run_query

    def flaky(obj, pipeline, seed, stages, session=None):
        if seed == calls["bad"]:
            raise RuntimeError("simulated solver bug")
        return real(obj, pipeline, seed=seed, stages=stages, session=session)

    from toolkit.experiment import load_experiment
    from toolkit.runner import run_experiment

    path = write(tmp_path / "f.yaml", {**BASE, "name": "flaky", "trials": 3, "output": str(tmp_path / "out")})
    exp = load_experiment(path)
    calls = {"bad": exp.trial_seed("rugbyball", 1)}
    monkeypatch.setattr(toolkit.query, "run_query", flaky)
    outcome = run(exp, progress=False, report=False)
    rows = read_rows(tmp_path / "out" / "trials.csv")
    assert [r["failed_stage"] for r in rows] == ["", "crash", ""]
    assert rows[1]["error"] == "RuntimeError: simulated solver bug"
    assert outcome.n_crashed == 1 and outcome.n_success == 2 and not outcome.all_succeeded
    # the Python API: resumes (nothing to run), writes the report, returns the output folder
    assert run_experiment(path, progress=False) == tmp_path / "out"
    assert len(read_rows(tmp_path / "out" / "trials.csv")) == 3 and (tmp_path / "out" / "report.md").exists()


def test_point_cloud_objects_may_run_the_robot_stages(tmp_path):
    """A cloud file gets its collision model from the reconstruction family; a flat one is
    refused when the file is validated."""
    from toolkit.errors import ConfigError
    from toolkit.experiment import build_experiment

    u = np.random.default_rng(0).normal(size=(3000, 3))
    np.save(tmp_path / "ball.npy", 0.15 * u / np.linalg.norm(u, axis=1, keepdims=True))
    raw = {**BASE, "objects": ["ball.npy"]}
    assert build_experiment(raw, tmp_path / "c.yaml").objects[0].label == "ball"
    exp = build_experiment({**raw, "stages": "ik", "pipeline": {"reconstruction": {"name": "poisson"}}}, tmp_path / "c.yaml")
    assert exp.variants[0].config()["reconstruction"]["name"] == "poisson"
    np.save(tmp_path / "flat.npy", np.c_[u[:, :2], np.zeros(len(u))])
    with pytest.raises(ConfigError, match=r"c.yaml:objects\[0\]: .*flat.npy: the points are flat"):
        build_experiment({**raw, "objects": ["flat.npy"], "stages": "ik"}, tmp_path / "c.yaml")


# ----------------------------------------------------------------------------- executors
def test_serial_and_process_executors_give_the_same_rows(tmp_path):
    doc = {**GOLDEN, "name": "ex", "objects": ["rugbyball", "football"], "trials": 2}
    write(tmp_path / "serial.yaml", {**doc, "output": "serial"})
    write(tmp_path / "process.yaml", {**doc, "output": "process", "executor": {"name": "process", "workers": 2}})
    for name in ("serial", "process"):
        p = toolkit("run", f"{name}.yaml", "--no-progress", cwd=tmp_path)
        assert p.returncode == 0, p.stderr
    a, b = read_rows(tmp_path / "serial" / "trials.csv"), read_rows(tmp_path / "process" / "trials.csv")
    assert len(a) == len(b) == 8
    assert untimed(a) == untimed(b)


def test_bench_runner_prints_the_figures_of_each_executor(tmp_path):
    import json

    write(tmp_path / "b.yaml", {**GOLDEN, "name": "b", "objects": ["rugbyball"]})
    p = toolkit("bench", "runner", "b.yaml", "--executors", "serial,process", "--trials", "2", "--workers", "2", "--json", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    rows = json.loads(p.stdout)
    assert [(r["executor"], r["workers"], r["trials"]) for r in rows] == [("serial", 1, 4), ("process", 2, 4)]
    for r in rows:
        assert r["same_rows"] is True and r["succeeded"] == 4
        assert r["e2e_s"] > r["wall_s"] > 0 and r["trial_s"] > 0 and r["speedup"] > 0
        assert r["overhead_pct"] > -100
    assert rows[0]["speedup"] == 1.0
    assert not (tmp_path / "results").exists()  # its runs go to a temporary folder


def test_ctrl_c_leaves_whole_rows_and_the_run_resumes(tmp_path):
    write(tmp_path / "long.yaml", {**BASE, "name": "long", "trials": 60, "executor": {"name": "process", "workers": 2}})
    csv_path = tmp_path / "results" / "long" / "trials.csv"
    # SIGINT back to its default: a job started in the background (as CI may run this suite)
    # inherits SIGINT ignored, and Python then never raises KeyboardInterrupt
    p = subprocess.Popen([sys.executable, "-m", "toolkit", "run", "long.yaml"], cwd=tmp_path, text=True,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    t0 = time.time()
    while time.time() - t0 < 120 and not (csv_path.exists() and csv_path.read_text().count("\n") >= 4):
        time.sleep(0.05)
    os.killpg(p.pid, signal.SIGINT)  # as a terminal's Ctrl-C does: the whole process group
    _, err = p.communicate(timeout=120)
    assert p.returncode == 130 and "Traceback" not in err and "resume" in err, err
    rows = read_rows(csv_path)
    assert 3 <= len(rows) < 60 and all(None not in r.values() and r["success"] in ("true", "false") for r in rows)
    done = {(r["trial"]) for r in rows}
    p = toolkit("run", "long.yaml", "--executor", "serial", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    rows2 = read_rows(csv_path)
    assert len(rows2) == 60 and len({r["trial"] for r in rows2}) == 60 and done <= {r["trial"] for r in rows2}


# ----------------------------------------------------------------------------- end to end
@pytest.mark.slow
@pytest.mark.ci
def test_quick_experiment_end_to_end(tmp_path):
    """experiments/quick.yaml as shipped: IK stage, process executor, report with the IK plot."""
    p = toolkit("run", str(REPO / "experiments" / "quick.yaml"), cwd=tmp_path)
    assert p.returncode in (0, 1), p.stderr
    out = tmp_path / "results" / "quick"
    rows = read_rows(out / "trials.csv")
    assert len(rows) == 12 and not any(r["failed_stage"] == "crash" for r in rows)
    for r in rows:
        if r["failed_stage"] not in ("cloud", "approach", "slicing", "triplets", "force_closure"):
            assert r["ik_solver"] == r["ik"] and int(r["ik_calls"]) >= 1 and float(r["ik_error_m"]) >= 0
    for name in ("summary.csv", "report.md", "tables.tex", "funnel.png", "stage_times.png", "ik_times.png", "quality.png"):
        assert (out / name).exists(), name
    summary = read_rows(out / "summary.csv")
    assert {r["variant"] for r in summary} == {"analytic", "lm"}
    assert all(r["ik_pct"] != "" for r in summary if r["fc_grasps"] != "0")


def test_report_tables_show_the_stages_that_ran():
    """The report's tables have the path and lift columns (and the planning time) only when
    those stages ran, in Markdown and LaTeX alike, cells in the header's order; the median
    holding margin (Markdown only) when IK ran."""
    from toolkit.report import ALL, SUMMARY_COLUMNS, _columns, _md_table, _tex_table

    base = dict.fromkeys(SUMMARY_COLUMNS)
    base.update(object=ALL, variant="v", trials=4, crashed=0, fc_pct=100.0, ik_pct=75.0, quality_mean=0.05,
                t_contacts_ms_mean=12.0, t_ik_ms_median=3.0, t_total_ms_mean=40.0)
    ik_only = dict(base)
    planned = dict(base, path_pct=66.7, t_planning_ms_median=123.4)
    lifted = dict(planned, lift_pct=50.0, held_pct=50.0, disturbance_pct=100.0)
    executed = ["path % of IK", "lift % of path", "held % of path", "pushes held % of held", "planning ms (median)"]
    for row, heads in ((ik_only, []), (planned, ["path % of IK", "planning ms (median)"]), (lifted, executed)):
        md = _md_table([row], _columns([row])).splitlines()
        head = [c.strip() for c in md[0].strip("|").split("|")]
        cells = [c.strip() for c in md[2].strip("|").split("|")]
        assert len(head) == len(cells) == 11 + len(heads)
        assert "holding margin (median)" in head
        for h in executed:
            assert (h in head) == (h in heads)
        if "planning ms (median)" in head:
            assert cells[head.index("planning ms (median)")] == "123.4"
            assert cells[head.index("path % of IK")] == "66.7"
        assert cells[head.index("total ms (mean)")] == "40.0"
        tex = _tex_table([row], "c", "l", "Variant", _columns([row]))
        header = next(line for line in tex.splitlines() if line.startswith("Variant"))
        data = next(line for line in tex.splitlines() if line.startswith("v &"))
        assert header.count("&") == data.count("&") == 7 + len(heads)
        assert ("Path" in header) == bool(heads) and ("Lift" in header) == ("lift % of path" in heads)


def test_report_is_titled_with_the_experiment_name(tmp_path):
    """An output folder named otherwise (output:) still titles the report and tables with the
    experiment's name: config.resolved.yaml's, else the folder's."""
    from toolkit.report import experiment_name

    out = tmp_path / "somewhere"
    out.mkdir()
    assert experiment_name(out) == "somewhere"
    (out / "config.resolved.yaml").write_text("name: ablation\nobjects: []\n")
    assert experiment_name(out) == "ablation"
    (out / "config.resolved.yaml").write_text(": : not yaml [")
    assert experiment_name(out) == "somewhere"
