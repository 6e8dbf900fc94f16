"""The ``toolkit`` command line (shared/INTERFACE.md).

Exit codes: 0 done; 1 ran but found no grasp / some trials failed; 2 bad input or usage
(one line on stderr, no traceback).
"""

from __future__ import annotations

import contextlib
import json
import os
import sys
from pathlib import Path
from typing import Optional

import numpy as np
import typer

from .errors import InputError

HELP_OPTIONS = {"help_option_names": ["-h", "--help"]}
app = typer.Typer(
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    context_settings=HELP_OPTIONS,
    help="Bimanual grasps of bulky objects with two anthropomorphic hands.",
)
bench_app = typer.Typer(no_args_is_help=True, context_settings=HELP_OPTIONS, help="Benchmarks that print their figures.")
app.add_typer(bench_app, name="bench")


def _print_version(value: bool) -> None:
    if value:
        from . import __version__

        typer.echo(f"toolkit {__version__}")
        raise typer.Exit(0)


@app.callback()
def _toolkit(
    version: bool = typer.Option(False, "--version", callback=_print_version, is_eager=True, help="print the version and exit"),
) -> None:
    """Bimanual grasps of bulky objects with two anthropomorphic hands."""


def _console():
    """A rich console for tables: the terminal's width in a terminal; piped or redirected, wide
    enough that no name or number is folded across lines (for grep and files)."""
    import sys

    from rich.console import Console

    return Console() if sys.stdout.isatty() else Console(width=220)


#: the strategy options' help: the names are listed by `toolkit strategies` and completed by the
#: shell (building them imports every family's registry, about 1 s, which --help does not pay)
_LISTED = " (toolkit strategies lists them; TAB completes them)"


def _completion(values):
    """Shell completion from ``values()``, asked for only when the shell completes."""
    return lambda incomplete: [v for v in values() if v.startswith(incomplete)]


def _names(family: str):
    """Shell completion of a family's registered strategy names."""

    def names():
        from .strategies import FAMILIES

        return FAMILIES[family].names()

    return _completion(names)


def _stage_names():
    from .pipeline import STAGES

    return STAGES


def _cloud_names():
    from typing import get_args

    from .objects import CloudConfig

    return get_args(CloudConfig.model_fields["name"].annotation)


def _fail(msg: str) -> None:
    typer.echo(f"error: {msg}", err=True)
    raise typer.Exit(2)


@contextlib.contextmanager
def stdout_to_stderr(active: bool = True):
    """Send everything written to fd 1 (C libraries included: PyBullet prints at import)
    to stderr, so that --json output is the only thing on stdout."""
    if not active:
        yield
        return
    sys.stdout.flush()
    saved = os.dup(1)
    os.dup2(2, 1)
    old = sys.stdout
    sys.stdout = sys.stderr
    try:
        yield
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        os.dup2(saved, 1)
        os.close(saved)
        sys.stdout = old


def _load_yaml(path: Path, what: str) -> dict:
    import yaml

    if not path.exists():
        _fail(f"{path}: no such {what} file")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f" line {mark.line + 1}" if mark else ""
        _fail(f"{path}:{where} not valid YAML ({getattr(e, 'problem', e)})")
    except OSError as e:
        _fail(f"{path}: cannot read ({e.strerror})")
    if data is None:
        data = {}
    if not isinstance(data, dict):
        _fail(f"{path}: expected a mapping at the top level")
    return data


@app.command()
def grasp(
    object: str = typer.Argument(..., help="catalog name (toolkit objects) or a mesh / point-cloud file"),
    seed: int = typer.Option(0, "--seed", help="random seed of the query"),
    config: Optional[Path] = typer.Option(None, "--config", help="YAML with a pipeline: block (as in experiment files)"),
    approach: Optional[str] = typer.Option(None, "--approach", help="approach strategy name" + _LISTED,
                                           autocompletion=_names("approach")),
    slicer: Optional[str] = typer.Option(None, "--slicer", help="slicer strategy name" + _LISTED, autocompletion=_names("slicer")),
    sampler: Optional[str] = typer.Option(None, "--sampler", help="triplet sampler name" + _LISTED,
                                          autocompletion=_names("sampler")),
    metric: Optional[str] = typer.Option(None, "--metric", help="force-closure metric name" + _LISTED,
                                         autocompletion=_names("metric")),
    ik: Optional[str] = typer.Option(None, "--ik", help="IK solver name" + _LISTED, autocompletion=_names("ik")),
    planner: Optional[str] = typer.Option(None, "--planner", help="motion planner name" + _LISTED,
                                          autocompletion=_names("planner")),
    controller: Optional[str] = typer.Option(None, "--controller", help="execution controller name" + _LISTED,
                                             autocompletion=_names("controller")),
    disturbance: Optional[float] = typer.Option(
        None, "--disturbance", help="the disturbance test's push, in object weights (controller.disturbance_fraction; 0: none)"
    ),
    stages: str = typer.Option("execute", "--stages", help="run up to and including: contacts|ik|plan|execute",
                               autocompletion=_completion(_stage_names)),
    points: Optional[int] = typer.Option(None, "--points", help="surface samples for meshes"),
    scale: Optional[float] = typer.Option(None, "--scale", help="multiply file coordinates (0.001 for mm)"),
    mass: Optional[float] = typer.Option(None, "--mass", help="the object's mass in kg (physics; default: the catalog's, or 1 kg)"),
    friction: Optional[float] = typer.Option(
        None, "--friction", help="the object's Coulomb friction (physics, and the force-closure test unless metric.mu is set; "
        "default: the catalog's, or 0.4)",
    ),
    cloud: Optional[str] = typer.Option(None, "--cloud", help="surface (mesh sampling) or scan (synthetic depth camera)",
                                        autocompletion=_completion(_cloud_names)),
    camera: Optional[str] = typer.Option(None, "--camera", help="X,Y,Z: the synthetic scan's camera position in the world "
                                         "(metres; implies --cloud scan)"),
    as_json: bool = typer.Option(False, "--json", help="print the result as JSON (schema toolkit.grasp/1)"),
    out: Optional[Path] = typer.Option(None, "--out", help="directory for pictures of the result, and the result (JSON and "
                                       "its execution's replay) for toolkit view"),
    progress: Optional[bool] = typer.Option(
        None, "--progress/--no-progress", help="a line on stderr as each stage passes (default: when stderr is a terminal)"
    ),
    gui: bool = typer.Option(False, "--gui", help="run the robot stages in PyBullet's own window (needs a display; "
                             "the execution runs at real time; close the window to finish)"),
) -> None:
    """One bimanual grasp query on one object."""
    from .errors import ToolkitError

    if gui and not _has_display():
        why = f"DISPLAY={os.environ['DISPLAY']!r} does not answer" if os.environ.get("DISPLAY") else "DISPLAY is not set"
        _fail(f"--gui: no X display here ({why}); toolkit view shows a query in a browser instead")
    code = 0
    session = None
    with stdout_to_stderr(as_json):
        try:
            from .objects import load_object
            from .pipeline import override, resolve_pipeline, stages_upto, with_params
            from .query import run_query
            from .robot.description import default_description

            raw = {}
            if config is not None:
                data = _load_yaml(config, "config")
                extra = set(data) - {"pipeline"}
                if extra:
                    _fail(f"{config}: unknown key '{sorted(extra)[0]}'; allowed: pipeline")
                raw = data.get("pipeline") or {}
                if not isinstance(raw, dict):
                    _fail(f"{config}: pipeline: expected a mapping")
            raw = dict(raw)
            if points is not None or cloud is not None or camera is not None:
                c = dict(raw.get("cloud") or {})
                if points is not None:
                    c["points"] = points
                if cloud is not None:
                    c["name"] = cloud
                if camera is not None:
                    if cloud not in (None, "scan"):
                        _fail(f"--camera: a viewpoint of a scan, not of --cloud {cloud}")
                    c["name"] = "scan"
                    c["camera_m"] = _xyz(camera, "--camera")
                raw["cloud"] = c
            pipe = resolve_pipeline(raw, where=f"{config}:pipeline" if config else "pipeline")
            for fam, name in (
                ("approach", approach), ("slicer", slicer), ("sampler", sampler),
                ("metric", metric), ("ik", ik), ("planner", planner), ("controller", controller),
            ):
                if name is not None:
                    pipe = override(pipe, fam, name)
            if disturbance is not None:
                pipe = with_params(pipe, "controller", "--disturbance", disturbance_fraction=disturbance)
            st = stages_upto(stages)
            obj = load_object(object, scale=scale, position=default_description().object_position, mass_kg=mass,
                              friction=friction)
            if progress is None:
                progress = sys.stderr.isatty()
            say = (lambda line: typer.echo(line, err=True)) if progress else None
            if gui:
                from .stages.session import Session

                session = Session(gui=True)
            result = run_query(obj, pipe, seed=seed, stages=st, record=out is not None, progress=say, session=session)
            if out is not None:
                _write_pictures(result, obj, seed, out)
        except InputError as e:
            _fail(str(e))
        except ToolkitError as e:  # a valid query the toolkit could not serve
            _fail(str(e))
        if session is not None:
            _wait_for_window(session)
        doc = result.to_json()
        code = 0 if result.success else 1
    if as_json:
        typer.echo(json.dumps(doc, indent=2))
    else:
        _print_summary(doc, result.notes)
    raise typer.Exit(code)


def _xyz(text: str, option: str) -> list[float]:
    """``"x,y,z"`` as three finite floats, else exit 2 naming the option."""
    try:
        v = [float(s) for s in text.split(",")]
    except ValueError:
        v = []
    if len(v) != 3 or not all(np.isfinite(v)):
        _fail(f"{option}: expected X,Y,Z (three numbers in metres, comma separated), got {text!r}")
    return v


def _has_display() -> bool:
    """PyBullet's GUI can open here: on Linux an X display that answers (PyBullet's window is an
    X11 one), always elsewhere."""
    if not sys.platform.startswith("linux"):
        return True
    if not os.environ.get("DISPLAY"):
        return False
    import ctypes
    import ctypes.util

    lib = ctypes.util.find_library("X11")
    if lib is None:
        return False
    x11 = ctypes.CDLL(lib)
    x11.XOpenDisplay.restype = ctypes.c_void_p
    x11.XOpenDisplay.argtypes = [ctypes.c_char_p]
    x11.XCloseDisplay.argtypes = [ctypes.c_void_p]
    d = x11.XOpenDisplay(None)
    if not d:
        return False
    x11.XCloseDisplay(d)
    return True


def _wait_for_window(session) -> None:
    """--gui: keep PyBullet's window (the robot where the query left it) until it is closed."""
    import time

    typer.echo("close the PyBullet window (or press Ctrl-C) to finish", err=True)
    try:
        while session.window_open:
            time.sleep(0.2)
    except KeyboardInterrupt:
        pass
    session.close()


def _write_pictures(result, obj, seed: int, out: Path) -> None:
    """--out: the contacts (Fig. 6), the robot at the grasp (Fig. 7), the execution (GIF), and the
    result with its replay (``toolkit view OUT/<stem>.json``)."""
    from .viewer.scene import REPLAY_SUFFIX, save_replay
    from .viz import execution_captions, plot_contacts, render_grasp, write_gif

    out.mkdir(parents=True, exist_ok=True)
    stem = f"{result.object_name}_seed{seed}"
    doc = result.to_json()
    if not Path(doc["object"]["source"]).is_absolute() and Path(doc["object"]["source"]).exists():
        doc["object"]["source"] = str(Path(doc["object"]["source"]).resolve())  # found from anywhere
    (out / f"{stem}.json").write_text(json.dumps(doc, indent=2))
    written = [out / f"{stem}.json"]
    replay = out / f"{stem}{REPLAY_SUFFIX}"
    if result.replay is not None:
        written.append(save_replay(result.replay, replay))
    else:
        replay.unlink(missing_ok=True)  # an earlier run's would be shown with this result
    written.append(plot_contacts(result, out / f"{stem}_contacts.png"))
    if result.ik is not None and obj.mesh is not None:
        written.append(render_grasp(obj.mesh, np.asarray(result.ik["q"]), out / f"{stem}_robot.png"))
    if result.frames:
        caps = execution_captions(result.frame_times, result.replay.phases) if result.replay is not None else None
        written.append(write_gif(result.frames, out / f"{stem}_execution.gif", captions=caps))
    for f in written:
        typer.echo(f"wrote {f}", err=True)


def _print_summary(doc: dict, notes: dict | None = None) -> None:
    from rich.console import Console
    from rich.table import Table

    con = Console()
    o = doc["object"]
    status = "[green]grasp found[/]" if doc["success"] else f"[red]no grasp[/] (failed at {doc['failed_stage']})"
    con.print(f"[bold]{o['name']}[/] ({o['n_points']} points, seed {doc['seed']}): {status}")
    if notes and "cloud" in notes:
        con.print(f"cloud: {notes['cloud']}")
    g = doc["grasp"]
    if g:
        q = g["quality"]
        con.print(
            f"quality {q['metric']} = {q['value']:.4f} (threshold {q['threshold']}, mu {q['mu']}, "
            f"{q['cone_edges']} cone edges, torque length {q['torque_scale_m']:.3f} m)"
        )
        t = Table("hand", "finger", "point (m)", "normal")
        for c in g["contacts"]:
            t.add_row(c["hand"], c["finger"], " ".join(f"{x:+.3f}" for x in c["point"]), " ".join(f"{x:+.2f}" for x in c["normal"]))
        con.print(t)
    ik = doc.get("ik")
    if ik:
        con.print(f"IK ({ik['solver']}): {'solved' if ik['success'] else 'not solved'}, largest fingertip error "
                  f"{ik['max_error_m'] * 1e3:.1f} mm, {ik['iterations']} iterations")
    h = g.get("holding") if g else None
    if h:
        from .result import axis_name

        con.print(f"holding margin: {h['margin']:.2f} object weights on top of the weight, worst along "
                  f"{axis_name(h['worst_direction'])} "
                  f"({h['torque_limit_nm']:g} N m per finger joint, at least {h['min_normal_n']:g} N per fingertip)")
    for stage in ("holding_bound", "holding", "planning", "execution"):
        if notes and stage in notes:
            con.print(f"{stage}: {notes[stage]}")
    ex = doc.get("execution")
    if ex:
        con.print(f"lifted: {ex['lifted']}, held: {ex['held']} ({ex['controller']}, {doc['object']['mass_kg']:g} kg, mu "
                  f"{doc['object']['friction']:g}; rise {ex['lift_height_m'] * 100:.1f} cm, object moved "
                  f"{ex['object_displacement_m'] * 1e3:.1f} mm in the hands, held {ex['held_s']:.1f} s)")
        d = ex.get("disturbance")
        if d:
            con.print(f"disturbance: {d['directions_held']} of {d['directions']} pushes of {d['fraction_of_weight']:g} "
                      f"weights held, largest slip {d['max_slip_m'] * 1e3:.1f} mm")
    tm = doc["timings_ms"]
    con.print("times (ms): " + ", ".join(f"{k} {v:.1f}" for k, v in tm.items() if v))
    con.print("counts: " + ", ".join(f"{k} {v}" for k, v in doc["counts"].items()))


@app.command()
def objects() -> None:
    """List the object catalog (name, source, size, points)."""
    from rich.table import Table

    from .catalog import load_catalog

    try:
        cat = load_catalog()
    except InputError as e:
        _fail(str(e))
    t = Table("name", "source", "size (m)", "points", "mass (kg)", "mu", "description")
    for name, e in cat.items():
        try:
            m = e.load_mesh()
        except InputError as err:
            _fail(str(err))
        ext = m.bounds[1] - m.bounds[0]
        t.add_row(name, e.source, " x ".join(f"{x:.2f}" for x in ext), "mesh (20000 sampled)", f"{e.mass_kg:g}", f"{e.friction:g}", e.description)
    _console().print(t)


@app.command()
def strategies() -> None:
    """List every registered strategy per family, with its parameters and defaults."""
    from rich.table import Table

    from .strategies import FAMILIES

    con = _console()
    for fam, reg in FAMILIES.items():
        rows = list(reg.describe())
        t = Table("name", "parameters (defaults)", "what it does", title=f"{fam}: {reg.doc}", title_justify="left")
        for name, doc, params in rows:
            t.add_row(name, ", ".join(f"{k}={v!r}" for k, v in params.items()) or "-", doc)
        if not rows:
            t.add_row("(none registered)", "", "")
        con.print(t)


@bench_app.command("cloud")
def bench_cloud(
    sizes: str = typer.Option("10000,20000,50000,100000,300000,1000000", help="cloud sizes, comma separated"),
    repeats: int = typer.Option(7, help="repetitions per size (median reported)"),
    as_json: bool = typer.Option(False, "--json"),
) -> None:
    """Cloud processing (normals + approach + slicing) against cloud size, with peak memory."""
    from .bench import bench_cloud as run

    with stdout_to_stderr(as_json):
        try:
            rows = run([int(s) for s in sizes.split(",")], repeats)
        except ValueError:
            _fail(f"--sizes: expected comma-separated integers, got {sizes!r}")
    _emit(rows, as_json, "cloud processing (ms, median)")


@bench_app.command("search")
def bench_search(
    objects: str = typer.Option("all", help="catalog names, comma separated, or 'all'"),
    seeds: int = typer.Option(30, help="seeds per object"),
    samplers: str = typer.Option("random,opposed,cross_slice", help="samplers to compare"),
    cloud: str = typer.Option("surface", help="surface or scan"),
    as_json: bool = typer.Option(False, "--json"),
) -> None:
    """Contact search on catalog objects: force-closure rate and times per sampler."""
    from .bench import bench_search as run

    with stdout_to_stderr(as_json):
        try:
            rows = run(objects, seeds, samplers.split(","), cloud)
        except InputError as e:
            _fail(str(e))
    _emit(rows, as_json, f"contact search ({cloud} clouds, {seeds} seeds)")


@bench_app.command("metric")
def bench_metric(
    grasps: int = typer.Option(300, help="random force-closure grasps"),
    as_json: bool = typer.Option(False, "--json"),
) -> None:
    """Force-closure gate and Q1 against a plain qhull hull of the same wrenches."""
    from .bench import bench_metric as run

    with stdout_to_stderr(as_json):
        rows = run(grasps)
    _emit(rows, as_json, "force-closure metric")


@bench_app.command("plan")
def bench_plan(
    objects: str = typer.Option("all", help="catalog names, comma separated, or 'all'"),
    seeds: int = typer.Option(2, min=1, help="seeds per object"),
    planner: Optional[str] = typer.Option(None, help="planner strategy (default: the pipeline's)"),
    execute: bool = typer.Option(False, "--execute", help="also execute the planned grasps in physics"),
    per_query: bool = typer.Option(False, "--per-query", help="one row per query (stage failed at, and why) instead of per object"),
    as_json: bool = typer.Option(False, "--json"),
) -> None:
    """Every stage up to the plan (or the execution): IK solved, planned, planning time, lifts."""
    from .bench import bench_plan as run
    from .errors import ToolkitError

    with stdout_to_stderr(as_json):
        try:
            rows = run(objects, seeds, planner, execute, per_query)
        except ToolkitError as e:
            _fail(str(e))
    what = "per query" if per_query else "per object"
    _emit(rows, as_json, f"plan stage, {what} ({seeds} seeds per object{', executed' if execute else ''})")


@bench_app.command("clouds")
def bench_clouds(
    objects: str = typer.Option("all", help="catalog names, comma separated, 'all' or 'none'"),
    generated: int = typer.Option(12, min=0, help="shapes of the generated set (toolkit.generated)"),
    gen_seed: int = typer.Option(3000, "--gen-seed", min=0, help="seed of the generated set"),
    seeds: int = typer.Option(3, min=1, help="queries per object and setup"),
    stages: str = typer.Option("contacts", "--stages", help="run up to and including: contacts|ik|plan|execute"),
    setups: str = typer.Option("all", help="views:completion, comma separated (robot:none, robot:mirror, robot+far, ...)"),
    as_json: bool = typer.Option(False, "--json"),
) -> None:
    """Synthetic scans (single views with and without completion, fused views) and how many of
    their grasps exist on the true mesh (contacts 5 mm, normals 20 deg, the path clear)."""
    from .errors import ToolkitError

    with stdout_to_stderr(as_json):
        try:
            from .bench import bench_clouds as run
            from .pipeline import stages_upto

            stages_upto(stages)
            rows = run(objects, generated, gen_seed, seeds, stages, setups)
        except ToolkitError as e:
            _fail(str(e))
    _emit(rows, as_json, "scans held against the true mesh")


@bench_app.command("view")
def bench_view(
    object: str = typer.Option("rugbyball", "--object", help="catalog name or file the viewer opens"),
    starts: int = typer.Option(3, min=1, help="cold starts of toolkit view"),
    browser: bool = typer.Option(True, "--browser/--no-browser", help="also time the page in headless chromium"),
    as_json: bool = typer.Option(False, "--json"),
) -> None:
    """The viewer: seconds from toolkit view OBJECT to the contacts drawn (and shown in a browser),
    and the server's milliseconds per frame when a path is scrubbed."""
    from .errors import ToolkitError

    with stdout_to_stderr(as_json):
        try:
            from .viewer.bench import bench_view as run

            rows = run(object, starts, browser)
        except ToolkitError as e:
            _fail(str(e))
    _emit(rows, as_json, "toolkit view")


@bench_app.command("e2e")
def bench_e2e(
    objects: str = typer.Option("all", help="catalog names, comma separated, 'all' or 'none'"),
    generated: int = typer.Option(30, min=0, help="shapes of the generated set (toolkit.generated)"),
    gen_seed: int = typer.Option(0, "--gen-seed", min=0, help="seed of the generated set"),
    seeds: int = typer.Option(2, min=1, help="queries per object"),
    stages: str = typer.Option("plan", "--stages", help="run up to and including: contacts|ik|plan|execute"),
    cold: int = typer.Option(2, min=0, help="cold queries (a fresh toolkit grasp process) per set"),
    per: str = typer.Option("set", "--per", help="one row per set, object or query"),
    as_json: bool = typer.Option(False, "--json"),
) -> None:
    """Per query end to end, warm and cold, every failed candidate included, on the catalog and on
    generated objects nobody tuned for: the funnel and each stage's median / p90 / max."""
    from .bench import bench_e2e as run
    from .errors import ToolkitError

    with stdout_to_stderr(as_json):
        try:
            rows = run(objects, generated, gen_seed, seeds, stages, cold, per)
        except ToolkitError as e:
            _fail(str(e))
    _emit(rows, as_json, f"end to end up to {stages}, per {per} ({seeds} seeds per object; generated set seed {gen_seed}; "
          "total: up to planning, ms; cold_startup: a fresh process's wall time less its query's; cold_over_warm: "
          "less the same query's warm time)")


@bench_app.command("ik")
def bench_ik(
    solvers: str = typer.Option("transpose,dls,lm,pybullet,analytic", help="IK solvers, comma separated"),
    targets: int = typer.Option(50, help="reachable one-hand targets (alternating right/left)"),
    seed: int = typer.Option(0),
    catalog: bool = typer.Option(False, "--catalog", help="also the force-closure grasps of the catalog objects"),
    as_json: bool = typer.Option(False, "--json"),
) -> None:
    """IK micro-benchmark: every solver on the same reachable targets (per hand)."""
    from .bench import bench_ik as run
    from .strategies import IK

    names = [s.strip() for s in solvers.split(",") if s.strip()]
    for n in names:
        if n not in IK.names():
            _fail(f"--solvers: unknown IK solver {n!r}; known: {', '.join(IK.names())}")
    with stdout_to_stderr(as_json):
        rows = run(names, targets, seed, catalog)
    _emit(rows, as_json, f"IK per hand ({targets} reachable targets, success = PyBullet FK within 5 mm and no collision; system_*: both hands of a whole-system query)")


@bench_app.command("runner")
def bench_runner(
    experiment: Optional[Path] = typer.Argument(None, help="experiment file (default: experiments/quick.yaml)"),
    executors: str = typer.Option("serial,process", help="executors, comma separated; the first is the reference"),
    trials: Optional[int] = typer.Option(8, "--trials", min=1, help="override the file's trials per object and variant"),
    workers: Optional[int] = typer.Option(None, "--workers", min=1, help="parallel executors' workers (default: the file's, else every core)"),
    address: Optional[str] = typer.Option(None, "--address", help="ray: local | auto | HOST:PORT (default: the file's, else local)"),
    repeats: int = typer.Option(1, "--repeats", min=1, help="runs per executor, taking turns (medians reported)"),
    as_json: bool = typer.Option(False, "--json"),
) -> None:
    """Executors on the same experiment: wall time, runner overhead, speed-up, same rows."""
    from .bench import BENCH_EXPERIMENT
    from .bench import bench_runner as run
    from .errors import ToolkitError

    path = experiment if experiment is not None else BENCH_EXPERIMENT
    names = tuple(s.strip() for s in executors.split(",") if s.strip())
    if not names:
        _fail("--executors: expected at least one executor name")
    with stdout_to_stderr(True):  # PyBullet and workers print at import
        try:
            rows = run(path, names, trials, workers, repeats, address)
        except ToolkitError as e:
            _fail(str(e))
    _emit(
        rows, as_json,
        f"executors on {path.name}, each in a fresh process (e2e: the whole process; wall: the trials, executor "
        f"start-up included; speedup: {names[0]}'s over this one's; overhead: worker time outside trials; own: "
        f"less tail_idle, the workers' wait for the last trials)",
    )


def _emit(rows: list[dict], as_json: bool, title: str) -> None:
    if as_json:
        typer.echo(json.dumps(rows, indent=2))
        return
    from rich.table import Table

    if not rows:
        typer.echo("(no rows)")
        return
    cols = list(dict.fromkeys(k for r in rows for k in r))  # a column only some rows have is blank in the others
    t = Table(*cols, title=title, title_justify="left")
    for r in rows:
        t.add_row(*("" if k not in r else f"{r[k]:.4g}" if isinstance(r[k], float) else str(r[k]) for k in cols))
    _console().print(t)


@app.command("run")
def run_experiment_cmd(
    experiment: Path = typer.Argument(..., help="experiment file (YAML): objects x variants x trials"),
    executor: Optional[str] = typer.Option(None, "--executor", help="override the file's executor: serial|process|ray"),
    workers: Optional[int] = typer.Option(None, "--workers", min=1, help="override the file's executor.workers"),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="progress bar on stderr"),
) -> None:
    """Run an experiment file: trials.csv (resumed if present), summary.csv, plots, report.md."""
    from .errors import ToolkitError

    with stdout_to_stderr(True):  # PyBullet and workers print at import: keep stdout for the result
        try:
            from .runner import run

            outcome = run(experiment, progress=progress, executor=executor, workers=workers)
        except ToolkitError as e:
            _fail(str(e))
        except KeyboardInterrupt:
            typer.echo(
                f"interrupted: the finished trials are in trials.csv; run `toolkit run {experiment}` again to resume",
                err=True,
            )
            raise typer.Exit(130)
    o = outcome
    resumed = f", {o.n_resumed} already in trials.csv" if o.n_resumed else ""
    crashed = f", {o.n_crashed} crashed" if o.n_crashed else ""
    typer.echo(
        f"{o.n_success}/{o.n_trials} trials succeeded{crashed} ({o.n_run} run in {o.wall_s:.1f} s on "
        f"{o.executor} x{o.workers}{resumed}); report: {o.output / 'report.md'}"
    )
    raise typer.Exit(0 if o.all_succeeded else 1)


@app.command("validate")
def validate_experiment_cmd(
    experiment: Path = typer.Argument(..., help="experiment file (YAML) to check without running it"),
) -> None:
    """Check an experiment file without running it (keys, strategies, types, objects)."""
    from .errors import ToolkitError

    with stdout_to_stderr(True):
        try:
            from .experiment import load_experiment

            exp = load_experiment(experiment)
        except ToolkitError as e:
            _fail(str(e))
    typer.echo(exp.summary())


@app.command("view")
def view_cmd(
    target: Optional[str] = typer.Argument(
        None, help="an object (catalog name or file), a result file (toolkit grasp --json or --out) or a results folder "
        "(toolkit run)"),
    host: str = typer.Option("127.0.0.1", "--host", help="address to listen on (0.0.0.0 exposes the viewer to the network)"),
    port: int = typer.Option(8080, "--port", help="port to listen on"),
    scale: Optional[float] = typer.Option(None, "--scale", help="multiply file coordinates (0.001 for mm)"),
) -> None:
    """Local interactive 3-D viewer: run queries, look at contacts, paths and executions, open trials."""
    import signal
    import threading

    from .errors import ToolkitError

    if not 0 < port < 65536:
        _fail(f"--port {port}: expected 1-65535")
    with stdout_to_stderr(True):
        try:
            from .viewer import serve, target_of

            viewer = serve(target_of(target, scale), host=host, port=port, scale=scale,
                           log=lambda line: typer.echo(line, err=True))
        except ToolkitError as e:
            _fail(str(e))
    typer.echo(f"toolkit view: {viewer.url} (Ctrl-C stops it)", err=True)
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    try:
        while not done.wait(0.5):
            pass
    except KeyboardInterrupt:
        pass
    viewer.close()
    raise typer.Exit(0)


def main() -> None:
    code = 0
    try:
        app()
    except KeyboardInterrupt:
        typer.echo("interrupted", err=True)
        code = 130
    except SystemExit as e:  # typer / click end every command this way
        code = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
        if not isinstance(e.code, (int, type(None))):
            typer.echo(str(e.code), err=True)
    _exit(code)


def _exit(code: int) -> None:
    """Exit with ``code``.  Once OMPL's nanobind module is loaded, the interpreter's teardown
    prints dozens of "nanobind: leaked ..." lines (a reference-counting issue of the ompl 2.0.1
    bindings, harmless at exit); with everything flushed and closed, skip that teardown."""
    if "ompl" not in sys.modules:
        sys.exit(code)
    import logging

    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except Exception:
            pass
    os._exit(code)


if __name__ == "__main__":
    main()
