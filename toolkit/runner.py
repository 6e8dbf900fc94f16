"""Running an experiment: trials on an executor, one CSV row per trial as it ends, resume.

``run_experiment(path) -> Path`` (the output folder) is ``toolkit run`` without the exit code;
:func:`run` returns a :class:`RunOutcome` with the counts the command line needs.

Output folder (``results/<name>/`` unless the file says ``output:``):

* ``trials.csv``: one row per trial, appended (flushed and fsync'ed) as each trial ends, with
  the columns of :data:`COLUMNS`::

      object, variant, trial, seed          which trial (seed: the run_query seed)
      success, failed_stage                 failed_stage: a GraspResult stage, or "crash" when the
                                            trial raised (the message is in ``error``)
      quality, force_closure                the grasp's metric value and verdict (empty: no grasp)
      ik_solver, ik_success, ik_error_m,    the IK record (empty when stage ik was not run or no
      ik_iterations                         candidate reached it); ik_error_m in metres
      path_length, lifted                   planning / execution (empty for stages not run)
      t_<stage>_ms                          every entry of timings_ms (milliseconds)
      slices_right ... ik_calls             every count of the result
      n_points, error                       searched cloud size; exception text of a crashed trial
      cloud, approach, slicer, sampler,     the variant's strategy names
      pairing, metric, ik
      holding_margin, holding_worst         grasp.holding at the IK solution reported: the margin
                                            (object weights) and its direction (+x ... -z)
      held, directions_held,                execution: held the 2 s hold (the trial's success),
      disturbance_held, max_slip_m          pushes held (of 6), all held, the largest slip of a
                                            push (m; empty: no disturbance test)

  Booleans are ``true``/``false``; a missing value is an empty field.
* ``config.resolved.yaml``: the experiment with every variant's full pipeline (all defaults).
* ``summary.csv``, ``*.png``, ``report.md``, ``tables.tex``: written by :mod:`toolkit.report`
  from ``trials.csv`` alone.

Resume: a trial whose (object, variant, trial) is already in ``trials.csv`` is kept and not run
again (crashed trials included: delete their rows to run them again). A row cut short by a kill
is removed when the file is opened again. A variant whose pipeline, or an experiment whose seed
or stages, differ from ``config.resolved.yaml`` is refused (exit 2) rather than mixed.

Executors (:data:`EXECUTORS`): ``serial``; ``process`` (a ``ProcessPoolExecutor`` over a
forkserver context whose server has imported and warmed up the toolkit once, while the parent
validates the file, so every worker is forked warm); ``ray`` (one Ray task per trial, on a private local instance, the cluster
``ray start`` set up, or one named by address; ``pip install -e .[ray]``). With both parallel
executors the parent writes the CSV as rows come back, and workers run one OpenMP/BLAS thread
each. The row of a trial depends only on (object, variant pipeline, seed, stages), never on the
executor (timing columns aside). ``ray`` is imported only by the ray executor.
"""

from __future__ import annotations

import csv
import io
import os
import signal
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager, nullcontext, suppress
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from .errors import ConfigError, ToolkitError
from .experiment import RAY_MISSING, Experiment, ExecutorSpec, ObjectRef, load_experiment, ray_available
from .result import Timings, axis_name

COUNT_KEYS = ("slices_right", "slices_left", "triplets_right", "triplets_left", "pairs_tested", "fc_pairs", "ik_calls")
TIMING_KEYS = tuple(f.name for f in fields(Timings))
TIMING_COLUMNS = tuple(f"t_{k}_ms" for k in TIMING_KEYS)
STRATEGY_COLUMNS = ("cloud", "approach", "slicer", "sampler", "pairing", "metric", "ik")
KEY_COLUMNS = ("object", "variant", "trial")
COLUMNS: tuple[str, ...] = (
    *KEY_COLUMNS, "seed", "success", "failed_stage", "quality", "force_closure",
    "ik_solver", "ik_success", "ik_error_m", "ik_iterations", "path_length", "lifted",
    *TIMING_COLUMNS, *COUNT_KEYS, "n_points", "error", *STRATEGY_COLUMNS,
    "holding_margin", "holding_worst", "held", "directions_held", "disturbance_held", "max_slip_m",
)
CRASH = "crash"  # failed_stage of a trial that raised
MAX_ERROR_CHARS = 500
#: thread pools limited to one thread in worker processes (unless already set by the user)
WORKER_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
#: set (only) in the environment of the process executor's forkserver: importing this module there
#: warms it up for every stage, so that the workers it forks start warm (see the end of the module)
FORKSERVER_WARM_ENV = "TOOLKIT_FORKSERVER_WARM_UP"


# ----------------------------------------------------------------------------- one trial
@dataclass(frozen=True)
class TrialTask:
    """Everything a worker needs for one trial (small and picklable)."""

    obj: ObjectRef
    variant: str
    pipeline: dict[str, Any]  # the variant's full pipeline (Variant.config())
    stages: tuple[str, ...]
    trial: int
    seed: int
    strategies: dict[str, str]  # family -> name, for the CSV

    @property
    def key(self) -> tuple[str, str, str]:
        return (self.obj.label, self.variant, str(self.trial))


class _Worker:
    """What a process that runs trials keeps between them: the pipelines it resolved and the
    robot stages' session, whose world is reused by the trials on the same object (objects:
    ObjectRef.load() keeps its own)."""

    def __init__(self):
        self.pipelines: dict[str, Any] = {}
        self.session = None

    def pipeline(self, variant: str, raw: dict[str, Any]):
        import json

        from .pipeline import resolve_pipeline

        k = json.dumps(raw, sort_keys=True, default=str)
        if k not in self.pipelines:
            self.pipelines[k] = resolve_pipeline(raw, where=f"variant {variant}")
        return self.pipelines[k]

    def robot_session(self):
        if self.session is None:
            from .stages.session import Session

            self.session = Session()
        return self.session


_WORKER = _Worker()  # this process's


def run_trial(task: TrialTask) -> dict[str, str]:
    """Run one trial and return its CSV row (strings); an exception becomes a ``crash`` row."""
    from .query import run_query

    try:
        obj = task.obj.load()  # once per process and object
        pipe = _WORKER.pipeline(task.variant, task.pipeline)
        session = _WORKER.robot_session() if len(task.stages) > 1 and obj.mesh is not None else None
        res = run_query(obj, pipe, seed=task.seed, stages=task.stages, session=session)
    except Exception as exc:  # recorded, and the run goes on
        return crash_row(task, exc)
    return result_row(task, res)


def _base_row(task: TrialTask) -> dict[str, str]:
    row = dict.fromkeys(COLUMNS, "")
    row.update(object=task.obj.label, variant=task.variant, trial=str(task.trial), seed=str(task.seed))
    row.update({c: task.strategies.get(c, "") for c in STRATEGY_COLUMNS})
    return row


def _b(v: bool) -> str:
    return "true" if v else "false"


def _f(v: float) -> str:
    return repr(float(v))


def result_row(task: TrialTask, res) -> dict[str, str]:
    """The CSV row of a GraspResult."""
    row = _base_row(task)
    row["success"] = _b(res.success)
    row["failed_stage"] = res.failed_stage or ""
    if res.grasp is not None:
        row["quality"] = _f(res.grasp.quality.value)
        row["force_closure"] = _b(res.grasp.quality.force_closure)
    if "ik" in res.stages and res.ik is not None:
        row["ik_solver"] = str(res.ik["solver"])
        row["ik_success"] = _b(res.ik["success"])
        row["ik_error_m"] = _f(res.ik["max_error_m"])
        row["ik_iterations"] = str(int(res.ik["iterations"]))
    if "plan" in res.stages and res.plan is not None and res.plan.get("success"):
        wps = res.plan.get("waypoints") or []
        if len(wps) > 1:
            import numpy as np

            row["path_length"] = _f(np.linalg.norm(np.diff(np.asarray(wps, float), axis=0), axis=1).sum())
    if res.holding is not None:
        row["holding_margin"] = _f(res.holding["margin"])
        row["holding_worst"] = axis_name(res.holding["worst_direction"])
    if "execute" in res.stages and res.execution is not None:
        ex = res.execution
        row["lifted"] = _b(ex["lifted"])
        row["held"] = _b(ex["held"])
        d = ex.get("disturbance")
        if d is not None:
            row["directions_held"] = str(int(d["directions_held"]))
            row["disturbance_held"] = _b(d["directions_held"] == d["directions"])
            row["max_slip_m"] = _f(d["max_slip_m"])
    t = res.timings.as_dict()
    for k in TIMING_KEYS:
        row[f"t_{k}_ms"] = f"{float(t.get(k, 0.0)):.3f}"
    for k in COUNT_KEYS:
        row[k] = str(int(res.counts.get(k, 0)))
    row["n_points"] = str(int(res.n_points))
    return row


def crash_row(task: TrialTask, exc: BaseException | str) -> dict[str, str]:
    row = _base_row(task)
    msg = exc if isinstance(exc, str) else f"{type(exc).__name__}: {exc}"
    row.update(success="false", failed_stage=CRASH, error=" ".join(str(msg).split())[:MAX_ERROR_CHARS])
    return row


def _worker_init(stages: tuple[str, ...] = ()) -> None:
    """Each worker: Ctrl-C is the parent's business (it stops the pool); heavy imports once (done
    already in a worker forked from the warm forkserver: then this costs nothing)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    warm_up(stages)


def warm_up(stages: tuple[str, ...] = ()) -> None:
    """Import and build once per process what every trial needs, outside trial timings: open3d
    and the strategies; with a robot stage, also PyBullet, Pinocchio, the robot model and its
    kinematics, which the first trial of each worker would otherwise pay for."""
    from . import strategies  # noqa: F401  (every strategy module)
    from .cloud import open3d

    open3d()
    if len(stages) > 1:
        try:
            from .robot import world  # noqa: F401  (the simulator)
            from .robot.kinematics import load_kinematics
            from .stages import ik, session  # noqa: F401
            from .robot.urdf import load_robot_model
        except ImportError:  # run_query reports it, trial by trial
            return
        load_robot_model()
        load_kinematics()


# ----------------------------------------------------------------------------- executors
class Executor:
    """What :func:`run` needs of an executor.

    ``name``; ``workers``, the trials run in parallel (final once entered); the context-manager
    protocol, entered only when there is something to run (Ray connects there and shuts down on
    exit); ``run(tasks)``, which yields one CSV row per task as each ends, in any order, and stops
    its workers when the consumer stops (Ctrl-C included)."""

    name = ""

    def __init__(self, spec: ExecutorSpec):
        self.spec = spec
        self.workers = spec.workers or 1

    def __enter__(self) -> "Executor":
        return self

    def __exit__(self, *exc) -> None:
        return None

    def run(self, tasks: list[TrialTask]) -> Iterator[dict[str, str]]:
        raise NotImplementedError


class SerialExecutor(Executor):
    """Trials one after the other in this process."""

    name = "serial"

    def __init__(self, spec: ExecutorSpec):
        super().__init__(spec)
        self.workers = 1

    def run(self, tasks: list[TrialTask]) -> Iterator[dict[str, str]]:
        warm_up(tasks[0].stages if tasks else ())
        for t in tasks:
            yield run_trial(t)


class ProcessExecutor(Executor):
    """Trials in worker processes (``concurrent.futures``, forkserver context); rows come back to
    the parent, which writes them. At most ``workers`` trials are in flight, so when a worker dies
    (a crash in native code) the suspects are known: each is run again alone in a fresh worker,
    and the one that kills it again is recorded as a crash; the others carry on in a new pool.

    Start-up: the workers are forked at once from a forkserver that has warmed up already
    (:meth:`start_server`), so their first trial starts without imports; each has one thread per
    OpenMP/BLAS pool. The next trial is handed to a worker before the row of the one it finished
    is written, so workers never wait on the CSV's fsync."""

    name = "process"

    def __init__(self, spec: ExecutorSpec):
        super().__init__(spec)
        self.workers = spec.workers or os.cpu_count() or 1

    @staticmethod
    def start_server():
        """The forkserver context of the workers, its server started if it is not running (it
        lives as long as this process). The server imports this module with one thread per
        OpenMP/BLAS pool (pools in every worker on few cores spin against each other) and warms up
        for every stage (:func:`warm_up`): each worker forked from it starts warm, at
        once. Returns at once: the server warms up while this process goes on (:func:`run` starts
        it before validating the experiment file), and the first worker waits for it."""
        import multiprocessing as mp
        from multiprocessing import forkserver

        ctx = mp.get_context("forkserver")
        ctx.set_forkserver_preload(["toolkit.runner"])
        with _thread_limits(), _env({FORKSERVER_WARM_ENV: "1"}):
            forkserver.ensure_running()  # the server, so every worker, gets this environment
        return ctx

    def _pool(self, workers: int, stages: tuple[str, ...]):
        from concurrent.futures import ProcessPoolExecutor
        from concurrent.futures.process import BrokenProcessPool

        pool = ProcessPoolExecutor(
            max_workers=workers, mp_context=self.start_server(), initializer=_worker_init, initargs=(stages,)
        )
        try:
            # one ping per worker, submitted together: the pool spawns a worker for each task that
            # finds none idle, so all of them start now
            for f in [pool.submit(_ping) for _ in range(workers)]:
                f.result()
        except BrokenProcessPool:
            _kill_pool(pool)
            raise ToolkitError(
                "executor process: the worker processes die on start-up. A script that runs experiments "
                "with this executor needs its code under `if __name__ == \"__main__\":` (workers import "
                "the main module), or use executor: serial"
            ) from None
        return pool

    def run(self, tasks: list[TrialTask]) -> Iterator[dict[str, str]]:
        from collections import deque

        stages = tasks[0].stages if tasks else ()
        queue = deque(tasks)
        while queue:
            pool = self._pool(min(self.workers, len(queue)), stages)
            suspects = yield from self._drain(pool, queue, self.workers)
            for t in suspects:  # alone, so that a trial that kills its worker only takes itself down
                again = yield from self._drain(self._pool(1, stages), deque([t]), 1)
                for t2 in again:
                    yield crash_row(t2, "worker process died (a crash in native code?)")

    def _drain(self, pool, queue, window: int):
        """Run ``queue`` on ``pool`` with ``window`` trials in flight; returns the trials in flight
        when the pool broke (empty when all ran)."""
        from concurrent.futures import FIRST_COMPLETED, wait
        from concurrent.futures.process import BrokenProcessPool

        inflight: dict[Any, TrialTask] = {}

        def fill() -> None:
            while queue and len(inflight) < window:
                t = queue.popleft()
                inflight[pool.submit(run_trial, t)] = t

        try:
            while queue or inflight:
                fill()
                done, _ = wait(inflight, return_when=FIRST_COMPLETED)
                rows, broken = [], []
                for f in done:
                    t = inflight.pop(f)
                    try:
                        rows.append(f.result())
                    except BrokenProcessPool:
                        broken.append(t)
                if broken:
                    _kill_pool(pool)
                    yield from rows
                    return broken + list(inflight.values())
                fill()  # the next trials start while these rows are written
                yield from rows
        except BaseException:  # Ctrl-C or the consumer stopped: stop the workers now
            _kill_pool(pool)
            raise
        pool.shutdown(wait=True)
        return []


def _ping() -> bool:
    return True


def _kill_pool(pool) -> None:
    pool.shutdown(wait=False, cancel_futures=True)
    for p in list((getattr(pool, "_processes", None) or {}).values()):  # no public API before 3.14
        if p.is_alive():
            p.terminate()


def _worker_env() -> dict[str, str]:
    """One thread per OpenMP/BLAS pool, unless the user set them."""
    return {k: os.environ.get(k) or "1" for k in WORKER_THREAD_VARS}


def _thread_limits():
    """``os.environ`` with :func:`_worker_env` while worker processes are started."""
    return _env(_worker_env())


@contextmanager
def _env(values: dict[str, str]):
    """``os.environ`` updated with ``values`` inside the block, restored afterwards."""
    saved = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def ray_cluster_address() -> str | None:
    """The running cluster ``address: auto`` connects to, by Ray's own rule for ``ray.init()``:
    ``RAY_ADDRESS``, else the address ``ray start`` wrote to ``ray_current_cluster`` in Ray's
    temporary folder (``$RAY_TMPDIR``, else ``$TMPDIR``, else ``/tmp``, then ``ray/``); None when
    there is none. Read without importing ray, which must know first whether it runs alone."""
    env = os.environ.get("RAY_ADDRESS", "").strip()
    if env:
        return env
    tmp = os.environ.get("RAY_TMPDIR") or (os.environ.get("TMPDIR") if sys.platform.startswith("linux") else None)
    try:
        text = (Path(tmp or "/tmp") / "ray" / "ray_current_cluster").read_text().strip()
    except OSError:
        return None
    return text or None


class RayExecutor(Executor):
    """One Ray task per trial, at most ``workers`` in flight; the rows come back to the driver
    (this process), which appends them to ``trials.csv`` as they arrive, as for ``process``.

    ``executor.address``:

    * omitted or ``local``: a private local instance for this run, with ``workers`` CPUs (default:
      every core), on the loopback interface; shut down when the run ends;
    * ``auto``: the cluster this machine is set up for (``RAY_ADDRESS``, else the one ``ray start``
      started; :func:`ray_cluster_address`), and when there is none, a private local instance as
      for ``local``;
    * ``HOST:PORT`` or ``ray://HOST:PORT``: that cluster, which must be running (exit 2 otherwise).
      Its nodes need the toolkit installed, and object files at the same paths.

    On a cluster, ``workers`` defaults to its CPUs. If this process already called ``ray.init``,
    that connection is used and left open. A task whose worker process dies is run once more
    (Ray's retry), then recorded as a crash. Workers have one thread per OpenMP/BLAS pool."""

    name = "ray"

    def __init__(self, spec: ExecutorSpec):
        if not ray_available():
            raise ConfigError(RAY_MISSING)
        super().__init__(spec)
        self.workers = spec.workers or 0  # 0: known once connected
        self._owner = False  # this executor called ray.init, and so ray.shutdown

    def __enter__(self) -> "RayExecutor":
        cluster = _ray_cluster_for(self.spec.address or "local")
        if cluster is not None and (why := _unanswered(cluster)):
            raise ConfigError(
                f"executor ray: no Ray cluster answers at {cluster} ({why}); start it (`ray start --head`) "
                "or use address: local"
            )
        # A private instance: Ray's single-machine mode, every process on 127.0.0.1 (read by ray
        # when imported: a process that imported it before keeps its choice), and the worker
        # environment for the processes ray.init starts, so for the workers the raylet starts.
        env = {**_worker_env(), "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0"} if cluster is None else {}
        with _env(env):
            import ray

            if not ray.is_initialized():
                kw: dict[str, Any] = dict(include_dashboard=False, log_to_driver=False, configure_logging=False)
                if cluster is None:
                    self.workers = self.workers or os.cpu_count() or 1
                    try:
                        ray.init(address="local", num_cpus=self.workers, **kw)
                    except Exception as e:  # noqa: BLE001 - Ray raises many kinds when it cannot start
                        msg = " ".join(str(e).split())[:300]
                        raise ToolkitError(f"executor ray: could not start a local Ray instance ({type(e).__name__}: {msg})") from None
                else:  # the cluster's workers get the thread limits through the job's runtime env
                    try:
                        ray.init(address=cluster, runtime_env={"env_vars": _worker_env()}, **kw)
                    except (ConnectionError, ValueError, RuntimeError, TimeoutError) as e:
                        msg = " ".join(str(e).split())[:300]
                        raise ConfigError(
                            f"executor ray: cannot connect to the Ray cluster at {cluster!r} ({type(e).__name__}: "
                            f"{msg}); start it (`ray start --head`) or use address: local"
                        ) from None
                self._owner = True
        if not self.workers:
            self.workers = max(1, int(ray.cluster_resources().get("CPU", 1)))
        return self

    def __exit__(self, *exc) -> None:
        if self._owner:
            import ray

            ray.shutdown()  # a local instance stops with it; a cluster is only disconnected from
            self._owner = False

    def run(self, tasks: list[TrialTask]) -> Iterator[dict[str, str]]:
        from collections import deque

        import ray

        remote = ray.remote(num_cpus=1, max_retries=1)(_ray_trial)
        queue = deque(tasks)
        inflight: dict[Any, TrialTask] = {}

        def fill() -> None:
            while queue and len(inflight) < self.workers:
                t = queue.popleft()
                inflight[remote.remote(t)] = t

        try:
            while queue or inflight:
                fill()
                done, _ = ray.wait(list(inflight), num_returns=1)
                rows = []
                for ref in done:
                    t = inflight.pop(ref)
                    try:
                        rows.append(ray.get(ref))
                    except ray.exceptions.RayError as e:  # the worker died twice, or the task was lost
                        rows.append(crash_row(t, f"ray: {type(e).__name__}: {e}"))
                fill()  # the next trials start while these rows are written
                yield from rows
        except BaseException:  # Ctrl-C or the consumer stopped: stop the trials in flight
            for ref in inflight:
                with suppress(Exception):
                    ray.cancel(ref, force=True)
            raise


def _ray_cluster_for(address: str) -> str | None:
    """The cluster ``executor.address`` means, None for a private local instance: ``local`` ->
    None; ``auto`` -> :func:`ray_cluster_address`, or None when there is none (``RAY_ADDRESS=local``,
    or only the address file of a cluster stopped since); anything else -> itself."""
    if address != "auto":
        return None if address == "local" else address
    found = ray_cluster_address()
    if found is None or found == "local":
        return None
    if not os.environ.get("RAY_ADDRESS", "").strip() and _unanswered(found):
        return None  # `ray start`'s file outlived its cluster
    return found


def _unanswered(address: str, timeout_s: float = 5.0) -> str | None:
    """Why nothing answers at ``HOST:PORT`` (None: something listens there), checked at once where
    ``ray.init`` would retry for minutes. ``ray://`` addresses (Ray Client) have their own time-out."""
    import socket

    if "://" in address:
        return None
    host, _, port = address.rpartition(":")
    if not host or not port.isdigit():
        return "expected HOST:PORT or ray://HOST:PORT"
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s).close()
    except OSError as e:
        return e.strerror or str(e) or type(e).__name__
    return None


_WARM = False  # this process has run warm_up (Ray workers: on their first trial)


def _ray_trial(task: TrialTask) -> dict[str, str]:
    global _WARM
    if not _WARM:
        warm_up(task.stages)
        _WARM = True
    return run_trial(task)


EXECUTORS: dict[str, type[Executor]] = {e.name: e for e in (SerialExecutor, ProcessExecutor, RayExecutor)}


# ----------------------------------------------------------------------------- trials.csv
def format_row(row: dict[str, str]) -> str:
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow([row.get(c, "") for c in COLUMNS])
    return buf.getvalue()


class TrialsCSV:
    """``trials.csv``, append-only; opening it drops a last row cut short and reads what is done."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self.rows: dict[tuple[str, str, str], dict[str, str]] = {}
        self._f = None

    def open(self) -> "TrialsCSV":
        if self.path.exists() and self.path.stat().st_size > 0:
            data = self.path.read_bytes()
            if not data.endswith(b"\n"):  # killed mid-write: drop the partial row
                cut = data.rfind(b"\n") + 1
                with open(self.path, "r+b") as f:
                    f.truncate(cut)
                data = data[:cut]
            reader = csv.DictReader(io.StringIO(data.decode()))
            if reader.fieldnames is not None and tuple(reader.fieldnames) != COLUMNS:
                raise ConfigError(
                    f"{self.path}: its columns are not those of this version of the toolkit; "
                    "move it away or choose another output: folder"
                )
            for r in reader:
                self.rows.setdefault((r["object"], r["variant"], r["trial"]), r)
        new = not self.path.exists() or self.path.stat().st_size == 0
        self._f = open(self.path, "a", newline="")
        if new:
            self._write(",".join(COLUMNS) + "\n")
        return self

    def _write(self, text: str) -> None:
        self._f.write(text)  # one write per row: a row is in the file whole or not at all
        self._f.flush()
        os.fsync(self._f.fileno())

    def append(self, row: dict[str, str]) -> None:
        self._write(format_row(row))
        self.rows.setdefault((row["object"], row["variant"], row["trial"]), row)

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None

    def __enter__(self) -> "TrialsCSV":
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()


# ----------------------------------------------------------------------------- the run
@dataclass(frozen=True)
class RunOutcome:
    output: Path
    n_trials: int  # in the experiment
    n_run: int  # run this time
    n_resumed: int  # found in trials.csv
    n_success: int  # of the experiment's trials
    n_crashed: int
    wall_s: float  # running the trials: executor start-up (pool, Ray instance) to its shutdown
    trial_s: float  # sum of t_total_ms of the trials run this time, in seconds
    executor: str
    workers: int
    #: worker-seconds spent waiting at the end of the run, when no trial was left to start (the
    #: last rows' arrival times: one worker per row after the queue ran dry)
    tail_idle_s: float = 0.0

    @property
    def all_succeeded(self) -> bool:
        return self.n_success == self.n_trials

    @property
    def overhead_pct(self) -> float | None:
        """Worker time not spent inside run_query, as % of trial time: ``workers x wall_s`` against
        ``trial_s``. It counts the runner's own work (start-up, loading objects, writing rows) and,
        with several workers, the time a worker waits for the others at the end; None when no
        trial ran."""
        if self.trial_s <= 0 or self.n_run == 0:
            return None
        return 100.0 * (self.workers * self.wall_s - self.trial_s) / self.trial_s

    @property
    def own_overhead_pct(self) -> float | None:
        """:attr:`overhead_pct` without the workers' wait at the end (:attr:`tail_idle_s`): what
        the runner itself costs (start-up, objects, rows), not how the last trials fell."""
        if self.trial_s <= 0 or self.n_run == 0:
            return None
        return 100.0 * (self.workers * self.wall_s - self.tail_idle_s - self.trial_s) / self.trial_s


def tasks_for(exp: Experiment) -> list[TrialTask]:
    """Every trial of the experiment, trial-major (an interrupted run covers every object and
    variant a little rather than the first ones fully)."""
    per_variant = [(v.name, v.config(), v.strategy_names()) for v in exp.variants]
    out = []
    for t in range(exp.trials):
        for o in exp.objects:
            seed = exp.trial_seed(o, t)
            for name, cfg, names in per_variant:
                out.append(TrialTask(o, name, cfg, exp.stages, t, seed, names))
    return out


def run_experiment(path: str | os.PathLike, **kw) -> Path:
    """Run an experiment file (resuming), write its report; returns the output folder."""
    return run(path, **kw).output


def run(
    exp: Experiment | str | os.PathLike,
    progress: bool = True,
    executor: str | None = None,
    workers: int | None = None,
    report: bool = True,
) -> RunOutcome:
    """Run what is not yet in ``trials.csv``; ``executor``/``workers`` override the file's."""
    import yaml

    if not isinstance(exp, Experiment):
        if (executor or _executor_name(exp)) == "process":
            ProcessExecutor.start_server()  # it warms up while the file is validated
        exp = load_experiment(exp)
    spec = exp.executor
    if executor is not None and executor not in EXECUTORS:
        raise ConfigError(f"--executor: unknown executor {executor!r}; known: {', '.join(EXECUTORS)}")
    if workers is not None and workers < 1:
        raise ConfigError(f"--workers: expected a positive number, got {workers}")
    if executor is not None or workers is not None:
        spec = spec.model_copy(update={k: v for k, v in (("name", executor), ("workers", workers)) if v is not None})
    ex: Executor = EXECUTORS[spec.name](spec)

    out = exp.output
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ConfigError(f"{exp.path.name}:output: cannot create {out} ({e.strerror})") from None
    resolved = exp.resolved()
    _check_resume(exp, out / "config.resolved.yaml", resolved)
    tmp = out / "config.resolved.yaml.tmp"
    tmp.write_text(yaml.safe_dump(resolved, sort_keys=False))
    os.replace(tmp, out / "config.resolved.yaml")

    tasks_all = tasks_for(exp)
    with TrialsCSV(out / "trials.csv") as table:
        todo = [t for t in tasks_all if t.key not in table.rows]
        n_resumed = len(tasks_all) - len(todo)
        keys = {t.key for t in tasks_all}
        t0 = time.perf_counter()
        trial_s = 0.0
        arrivals: list[float] = []
        bar = _Progress(len(tasks_all), exp, ex, enabled=progress)
        with ex if todo else nullcontext():  # a Ray instance only when there is something to run
            bar.start(sum(1 for k in keys if k in table.rows), sum(1 for k in keys if table.rows.get(k, {}).get("success") == "true"))
            try:
                for row in ex.run(todo) if todo else ():
                    arrivals.append(time.perf_counter())
                    table.append(row)
                    trial_s += float(row["t_total_ms"] or 0.0) / 1e3
                    bar.advance(row["success"] == "true")
            finally:
                bar.stop()
        wall = time.perf_counter() - t0
        rows = [table.rows[k] for k in keys if k in table.rows]
        # at the end, a worker whose row came in while no trial was left waits for the last one
        idle = [arrivals[-1] - a for a in arrivals[-ex.workers:-1]] if len(arrivals) >= ex.workers > 1 else []
    if report:
        from .report import write_report

        write_report(out, [o.label for o in exp.objects], [v.name for v in exp.variants])
    return RunOutcome(
        out, len(tasks_all), len(todo), n_resumed,
        sum(r["success"] == "true" for r in rows), sum(r["failed_stage"] == CRASH for r in rows),
        wall, trial_s, ex.name, ex.workers, float(sum(idle)),
    )


def _executor_name(path: str | os.PathLike) -> str | None:
    """The executor an experiment file asks for, read without validating it (None: unreadable;
    validation then says why)."""
    import yaml

    try:
        raw = yaml.safe_load(Path(path).read_text())
    except (OSError, UnicodeDecodeError, yaml.YAMLError):
        return None
    ex = raw.get("executor") if isinstance(raw, dict) else None
    return ex if isinstance(ex, str) else ex.get("name") if isinstance(ex, dict) else None


def _check_resume(exp: Experiment, path: Path, resolved: dict[str, Any]) -> None:
    """Refuse to mix trials of two configurations under one variant name."""
    import yaml

    if not path.exists() or not (path.parent / "trials.csv").exists():
        return
    try:
        old = yaml.safe_load(path.read_text()) or {}
    except (yaml.YAMLError, OSError):
        return
    hint = "use another output: folder, or delete it to start again"
    for key in ("seed", "stages"):
        if key in old and old[key] != resolved[key]:
            raise ConfigError(
                f"{exp.path.name}:{key}: {resolved[key]!r} differs from {old[key]!r} of the trials already in "
                f"{path.parent}; {hint}"
            )
    before = {v["name"]: v["pipeline"] for v in old.get("variants", []) if isinstance(v, dict) and "name" in v}
    for v in resolved["variants"]:
        if v["name"] in before and before[v["name"]] != v["pipeline"]:
            diff = _first_difference(before[v["name"]], v["pipeline"])
            raise ConfigError(
                f"{exp.path.name}: variant {v['name']!r} changed since its trials in {path.parent} were run "
                f"({diff}); rename the variant, or {hint}"
            )


def _first_difference(a: Any, b: Any, where: str = "") -> str:
    if isinstance(a, dict) and isinstance(b, dict):
        for k in list(a) + [k for k in b if k not in a]:
            if a.get(k) != b.get(k):
                return _first_difference(a.get(k), b.get(k), f"{where}.{k}" if where else str(k))
    return f"{where}: {a!r} -> {b!r}"


class _Progress:
    """A rich progress bar on stderr: done/total, live success rate, elapsed and ETA."""

    def __init__(self, total: int, exp: Experiment, ex, enabled: bool = True):
        self.total, self.enabled = total, enabled
        self.exp, self.ex = exp, ex
        self.p = None

    def start(self, done: int, ok: int) -> None:
        self.done, self.ok = done, ok
        if not self.enabled:
            return
        from rich.console import Console
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

        self.p = Progress(
            TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
            TextColumn("success {task.fields[rate]}"), TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(),
            console=Console(stderr=True), transient=False,
        )
        self.p.start()
        desc = f"{self.exp.name} ({self.ex.name} x{self.ex.workers})"
        self.task = self.p.add_task(desc, total=self.total, completed=done, rate=self._rate())

    def _rate(self) -> str:
        return f"{self.ok}/{self.done} ({100.0 * self.ok / self.done:.0f}%)" if self.done else "-"

    def advance(self, ok: bool) -> None:
        self.done += 1
        self.ok += bool(ok)
        if self.p is not None:
            self.p.update(self.task, advance=1, rate=self._rate())

    def stop(self) -> None:
        if self.p is not None:
            self.p.stop()


if os.environ.pop(FORKSERVER_WARM_ENV, None) == "1":  # this is the process executor's forkserver
    try:
        warm_up(("contacts", "ik"))
    except Exception:  # noqa: BLE001 - each worker warms up again and its trials report what fails
        pass
