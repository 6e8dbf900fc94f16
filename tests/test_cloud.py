"""Cloud processing: normals by plane fitting, oriented outward; mirror completion of a view."""

from __future__ import annotations

import numpy as np
import pytest

from toolkit.cloud import check_points, estimate_normals, mirror_complete
from toolkit.errors import CloudError


def _sphere(n: int, r: float = 0.15, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    u = np.random.default_rng(seed).normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    return u * r, u


@pytest.mark.parametrize("orient", ["reference", "viewpoint", "centroid"])
def test_plane_fit_normals_are_outward(orient):
    p, true_n = _sphere(5000)
    if orient == "viewpoint":  # a view: only the camera-facing half
        cam = np.array([0.0, -1.0, 0.3])
        keep = (p @ (cam / np.linalg.norm(cam))) > 0.02
        p, true_n = p[keep], true_n[keep]
        n = estimate_normals(p, 12, viewpoint=cam)
    elif orient == "reference":
        n = estimate_normals(p, 12, reference_normals=true_n)
    else:
        n = estimate_normals(p, 12)
    assert np.allclose(np.linalg.norm(n, axis=1), 1.0)
    cos = (n * true_n).sum(axis=1)
    assert np.median(cos) > 0.99 and (cos > 0.5).mean() > 0.99


def test_mirror_completion_restores_the_hidden_half():
    p, true_n = _sphere(6000, seed=1)
    cam = np.array([0.0, -1.0, 0.6])
    visible = (p @ ((cam - 0) / np.linalg.norm(cam))) > 0.0
    pv, nv = p[visible], true_n[visible]
    pc, nc = mirror_complete(pv, nv, cam)
    assert len(pc) > 1.6 * len(pv)
    err = np.abs(np.linalg.norm(pc, axis=1) - 0.15)  # the mirror image is (nearly) on the sphere
    assert np.percentile(err, 90) < 0.015 and err.max() < 0.03  # measured 12.5 and 15 mm
    far = pc[:, 1] > 0.05  # the side away from the camera exists now
    assert far.sum() > 0.2 * len(pv) and pv[:, 1].max() < 0.15
    mirrored = np.arange(len(pc)) >= len(pv)
    cos = (nc[mirrored] * pc[mirrored] / np.linalg.norm(pc[mirrored], axis=1, keepdims=True)).sum(axis=1)
    assert np.median(cos) > 0.95  # mirrored normals still point out


def test_mirror_completion_looking_straight_down_changes_nothing():
    p, n = _sphere(500)
    q, m = mirror_complete(p, n, np.array([0.0, 0.0, 2.0]) + p.mean(axis=0))
    assert q is p and m is n


@pytest.mark.parametrize(
    "pts, needle",
    [
        (np.zeros((0, 3)), "empty"),
        (np.full((100, 3), np.inf), "NaN or infinite"),
        (np.zeros((10, 3)), "at least"),
    ],
)
def test_check_points_rejects(pts, needle):
    with pytest.raises(CloudError, match=needle):
        check_points(pts, "x.npy")


def test_mesh_samples_can_take_their_face_normals_without_open3d(tmp_path):
    """cloud normals 'face': every sample of a box carries its face's normal exactly (one of the
    six axis directions), and open3d is not imported; the default 'fit' is the plane fit."""
    import subprocess
    import sys

    import trimesh

    path = tmp_path / "box.obj"
    trimesh.creation.box((0.4, 0.3, 0.25)).export(path)
    code = (
        "import sys, numpy as np\n"
        "from toolkit.objects import CloudConfig, load_object, make_cloud\n"
        f"obj = load_object({str(path)!r})\n"
        "pts, n, _ = make_cloud(obj, CloudConfig(points=3000, normals='face'), np.random.default_rng(0))\n"
        "axes = np.vstack([np.eye(3), -np.eye(3)])\n"
        "assert np.allclose(np.abs(n @ axes.T).max(axis=1), 1.0, atol=1e-12), 'a normal off its face'\n"
        "assert 'open3d' not in sys.modules, 'open3d was imported'\n"
        "pts, n, _ = make_cloud(obj, CloudConfig(points=3000), np.random.default_rng(0))\n"
        "off = np.abs(n @ axes.T).max(axis=1) < 0.99\n"
        "assert 'open3d' in sys.modules and off.any(), 'the fit blends the faces near the edges'\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr[-2000:]
