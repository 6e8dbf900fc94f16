"""``toolkit view`` in a real headless browser: Chromium from the Debian packages (``.ci/run``
installs it), driven by playwright through its ``executable_path`` -- nothing downloads a
browser.  The page loads, shows the object's contacts and the robot, runs a query with the Run
button, scrubs the planned path, and opens a trial of an experiment folder; the server answers
only on the host it was bound to."""

from __future__ import annotations

import io
import os
import shutil
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

pytestmark = [pytest.mark.slow, pytest.mark.ci]

CHROMIUM = os.environ.get("TOOLKIT_CHROMIUM") or shutil.which("chromium") or shutil.which("chromium-browser")
TIMEOUT_MS = 120_000


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def browser():
    if CHROMIUM is None:
        if os.environ.get("CI"):
            pytest.fail("chromium is not installed: .ci/run installs it from the Debian packages")
        pytest.skip("chromium is not installed (apt-get install chromium)")
    playwright = pytest.importorskip("playwright.sync_api")
    with playwright.sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox", "--enable-unsafe-swiftshader"])
        yield b
        b.close()


@pytest.fixture(scope="module")
def viewer():
    from toolkit.viewer import serve, target_of

    v = serve(target_of("rugbyball"), port=_free_port())
    yield v
    v.close()


def _canvas_stats(page) -> tuple[float, float]:
    """(grey-level standard deviation, fraction of pixels not near white) of the 3-D canvas."""
    from PIL import Image

    png = page.locator("canvas").first.screenshot()
    grey = np.asarray(Image.open(io.BytesIO(png)).convert("L"), dtype=float)
    return float(grey.std()), float((grey < 235).mean())


def _wait(cond, timeout_s: float = 120.0) -> None:
    t = time.perf_counter()
    while not cond():
        if time.perf_counter() - t > timeout_s:
            raise AssertionError("timed out")
        time.sleep(0.1)


def test_page_shows_the_contacts_runs_a_query_and_scrubs_the_path(viewer, browser):
    page = browser.new_page(viewport={"width": 1280, "height": 800})
    page.set_default_timeout(TIMEOUT_MS)
    page.goto(viewer.url)
    page.get_by_text("rugbyball, seed 0").first.wait_for()
    page.get_by_text("success (").first.wait_for()  # the contacts stage ran at start
    assert viewer.scene is not None and viewer.scene.contacts is not None and viewer.scene.q is None
    _wait(lambda: viewer.robot_ready.is_set())
    assert viewer.robot is not None, viewer.w_status.content
    time.sleep(1.0)  # the meshes reach the page
    std, drawn = _canvas_stats(page)
    assert std > 10 and drawn > 0.02, (std, drawn)

    # a query up to planning, chosen in the page and started with the Run button
    page.get_by_label("stage").click()
    page.get_by_role("option", name="plan", exact=True).click()
    _wait(lambda: viewer.w_stage.value == "plan", 10)
    done = viewer.queries
    page.get_by_role("button", name="Run").click()
    _wait(lambda: viewer.queries > done)
    assert "success" in viewer.w_status.content, viewer.w_status.content
    page.get_by_role("tab", name="Scene").click()
    page.get_by_text("path rrt_connect: found").wait_for()
    page.get_by_text("IK analytic: solved").wait_for()
    sc = viewer.scene
    assert sc.waypoints is not None and sc.q is not None

    # the path slider, moved in the page, puts the robot at home (its first frame)
    assert np.allclose(viewer.robot_q, sc.q)  # at the grasp
    slider = page.get_by_role("slider").nth(1)  # triplets of level, path, execution
    slider.focus()
    page.keyboard.press("Home")
    _wait(lambda: int(viewer.w_path.value) == 0, 10)
    _wait(lambda: np.allclose(viewer.robot_q, sc.waypoints[0]), 10)  # at home
    # scrubbing moves the robot along the path, frame by frame
    for k in (30, 60, 119):
        viewer.w_path.value = k
        assert np.allclose(viewer.robot_q, viewer._frames[k])
    assert np.allclose(viewer.robot_q, sc.waypoints[-1])
    page.close()


def test_an_experiment_trial_opens_from_its_results_folder(tmp_path, browser):
    from toolkit.viewer import serve, target_of

    exp = tmp_path / "mini.yaml"
    exp.write_text("name: mini\nobjects: [rugbyball]\ntrials: 2\nstages: contacts\nexecutor: {name: serial}\n"
                   f"output: {tmp_path / 'results'}\n")
    r = subprocess.run([sys.executable, "-m", "toolkit", "run", str(exp), "--no-progress"], capture_output=True,
                       text=True, timeout=300, cwd=tmp_path)
    assert r.returncode in (0, 1), r.stderr
    v = serve(target_of(str(tmp_path / "results")), port=_free_port(), robot=False)
    try:
        page = browser.new_page(viewport={"width": 1280, "height": 800})
        page.set_default_timeout(TIMEOUT_MS)
        page.goto(v.url)
        page.get_by_role("tab", name="Experiment").click()
        page.get_by_text("mini").first.wait_for()
        page.get_by_role("cell", name="rugbyball").first.wait_for()  # the trials table
        page.get_by_label("trial", exact=True).click()
        page.get_by_role("option", name="rugbyball / default / trial 1").click()
        _wait(lambda: v.w_trial.value == "rugbyball / default / trial 1", 10)
        page.get_by_role("button", name="Replay trial").click()
        _wait(lambda: v.queries >= 1)
        assert "rugbyball / default / trial 1" in v.w_status.content and "success" in v.w_status.content, v.w_status.content
        import csv

        row = next(r for r in csv.DictReader((tmp_path / "results" / "trials.csv").open()) if r["trial"] == "1")
        assert v.scene.doc["seed"] == int(row["seed"])  # the trial itself, not another
        assert float(row["quality"]) == pytest.approx(v.scene.doc["grasp"]["quality"]["value"])
        page.close()
    finally:
        v.close()


def test_the_server_answers_only_on_the_host_it_was_bound_to(viewer):
    import urllib.request

    with urllib.request.urlopen(viewer.url, timeout=10) as r:
        assert r.status == 200
    with socket.socket() as s:  # another loopback address of this machine: refused
        s.settimeout(5)
        assert s.connect_ex(("127.0.0.2", viewer.port)) != 0
