"""Tests of toolkit.viz.plot_contacts (PNG of the cloud, slices and contacts, Fig. 6 style)."""

from __future__ import annotations

import dataclasses
import sys

import numpy as np
import pytest
import trimesh
from PIL import Image

from toolkit.query import run_query
from toolkit.viz import plot_contacts

MIN_BYTES = 20_000


@pytest.fixture(scope="module")
def result(tmp_path_factory):
    """A real query on a 0.30 x 0.19 x 0.19 m ellipsoid (20k points), with a grasp."""
    m = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
    m.apply_scale([0.15, 0.095, 0.095])
    path = tmp_path_factory.mktemp("viz") / "ell.obj"
    m.export(path)
    r = run_query(str(path), seed=0, stages="contacts")
    assert r.grasp is not None and r.trace is not None, r.failed_stage
    return r


def _check_png(path, min_bytes=MIN_BYTES):
    assert path.is_file()
    assert path.stat().st_size > min_bytes
    with Image.open(path) as im:
        assert im.format == "PNG"
        w, h = im.size
        im.load()
    assert w >= 1200 and h >= 600 and w > h  # two panels side by side
    return w, h


def test_with_grasp_writes_png_and_creates_parents(result, tmp_path):
    out = tmp_path / "a" / "b" / "grasp.png"
    got = plot_contacts(result, out)
    assert got == out
    _check_png(out)


def test_accepts_str_path_and_title(result, tmp_path):
    got = plot_contacts(result, str(tmp_path / "t.png"), title="ellipsoid, seed 0")
    _check_png(got)


def test_without_grasp(result, tmp_path):
    failed = dataclasses.replace(result, grasp=None, success=False, failed_stage="force_closure")
    out = plot_contacts(failed, tmp_path / "nograsp" / "x.png")
    _check_png(out)


def test_without_trace(result, tmp_path):
    """A query that stopped before slicing has no trace: still a picture (text only)."""
    bare = dataclasses.replace(result, grasp=None, trace=None, success=False, failed_stage="slicing")
    out = plot_contacts(bare, tmp_path / "bare.png")
    _check_png(out, min_bytes=5_000)


def test_drawing_changes_the_pixels(result, tmp_path):
    """The grasp adds markers: the two pictures differ, and both are mostly not blank."""
    a = plot_contacts(result, tmp_path / "a.png")
    b = plot_contacts(dataclasses.replace(result, grasp=None, failed_stage="force_closure"), tmp_path / "b.png")
    A = np.asarray(Image.open(a).convert("RGB"), dtype=np.int16)
    B = np.asarray(Image.open(b).convert("RGB"), dtype=np.int16)
    assert A.shape == B.shape
    assert (np.abs(A - B).sum(axis=2) > 30).mean() > 0.002
    # saturated red and blue pixels: right (warm) and left (cool) slices and contacts
    red = (A[..., 0] > 150) & (A[..., 2] < 90)
    blue = (A[..., 2] > 120) & (A[..., 0] < 90)
    assert red.mean() > 0.005 and blue.mean() > 0.005


def test_small_max_points(result, tmp_path):
    _check_png(plot_contacts(result, tmp_path / "small.png", max_points=300), min_bytes=10_000)
    with pytest.raises(ValueError):
        plot_contacts(result, tmp_path / "bad.png", max_points=0)


def test_no_pyplot_state(result, tmp_path):
    had_pyplot = "matplotlib.pyplot" in sys.modules
    plot_contacts(result, tmp_path / "warm.png")
    if not had_pyplot:
        assert "matplotlib.pyplot" not in sys.modules
    else:
        import matplotlib.pyplot as plt

        assert plt.get_fignums() == []




def test_execution_captions_name_the_phase_and_time():
    from toolkit.viz import execution_captions

    caps = execution_captions([0.1, 0.3, 2.0, 9.0], {"settle": 0.3, "approach": 2.5, "lift": 4.0})
    assert caps == ["settle  t = 0.10 s", "settle  t = 0.30 s", "approach  t = 2.00 s", "lift  t = 9.00 s"]


def test_gif_frames_carry_their_captions(tmp_path):
    from PIL import Image

    from toolkit.errors import InputError
    from toolkit.viz import write_gif

    frames = [np.full((480, 640, 3), 255, np.uint8) for _ in range(3)]
    path = write_gif(frames, tmp_path / "x.gif", captions=["a  t = 0.00 s", "b  t = 0.10 s", "c  t = 0.20 s"])
    im = Image.open(path)
    assert im.size == (640, 480) and im.n_frames == 3
    band = np.asarray(im.convert("RGB"))[:16, :60]
    assert (band < 60).mean() > 0.3 and (band > 200).any()  # dark band with white text
    assert (np.asarray(im.convert("RGB"))[200:] == 255).all()  # the picture itself untouched
    with pytest.raises(InputError, match="2 captions for 3 frames"):
        write_gif(frames, tmp_path / "y.gif", captions=["a", "b"])
