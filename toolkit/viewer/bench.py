"""``toolkit bench view``: how long a user waits for the viewer, and how fast it scrubs.

* startup: ``toolkit view OBJECT`` as a fresh process, timed from its start to the line it
  writes when the contacts are drawn (server side), and in a headless browser opened as soon as
  the URL is printed, to the page showing the query's status;
* scrubbing: the robot moved along a planned path frame by frame, milliseconds per frame spent
  by the server (what bounds the slider's frame rate; the browser's own drawing depends on its
  GPU: Chromium's software renderer here is no guide).
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import threading
import time

import numpy as np

from ..errors import InputError


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def startup(obj: str = "rugbyball", browser=None, timeout_s: float = 120.0) -> dict:
    """One cold start of ``toolkit view obj``: seconds to the URL, to the contacts drawn by the
    server, and (with ``browser``, a running playwright Browser that opens the URL the moment it
    is printed) to the page showing them."""
    port = _free_port()
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-m", "toolkit", "view", obj, "--port", str(port)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    lines: list[tuple[float, str]] = []
    url_seen, drawn = threading.Event(), threading.Event()

    def read():
        for line in proc.stderr:
            lines.append((time.perf_counter() - t0, line.strip()))
            if "toolkit view: http" in line:
                url_seen.set()
            if "up to contacts" in line:
                drawn.set()

    threading.Thread(target=read, daemon=True).start()
    row: dict = {"object": obj}
    try:
        t_end = time.perf_counter() + timeout_s
        while not url_seen.wait(0.2):
            if proc.poll() is not None or time.perf_counter() > t_end:
                raise InputError(f"toolkit view {obj}: no URL ({'exit ' + str(proc.returncode) if proc.returncode is not None else 'timed out'}): "
                                 f"{' '.join(s for _, s in lines[-2:])}")
        row["url_s"] = next(t for t, s in lines if "toolkit view: http" in s)
        page_s = None
        if browser is not None:
            page_s = _page_shows_status(f"http://127.0.0.1:{port}/", browser, t0, timeout_s)
        if not drawn.wait(timeout_s):
            raise InputError(f"toolkit view {obj}: the contacts were not drawn within {timeout_s:.0f} s: {lines[-3:]}")
        row["contacts_drawn_s"] = next(t for t, s in lines if "up to contacts" in s)
        row["page_shows_contacts_s"] = page_s
    finally:
        proc.terminate()
        try:
            proc.wait(20)
        except subprocess.TimeoutExpired:
            proc.kill()
    return row


def _page_shows_status(url: str, browser, t0: float, timeout_s: float) -> float:
    page = browser.new_page(viewport={"width": 1280, "height": 800})
    try:
        page.goto(url, timeout=timeout_s * 1e3)
        page.get_by_text("success (").or_(page.get_by_text("failed at")).first.wait_for(timeout=timeout_s * 1e3)
        return time.perf_counter() - t0
    finally:
        page.close()


def scrub(obj: str = "rugbyball", seed: int = 0, frames: int = 120) -> dict:
    """Milliseconds per path frame on the server: a planned query, then every frame of its path."""
    from ..query import run_query
    from . import serve
    from .app import PATH_FRAMES
    from .scene import result_mesh, scene_of_result

    res = run_query(obj, seed=seed, stages="plan")
    if not res.success:
        raise InputError(f"{obj} seed {seed}: no planned path to scrub ({res.failed_stage} failed)")
    v = serve(scene_of_result(res, result_mesh(res)), port=_free_port())
    try:
        v.robot_ready.wait(120)
        if v.robot is None:
            raise InputError(f"the robot could not be loaded: {v.w_status.content}")
        times = []
        for k in range(frames):
            t = time.perf_counter()
            v.w_path.value = k % PATH_FRAMES
            times.append(time.perf_counter() - t)
    finally:
        v.close()
    ms = np.array(times) * 1e3
    return {"object": obj, "frames": frames, "ms_per_frame_median": float(np.median(ms)),
            "ms_per_frame_p90": float(np.percentile(ms, 90)), "frames_per_s": float(1e3 / np.median(ms))}


def bench_view(obj: str = "rugbyball", starts: int = 3, browser: bool = True) -> list[dict]:
    chromium = None
    if browser:
        chromium = os.environ.get("TOOLKIT_CHROMIUM") or shutil.which("chromium") or shutil.which("chromium-browser")
        if chromium is None:
            raise InputError("--browser: no chromium found (apt-get install chromium, or set TOOLKIT_CHROMIUM)")
    if chromium is None:
        rows = [dict(startup(obj), run=i) for i in range(starts)]
    else:
        try:
            from playwright.sync_api import sync_playwright
        except ImportError:
            raise InputError("--browser: playwright is not installed (pip install playwright, or --no-browser)") from None

        with sync_playwright() as pw:
            b = pw.chromium.launch(executable_path=chromium, args=["--no-sandbox", "--enable-unsafe-swiftshader"])
            try:
                rows = [dict(startup(obj, b), run=i) for i in range(starts)]
            finally:
                b.close()
    rows.append(dict(scrub(obj), run="scrub"))
    return rows
