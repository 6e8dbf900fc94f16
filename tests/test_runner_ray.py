"""The ray executor (``pip install -e .[ray]``) on a local Ray instance, as a user runs it.

``executor: {name: ray, address: auto, workers: 2}`` on a machine with no Ray cluster starts a
private local instance, gives the same trials.csv as a serial run (timing columns aside) and
leaves no Ray process behind. Starting Ray takes several seconds, so the whole file starts it
once: one module fixture runs both experiments, the tests check what they left.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

import pytest

pytest.importorskip("ray")

from test_experiment import GOLDEN, read_rows, untimed, write  # noqa: E402

MARKER = "TOOLKIT_RAY_TEST_RUN"  # in the environment of the run, so of every process Ray starts


def _processes_with(marker: str, value: str) -> list[int]:
    """Live processes whose environment holds ``marker=value``."""
    needle = f"{marker}={value}".encode()
    found = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit() or int(d.name) == os.getpid():
            continue
        try:
            env = (d / "environ").read_bytes()
        except OSError:  # gone, or not ours to read
            continue
        if needle in env.split(b"\0"):
            found.append(int(d.name))
    return found


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The same small experiment run serial, then on Ray (address: auto, no cluster running)."""
    d = tmp_path_factory.mktemp("ray")
    doc = {**GOLDEN, "name": "rayrun", "objects": ["rugbyball", "football"]}
    write(d / "serial.yaml", {**doc, "output": "serial"})
    write(d / "ray.yaml", {**doc, "output": "ray", "executor": {"name": "ray", "address": "auto", "workers": 2}})
    # Ray's temporary folder of its own: no cluster a developer started is found by `auto`, and
    # the session's logs go with it (short, for Ray's unix socket paths)
    ray_tmp = tempfile.mkdtemp(prefix="tk-ray-", dir="/tmp")
    tag = uuid.uuid4().hex
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    env.update(RAY_TMPDIR=ray_tmp, **{MARKER: tag})
    out = {}
    try:
        for name in ("serial", "ray"):
            t0 = time.perf_counter()
            p = subprocess.run(
                [sys.executable, "-m", "toolkit", "run", f"{name}.yaml", "--no-progress"],
                cwd=d, capture_output=True, text=True, timeout=300, env=env,
            )
            out[name] = (p, time.perf_counter() - t0)
        deadline = time.time() + 20
        while _processes_with(MARKER, tag) and time.time() < deadline:  # ray.shutdown ends them
            time.sleep(0.2)
        left = _processes_with(MARKER, tag)
    finally:
        shutil.rmtree(ray_tmp, ignore_errors=True)
    return d, out, left


def test_ray_gives_the_same_rows_as_serial(runs):
    d, out, _ = runs
    for name in ("serial", "ray"):
        p, _ = out[name]
        assert p.returncode == 0, (name, p.stdout, p.stderr)
        assert "Traceback" not in p.stderr, p.stderr
    a, b = read_rows(d / "serial" / "trials.csv"), read_rows(d / "ray" / "trials.csv")
    assert len(a) == len(b) == 8
    assert untimed(a) == untimed(b)
    assert all(float(r["t_total_ms"]) > 0 for r in b)


def test_ray_auto_starts_a_local_instance_with_the_workers_asked_for(runs):
    _, out, _ = runs
    p, _ = out["ray"]
    assert "8/8 trials succeeded (8 run in" in p.stdout and "on ray x2" in p.stdout, p.stdout


def test_ray_leaves_no_process_behind(runs):
    *_, left = runs
    assert left == [], f"Ray processes still running after the run: {left}"
