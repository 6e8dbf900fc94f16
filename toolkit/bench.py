"""Benchmarks behind ``toolkit bench``: each returns rows (dicts) of measured figures.

Figures are medians over repetitions in one process; compare ratios within a run,
these machines are shared.
"""

from __future__ import annotations

import os
import resource
import shutil
import time
from pathlib import Path

import numpy as np

from .cloud import Cloud, estimate_normals
from .contacts.types import SearchContext
from .errors import ConfigError, ToolkitError
from .paths import data_dir
from .robot.description import default_description
from .strategies import APPROACH, IK, SLICER
from .tolerances import FK_CHECK_TOL_M


def _ellipsoid_cloud(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """n points on a 0.30 x 0.19 x 0.19 m ellipsoid (rugby-ball size) with their true normals."""
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    ax = np.array([0.15, 0.095, 0.095])
    p = u * ax
    nrm = p / ax**2
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    return p + default_description().object_position, nrm


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def bench_cloud(sizes: list[int], repeats: int = 7) -> list[dict]:
    """Normals (k=12 plane fit, open3d) + approach (closest_to_v) + slicing (planar) per size.

    Peak memory is the process's maximum RSS after that size (it only grows, so sizes
    run in increasing order)."""
    ctx = SearchContext.from_description(default_description())
    approach = APPROACH.build("closest_to_v")
    slicer = SLICER.build("planar")
    rng = np.random.default_rng(0)
    rows = []
    estimate_normals(*_ellipsoid_cloud(1000, rng)[:1])  # import/warm-up outside the figures
    for n in sorted(sizes):
        pts, ref = _ellipsoid_cloud(n, rng)
        tn, ta, ts = [], [], []
        reps = repeats if n <= 200_000 else max(1, repeats // 3)
        for _ in range(reps):
            t0 = time.perf_counter()
            nrm = estimate_normals(pts, 12, reference_normals=ref)
            t1 = time.perf_counter()
            cloud = Cloud(pts, nrm)
            ap = approach.compute(cloud, ctx)
            t2 = time.perf_counter()
            slicer.compute(cloud, ap.axes[0], ap.origin, ctx)
            t3 = time.perf_counter()
            tn.append(t1 - t0), ta.append(t2 - t1), ts.append(t3 - t2)
        med = lambda x: float(np.median(x) * 1e3)  # noqa: E731
        rows.append(
            {
                "points": n,
                "normals_ms": med(tn),
                "approach_ms": med(ta),
                "slicing_ms": med(ts),
                "total_ms": med(np.add(np.add(tn, ta), ts)),
                "us_per_point": med(np.add(np.add(tn, ta), ts)) * 1e3 / n,
                "peak_rss_mb": _peak_rss_mb(),
                "repeats": reps,
            }
        )
    return rows


def bench_search(objects: str, seeds: int, samplers: list[str], cloud: str = "surface") -> list[dict]:
    """Force-closure rate (paper settings: mu 0.4, threshold 0.03) and stage times per object."""
    from .catalog import catalog_names
    from .objects import load_object
    from .pipeline import resolve_pipeline
    from .query import run_query

    names = catalog_names() if objects == "all" else [s.strip() for s in objects.split(",") if s.strip()]
    rows = []
    for sampler in samplers:
        pipe = resolve_pipeline({"sampler": {"name": sampler}, "cloud": {"name": cloud}})
        for name in names:
            obj = load_object(name)
            res = [run_query(obj, pipe, seed=s, stages="contacts") for s in range(seeds)]
            ok = [r for r in res if r.success]
            t = lambda k: float(np.median([getattr(r.timings, k) for r in res]))  # noqa: E731
            search = [r.timings.triplets + r.timings.grasp_search for r in res]
            proc = [r.timings.normals + r.timings.approach + r.timings.slicing for r in res]
            rows.append(
                {
                    "sampler": sampler,
                    "object": name,
                    "points": int(np.median([r.n_points for r in res])),
                    "fc_rate": len(ok) / len(res),
                    "quality_median": float(np.median([r.grasp.quality.value for r in ok])) if ok else 0.0,
                    "processing_ms": float(np.median(proc)),
                    "normals_ms": t("normals"),
                    "triplets_ms": t("triplets"),
                    "pairing_fc_ms": t("grasp_search"),
                    "search_ms": float(np.median(search)),
                    "search_p90_ms": float(np.percentile(search, 90)),
                    "pairs_median": int(np.median([r.counts["pairs_tested"] for r in res])),
                    "failed": ",".join(sorted({r.failed_stage for r in res if not r.success})) or "-",
                }
            )
    return rows


def bench_metric(n_grasps: int = 300, seed: int = 0) -> list[dict]:
    """The exact gate and Q1 against a plain qhull hull (scipy defaults) on random grasps
    of a rugby-ball-sized ellipsoid, for 4, 8 and 16 cone edges.

    The gate is timed twice: over all drawn grasps one after another, and right after the
    two hulls of each force-closure grasp.  The second is the slower (the hulls leave the
    caches cold); the search's gates, between its hulls, sit in between."""
    from scipy.spatial import ConvexHull, QhullError

    from .contacts.metric import hull_epsilon, primitive_wrenches, strict_force_closure

    rng = np.random.default_rng(seed)
    pts, nrm = _ellipsoid_cloud(20000, rng)
    o = pts.mean(axis=0)
    radius = float(np.linalg.norm(pts - o, axis=1).max())
    rows = []
    for edges in (4, 8, 16):
        drawn, fc_set, tg = [], [], []
        while len(fc_set) < n_grasps and len(drawn) < 50 * n_grasps:
            idx = rng.choice(len(pts), 6, replace=False)
            W = primitive_wrenches(pts[idx], nrm[idx], 0.4, edges, o, radius)
            drawn.append(W)
            if strict_force_closure(W):
                fc_set.append(W)
        for W in drawn:  # the gate on its own, one grasp after another (as in a screened block)
            t0 = time.perf_counter()
            strict_force_closure(W)
            tg.append(time.perf_counter() - t0)
        tq, th, tcold, diffs = [], [], [], []
        for W in fc_set:
            t2 = time.perf_counter()
            q = hull_epsilon(W)
            t3 = time.perf_counter()
            try:
                h = ConvexHull(W)
                ref = max(float((-h.equations[:, -1]).min()), 0.0)
            except QhullError:
                ref = 0.0
            t4 = time.perf_counter()
            strict_force_closure(W)  # right after two hulls: cold caches, as between a search's hulls
            tcold.append(time.perf_counter() - t4)
            tq.append(t3 - t2), th.append(t4 - t3), diffs.append(abs(q - ref))
        rows.append(
            {
                "cone_edges": edges,
                "grasps_drawn": len(drawn),
                "force_closure": len(fc_set),
                "gate_us_median": float(np.median(tg) * 1e6),
                "gate_us_p99": float(np.percentile(tg, 99) * 1e6),
                "gate_after_hull_us_median": float(np.median(tcold) * 1e6) if tcold else 0.0,
                "q1_ms_median": float(np.median(tq) * 1e3) if tq else 0.0,
                "plain_qhull_ms_median": float(np.median(th) * 1e3) if th else 0.0,
                "speedup": float(np.median(th) / np.median(tq)) if tq else 0.0,
                "max_abs_diff": float(max(diffs) if diffs else 0.0),
            }
        )
    return rows


def bench_ik(solvers: list[str], n_targets: int = 50, seed: int = 0, catalog: bool = False) -> list[dict]:
    """Every IK solver on the same targets, one hand at a time (the arms share no joint).

    Reachable targets: forward kinematics of random configurations whose palm lies near the
    object's workspace point (the arm by analytic IK of a random palm pose there, fingers at
    random in their middle range), kept only when collision-free in the PyBullet world.
    As in the IK stage, the solver's candidates are taken in turn until one has every fingertip
    within 5 mm by PyBullet's own forward kinematics and is collision-free (``collided``: the
    candidates within 5 mm that collided); ``median_ms`` is the solver's time until then,
    ``check_ms`` that of those checks.  ``system_*``: whole-system queries, a right target and the next (left)
    one solved in turn, both needed (the time is the sum: ``system_median_ms`` the solvers',
    ``system_checked_ms`` with the checks).
    With ``catalog``, also the force-closure grasps found on the catalog objects (a solution
    is not known to exist there)."""
    from .robot.ik import IKWorld, SideProblem
    from .robot.kinematics import load_kinematics
    from .robot.targets import random_side_target
    from .robot.urdf import load_robot_model
    from .robot.world import World

    kin = load_kinematics()
    model = load_robot_model()
    rng = np.random.default_rng(seed)
    centre = default_description().object_position
    with World(model) as world:
        stages = IKWorld.create(world, model, kin)
        perm = stages.perm
        home = stages.to_kin(model.home)

        def free(q):
            return not world.in_collision(q[perm])

        sets = {"reachable": []}
        for k in range(n_targets):
            side = ("right", "left")[k % 2]
            off = np.array([0.17 if side == "right" else -0.17, 0.0, 0.0])
            sets["reachable"].append(random_side_target(kin, side, home, rng, centre + off, valid=free)[0])
        if catalog:
            from .catalog import catalog_names
            from .query import run_query

            sets["catalog_fc"] = []
            for name in catalog_names():
                r = run_query(name, seed=0, stages="contacts")
                if r.grasp is not None:
                    from .robot.kinematics import SideTargets

                    for i, side in enumerate(("right", "left")):
                        sets["catalog_fc"].append(SideTargets(side, r.grasp.points[3 * i : 3 * i + 3], r.grasp.normals[3 * i : 3 * i + 3]))
        rows = []
        for target_set, targets in sets.items():
            for name in solvers:
                solver = IK.build(name)
                good, times, checks, errs, iters, collided = [], [], [], [], [], 0
                for j, tg in enumerate(targets):
                    # as the IK stage does: the solver's candidates in turn until one is within
                    # 5 mm by PyBullet's FK and collision-free; the solver's time and the checks'
                    # time are kept apart
                    pb = SideProblem(kin, tg, home.copy(), solver.config.orientation_weight_m)
                    gen = iter(solver.solve(pb, home[pb.dofs], np.random.default_rng(seed + j), world=stages))
                    t_solve = t_check = 0.0
                    good.append(False)
                    while True:
                        t0 = time.perf_counter()
                        x = next(gen, None)
                        t1 = time.perf_counter()
                        t_solve += t1 - t0
                        if x is None:
                            break
                        q = stages.to_model(pb.full(x))
                        pts = world.contact_points(q)
                        err = max(np.linalg.norm(pts[(tg.side, f)] - tg.points[i]) for i, f in enumerate(("thumb", "index", "middle")))
                        hit = err <= FK_CHECK_TOL_M and world.in_collision(q)
                        t_check += time.perf_counter() - t1
                        collided += hit
                        if err <= FK_CHECK_TOL_M and not hit:
                            good[-1] = True
                            errs.append(err)
                            break
                    times.append(t_solve)
                    checks.append(t_check)
                    iters.append(pb.iterations)
                # whole-system queries: consecutive (right, left) targets, both hands solved in turn
                pairs = [(k, k + 1) for k in range(0, len(targets) - 1, 2) if (targets[k].side, targets[k + 1].side) == ("right", "left")]
                rows.append(
                    {
                        "targets": target_set,
                        "solver": name,
                        "n": len(targets),
                        "success": sum(good) / max(len(targets), 1),
                        "collided": collided,
                        "median_ms": float(np.median(times) * 1e3),
                        "check_ms": float(np.median(checks) * 1e3),
                        "p90_ms": float(np.percentile(times, 90) * 1e3),
                        "mean_error_mm": float(np.mean(errs) * 1e3) if errs else float("nan"),
                        "iterations_median": float(np.median(iters)),
                        "system_n": len(pairs),
                        "system_success": sum(good[a] and good[b] for a, b in pairs) / max(len(pairs), 1),
                        "system_median_ms": float(np.median([times[a] + times[b] for a, b in pairs]) * 1e3) if pairs else float("nan"),
                        # with the PyBullet checks of the candidates (FK and collisions): what a query costs
                        "system_checked_ms": float(np.median([times[a] + checks[a] + times[b] + checks[b] for a, b in pairs]) * 1e3)
                        if pairs else float("nan"),
                    }
                )
    return rows


def bench_plan(objects: str = "all", seeds: int = 2, planner: str | None = None, execute: bool = False,
               per_query: bool = False) -> list[dict]:
    """Every stage up to the plan (or the execution) on catalog objects, as ``toolkit grasp``
    runs it: per object, the queries whose IK was solved, those planned, the plan stage's time
    (pre-grasp, transit, re-check; median and 90th percentile), the path length and, with
    ``execute``, the lifts and the execution's real-time factor (least and median); a last
    row ``all`` over every query, with ``state_check_us``: one dual-arm ``in_collision`` (object,
    support, self) near home with a 0.3 m box in the workspace, median of 5 rounds of 200.
    ``planner``: a planner strategy name instead of the default.  ``per_query``: one row per
    query instead (:func:`_query_row`)."""
    from .catalog import catalog_names
    from .objects import load_object
    from .pipeline import resolve_pipeline
    from .planning.path import path_length
    from .query import run_query
    from .stages import Session

    names = catalog_names() if objects == "all" else [s.strip() for s in objects.split(",") if s.strip()]
    pipe = resolve_pipeline({"planner": {"name": planner}} if planner else {})
    stage = "execute" if execute else "plan"
    runs: dict[str, list] = {}
    with Session() as session:
        for name in names:
            obj = load_object(name)
            runs[name] = [run_query(obj, pipe, seed=s, stages=stage, session=session) for s in range(seeds)]

    def row(label: str, res: list) -> dict:
        solved = [r for r in res if r.ik and r.ik["success"]]
        planned = [r for r in solved if r.plan and r.plan["success"]]
        t = [r.timings.planning for r in solved]
        lengths = [path_length(r.plan["waypoints"]) for r in planned]
        out = {
            "object": label,
            "queries": len(res),
            "ik_solved": len(solved),
            "planned": len(planned),
            "plan_pct_of_ik": 100.0 * len(planned) / len(solved) if solved else float("nan"),
            "planning_ms_median": float(np.median(t)) if t else float("nan"),
            "planning_ms_p90": float(np.percentile(t, 90)) if t else float("nan"),
            "path_rad_median": float(np.median(lengths)) if lengths else float("nan"),
        }
        if execute:
            # holdable: the rated finger torque can carry the weight at the executed grasp at all
            # (holding margin >= 0); a grasp that is not drops whatever the controller does
            executed = [r for r in planned if r.execution]
            held = [r for r in executed if r.holding is not None and r.holding["margin"] >= 0]
            out["holdable"] = len(held)
            out["lifted"] = sum(bool(r.execution["lifted"]) for r in executed)
            out["held"] = sum(bool(r.execution["held"]) for r in executed)
            out["lifted_of_holdable"] = sum(bool(r.execution["lifted"]) for r in held)
            out["disturbance_held"] = sum(bool(r.execution["disturbance"] and r.execution["disturbance"]["directions_held"]
                                               == r.execution["disturbance"]["directions"]) for r in executed)
            # the execution's speed: simulated seconds per wall-clock second (rendering excluded)
            rt = [r.realtime_factor for r in res if r.realtime_factor is not None]
            out["realtime_min"] = float(min(rt)) if rt else float("nan")
            out["realtime_median"] = float(np.median(rt)) if rt else float("nan")
        out["failed"] = ",".join(sorted({r.failed_stage for r in res if not r.success})) or "-"
        return out

    if per_query:
        return [_query_row(name, r, execute) for name, res in runs.items() for r in res]
    rows = [row(name, res) for name, res in runs.items()]
    rows.append(row("all", [r for res in runs.values() for r in res]))
    rows[-1]["state_check_us"] = _state_check_us()
    return rows


def _state_check_us(rounds: int = 5, n: int = 200) -> float:
    """Median over ``rounds`` of the mean time of ``n`` in_collision calls (us) at random
    configurations 0.05 rad around home, a 0.3 m box at the workspace's object position."""
    import trimesh

    from .robot.description import default_description
    from .robot.world import World

    rng = np.random.default_rng(0)
    with World() as w:
        t = np.eye(4)
        t[:3, 3] = default_description().object_position
        w.load_object(trimesh.creation.box((0.3, 0.3, 0.3), transform=t))
        m = w.model
        qs = [np.clip(m.home + rng.normal(0, 0.05, m.n), m.lower, m.upper) for _ in range(n)]
        w.in_collision(qs[0])
        per = []
        for _ in range(rounds):
            t0 = time.perf_counter()
            for q in qs:
                w.in_collision(q)
            per.append((time.perf_counter() - t0) / n * 1e6)
    return float(np.median(per))


def _query_row(name: str, r, execute: bool) -> dict:
    """One query of :func:`bench_plan`: the stage it failed at ("-" when it succeeded), the
    robot stages' outcomes, and why it ended there (the stage's note, with the holding
    screen's when it skipped IK solutions)."""
    from .planning.path import path_length

    planned = bool(r.plan and r.plan["success"])
    out = {
        "object": name,
        "seed": r.seed,
        "failed": r.failed_stage or "-",
        "ik": bool(r.ik and r.ik["success"]),
        "planned": planned,
        "planning_ms": float(r.timings.planning),
        "path_rad": path_length(r.plan["waypoints"]) if planned else float("nan"),
    }
    if execute:
        out["holding_torque_nm"] = float("nan") if r.holding_torque_nm is None else float(r.holding_torque_nm)
        out["holding_margin"] = float("nan") if r.holding is None else float(r.holding["margin"])
        out["lifted"] = bool(r.execution and r.execution["lifted"])
        out["held"] = bool(r.execution and r.execution["held"])
        d = r.execution and r.execution["disturbance"]
        out["directions_held"] = int(d["directions_held"]) if d else 0
        out["realtime"] = float("nan") if r.realtime_factor is None else float(r.realtime_factor)
    why = [r.notes.get(r.failed_stage or "", "")]  # the robot stages' notes are named after them
    if "holding" in r.notes:
        why.append(r.notes["holding"])
    out["reason"] = "; ".join(w for w in why if w) or "-"
    return out


#: the experiment ``toolkit bench runner`` runs by default
BENCH_EXPERIMENT = data_dir("experiments") / "quick.yaml"


def bench_runner(
    experiment: str | Path = BENCH_EXPERIMENT,
    executors: tuple[str, ...] = ("serial", "process"),
    trials: int | None = 8,
    workers: int | None = None,
    repeats: int = 1,
    address: str | None = None,
) -> list[dict]:
    """Each executor on the same experiment, as ``toolkit run`` runs it: a fresh Python process
    and a fresh output folder every time, executors taking turns. Per executor (medians over
    ``repeats``):

    * ``e2e_s``: the whole process (start, imports, validation, trials; no report);
    * ``wall_s``: the trials, from the executor's start-up (pool, Ray instance) to its shutdown,
      and ``trial_s``, the trials' own time (sum of ``t_total_ms``);
    * ``overhead_pct``: worker time not spent in trials (:attr:`toolkit.runner.RunOutcome.overhead_pct`);
      ``own_overhead_pct`` the same less ``tail_idle_s``, the workers' wait for the last trials
      at the end (:attr:`~toolkit.runner.RunOutcome.own_overhead_pct`);
    * ``speedup`` and ``speedup_e2e``: the first executor's (serial by default) ``wall_s`` and
      ``e2e_s`` over this one's;
    * ``same_rows``: every run's trials.csv equals the first executor's, timing columns aside.

    ``trials`` overrides the file's (None: as written); ``workers`` and ``address`` set the
    parallel executors' (None: the file's, else every core; ``address`` only for ray).
    ``load_1min`` is the load average before the runs: above ~0.3 other processes share the cores
    and the figures are not comparable. Raises ConfigError (bad file or executor name) and
    ToolkitError (a run that failed, with its last line of stderr)."""
    import csv
    import tempfile

    import yaml

    from .experiment import read_yaml, build_experiment
    from .runner import EXECUTORS, KEY_COLUMNS, TIMING_COLUMNS

    path = Path(experiment)
    raw = read_yaml(path)
    if not isinstance(raw, dict):
        raise ConfigError(f"{path}: expected a mapping at the top level, got {type(raw).__name__}")
    for name in executors:
        if name not in EXECUTORS:
            raise ConfigError(f"--executors: unknown executor {name!r}; known: {', '.join(EXECUTORS)}")
    if trials is not None:
        raw["trials"] = trials
    file_spec = raw.get("executor") if isinstance(raw.get("executor"), dict) else {}
    # objects as absolute references: the runs' files are in a temporary folder
    raw["objects"] = [_absolute_object(o, path.resolve().parent) for o in raw.get("objects") or []]

    def spec(name: str) -> dict:
        if name == "serial":
            return {"name": "serial"}
        s = {"name": name, "workers": workers or file_spec.get("workers") or os.cpu_count() or 1}
        if name == "ray" and (address or file_spec.get("address")):
            s["address"] = address or file_spec.get("address")
        return s

    def untimed(csv_path: Path) -> dict[tuple, dict]:
        with open(csv_path, newline="") as f:
            return {
                tuple(r[k] for k in KEY_COLUMNS): {k: v for k, v in r.items() if k not in TIMING_COLUMNS}
                for r in csv.DictReader(f)
            }

    load = os.getloadavg()[0]
    runs: dict[str, list[dict]] = {name: [] for name in executors}
    with tempfile.TemporaryDirectory(prefix="toolkit-bench-runner-") as tmp:
        for name in executors:  # every file is checked before anything runs
            doc = {**raw, "executor": spec(name), "output": str(Path(tmp) / name)}
            build_experiment(doc, path, where=str(path))
            (Path(tmp) / f"{name}.yaml").write_text(yaml.safe_dump(doc, sort_keys=False))
        for rep in range(repeats):
            for name in executors:
                out = Path(tmp) / name
                if out.exists():
                    shutil.rmtree(out)
                o = _run_in_fresh_process(Path(tmp) / f"{name}.yaml", Path(tmp) / f"{name}.json")
                o["rows"] = untimed(out / "trials.csv")
                runs[name].append(o)
    med = lambda name, k: float(np.median([o[k] for o in runs[name] if o[k] is not None] or [np.nan]))  # noqa: E731
    ref = executors[0]
    rows = []
    for name in executors:
        first = runs[name][0]
        rows.append(
            {
                "executor": name,
                "workers": first["workers"],
                "trials": first["n_run"],
                "e2e_s": med(name, "e2e_s"),
                "wall_s": med(name, "wall_s"),
                "trial_s": med(name, "trial_s"),
                "overhead_pct": med(name, "overhead_pct"),
                "own_overhead_pct": med(name, "own_overhead_pct"),
                "tail_idle_s": med(name, "tail_idle_s"),
                "speedup": med(ref, "wall_s") / med(name, "wall_s"),
                "speedup_e2e": med(ref, "e2e_s") / med(name, "e2e_s"),
                "same_rows": all(o["rows"] == runs[ref][0]["rows"] for o in runs[name]),
                "succeeded": first["n_success"],
                "repeats": len(runs[name]),
                "load_1min": load,
            }
        )
    return rows


def _absolute_object(item, base: Path):
    """An ``objects:`` entry with a relative file path made absolute (catalog names as they are)."""
    if isinstance(item, str):
        return str(base / item) if (base / item).exists() else item
    if isinstance(item, dict) and isinstance(item.get("path"), str) and (base / item["path"]).exists():
        return {**item, "path": str(base / item["path"])}
    return item


def _run_in_fresh_process(experiment: Path, result: Path) -> dict:
    """``toolkit.runner.run(experiment)`` in a new Python process (as ``toolkit run`` does, report
    aside); its RunOutcome as a dict, with ``e2e_s``, the process's whole life."""
    import json
    import subprocess
    import sys

    t0 = time.perf_counter()
    p = subprocess.run(
        [sys.executable, "-c", _RUN_ONCE, str(experiment), str(result)], capture_output=True, text=True
    )
    e2e = time.perf_counter() - t0
    if p.returncode != 0:
        last = next((ln for ln in reversed(p.stderr.splitlines()) if ln.strip()), f"exit code {p.returncode}")
        raise ToolkitError(f"bench runner: running {experiment.name} failed: {last}")
    return {**json.loads(result.read_text()), "e2e_s": e2e}


# the child of _run_in_fresh_process: argv = experiment file, where to write the outcome (JSON)
_RUN_ONCE = """
import dataclasses, json, sys
from toolkit.runner import run
o = run(sys.argv[1], progress=False, report=False)
d = {f.name: getattr(o, f.name) for f in dataclasses.fields(o) if f.name != "output"}
d["overhead_pct"] = o.overhead_pct
d["own_overhead_pct"] = o.own_overhead_pct
open(sys.argv[2], "w").write(json.dumps(d))
"""


# ------------------------------------------------------------------------------------ end to end
#: the stage columns of ``bench e2e``: (column, the Timings fields it sums)
E2E_STAGES = (
    ("cloud", ("cloud", "normals")), ("approach", ("approach", "slicing")), ("search", ("triplets", "grasp_search")),
    ("ik", ("ik",)), ("planning", ("planning",)),
)
E2E_TAILS = ("search", "ik", "planning")  # the stages whose p90 a summary row reports


def bench_e2e(objects: str = "all", generated: int = 30, gen_seed: int = 0, seeds: int = 2, stage: str = "plan",
              cold: int = 2, per: str = "set") -> list[dict]:
    """Per query end to end, as a user meets it: every stage's wall time with every failed
    candidate, on the catalog and on ``generated`` shapes of :mod:`toolkit.generated` (seed
    ``gen_seed``), ``seeds`` queries each, up to ``stage``.

    Warm: one process, one session, each object's world built before its first query (the
    object's set-up is not a query's). ``total`` is the query's time up to planning (the
    execution, when run, is apart). Cold: for the first ``cold`` objects of each set, seed 0,
    a fresh ``toolkit grasp`` process; ``cold_startup_ms`` is its wall time less the query's
    own (as that process timed it), ``cold_over_warm_ms`` its wall time less the same query's
    warm time: what a fresh process costs a user beyond a warm one, first calls included.
    ``per``: ``set`` (one row per set, and ``all``), ``object`` or ``query``.

    Row figures: the funnel (queries, force closure, IK solved, planned), median / p90 / max of
    ``total`` and of each stage (``E2E_STAGES``), the IK calls per query and the time per IK
    call (the IK stage's time over its calls, queries with at least one)."""
    import json
    import subprocess
    import sys

    from .catalog import catalog_names
    from .generated import generated_set
    from .objects import load_object
    from .pipeline import resolve_pipeline, stages_upto
    from .query import run_query
    from .stages import Session

    st = stages_upto(stage)
    if per not in ("set", "object", "query"):
        raise ConfigError(f"--per: expected set, object or query, got {per!r}")
    names = [] if objects == "none" else catalog_names() if objects == "all" else [s.strip() for s in objects.split(",") if s.strip()]
    sets = [("catalog", n) for n in names] + [("generated", g.name) for g in (generated_set(generated, gen_seed) if generated else [])]
    pipe = resolve_pipeline()
    queries: list[dict] = []
    with Session() as session:
        run_query("rugbyball", pipe, seed=10**6, stages=st, session=session)  # process warm-up, not measured
        for set_name, name in sets:
            obj = load_object(name)
            session.begin(obj)  # the object's world and grids: set-up, not a query
            for seed in range(seeds):
                r = run_query(obj, pipe, seed=seed, stages=st, session=session)
                queries.append(_e2e_row(set_name, name, r))
    startup: dict[str, list[float]] = {}  # set, object and "all" -> cold start-up times, ms
    over: dict[str, list[float]] = {}  # the same -> cold wall time less the warm query's, ms
    warm = {(q["object"], q["seed"]): q["total_ms"] for q in queries}
    for set_name in ("catalog", "generated"):
        for _, name in [s for s in sets if s[0] == set_name][:cold]:
            t0 = time.perf_counter()
            p = subprocess.run([sys.executable, "-m", "toolkit", "grasp", name, "--stages", stage, "--json"],
                               capture_output=True, text=True)
            wall = (time.perf_counter() - t0) * 1e3
            if p.returncode not in (0, 1):
                raise RuntimeError(f"cold query of {name} exited {p.returncode}: {p.stderr.strip()[-500:]}")
            t = json.loads(p.stdout)["timings_ms"]
            ms = wall - t["total"]
            extra = wall - t["execution"] - warm[(name, 0)]
            for label in (set_name, name, "all"):
                startup.setdefault(label, []).append(ms)
                over.setdefault(label, []).append(extra)
    if per == "query":
        return queries
    groups: dict[str, list[dict]] = {}
    for q in queries:
        groups.setdefault(q["set"] if per == "set" else q["object"], []).append(q)
    if per == "set" and len(groups) > 1:
        groups["all"] = queries
    return [_e2e_summary(label, qs, startup.get(label, []), over.get(label, [])) for label, qs in groups.items()]


def _e2e_row(set_name: str, name: str, r) -> dict:
    t = r.timings
    row = {"set": set_name, "object": name, "seed": r.seed, "failed": r.failed_stage or "-",
           "fc": r.grasp is not None, "ik_ok": bool(r.ik and r.ik["success"]), "planned": bool(r.plan and r.plan["success"]),
           "total_ms": float(t.total - t.execution)}
    for col, fields_ in E2E_STAGES:
        row[f"{col}_ms"] = float(sum(getattr(t, f) for f in fields_))
    row["ik_calls"] = int(r.counts.get("ik_calls", 0))
    return row


def _e2e_summary(label: str, qs: list[dict], startup_ms: list[float], over_ms: list[float]) -> dict:
    def stats(key: str) -> tuple[float, float, float]:
        v = np.array([q[key] for q in qs], float)
        if not len(v):
            return (float("nan"),) * 3
        return float(np.median(v)), float(np.percentile(v, 90)), float(v.max())

    out = {"set": label, "queries": len(qs), "fc": sum(q["fc"] for q in qs), "ik": sum(q["ik_ok"] for q in qs),
           "planned": sum(q["planned"] for q in qs)}
    med, p90, mx = stats("total_ms")
    out.update(total_med_ms=med, total_p90_ms=p90, total_max_ms=mx)
    for col, _ in E2E_STAGES:
        med, p90, _ = stats(f"{col}_ms")
        out[f"{col}_med_ms"] = med
        if col in E2E_TAILS:
            out[f"{col}_p90_ms"] = p90
    calls = [q for q in qs if q["ik_calls"]]
    out["ik_calls_med"] = float(np.median([q["ik_calls"] for q in qs])) if qs else float("nan")
    out["ms_per_ik_call_med"] = float(np.median([q["ik_ms"] / q["ik_calls"] for q in calls])) if calls else float("nan")
    out["cold_startup_ms"] = float(np.median(startup_ms)) if startup_ms else float("nan")
    out["cold_over_warm_ms"] = float(np.median(over_ms)) if over_ms else float("nan")
    return out


#: camera offsets from the object's centre of the cloud benchmark's views (world axes; the robot
#: is on the -y side)
CLOUD_VIEWS = {"robot": (0.0, -0.7, 0.6), "above": (0.05, 0.1, 0.9), "far": (0.0, 0.9, 0.5)}
CLOUD_SETUPS = (("robot", "none"), ("robot", "mirror"), ("above", "none"), ("far", "none"),
                ("robot+far", "none"), ("robot+above+far", "none"))


def bench_clouds(objects: str = "all", generated: int = 12, gen_seed: int = 3000, seeds: int = 3,
                 stage: str = "contacts", setups: str = "all") -> list[dict]:
    """Synthetic scans as a depth camera gives them -- single views from the robot's side, from
    above and from the far side, with and without mirror completion, and fused views -- and
    each reported grasp held against the true mesh (:func:`toolkit.verify.verify_grasp`:
    contacts within 5 mm, normals within 20 deg, with stage plan the path clear of the true
    object). Rows per set and setup: queries, grasps, valid grasps, their share, the median time."""
    from .catalog import catalog_names
    from .generated import generated_set
    from .objects import load_object
    from .pipeline import resolve_pipeline, stages_upto
    from .query import run_query
    from .stages import Session
    from .verify import verify_grasp

    st = stages_upto(stage)
    chosen = CLOUD_SETUPS if setups == "all" else tuple(
        (s.split(":")[0], s.split(":")[1] if ":" in s else "none") for s in setups.split(","))
    for view, complete in chosen:
        if any(v not in CLOUD_VIEWS for v in view.split("+")) or complete not in ("none", "mirror"):
            raise ConfigError(f"--setups: {view}:{complete}: expected views from {', '.join(CLOUD_VIEWS)} joined by +, "
                              "and :none or :mirror")
    names = [] if objects == "none" else catalog_names() if objects == "all" else [s.strip() for s in objects.split(",") if s.strip()]
    sets = [("catalog", n) for n in names] + [("generated", g.name) for g in (generated_set(generated, gen_seed) if generated else [])]
    session = Session() if len(st) > 1 else None
    rows = []
    try:
        for view, complete in chosen:
            per_set: dict[str, list] = {}
            for set_name, name in sets:
                obj = load_object(name)
                cams = [(obj.position + np.asarray(CLOUD_VIEWS[v])).tolist() for v in view.split("+")]
                cloud = {"name": "scan", "complete": complete, "min_extent_m": 0.0}
                cloud.update({"views": cams} if len(cams) > 1 else {"camera_m": cams[0]})
                pipe = resolve_pipeline({"cloud": cloud})
                for seed in range(seeds):
                    t = time.perf_counter()
                    try:
                        r = run_query(obj, pipe, seed=seed, stages=st, session=session)
                    except ToolkitError:  # a view that sees too little of the object: no grasp
                        per_set.setdefault(set_name, []).append((False, False, time.perf_counter() - t))
                        continue
                    dt = time.perf_counter() - t
                    ok = bool(r.success)
                    valid = ok and verify_grasp(r.to_json(), obj.mesh).ok
                    per_set.setdefault(set_name, []).append((ok, valid, dt))
            for set_name, qs in per_set.items():
                n_ok = sum(q[0] for q in qs)
                n_valid = sum(q[1] for q in qs)
                rows.append({"set": set_name, "views": view, "complete": complete, "queries": len(qs), "grasps": n_ok,
                             "valid": n_valid, "valid_of_queries_%": round(100.0 * n_valid / len(qs), 1),
                             "valid_of_grasps_%": round(100.0 * n_valid / n_ok, 1) if n_ok else None,
                             "median_s": round(float(np.median([q[2] for q in qs])), 3)})
    finally:
        if session is not None:
            session.close()
    return rows
