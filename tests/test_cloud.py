"""Cloud processing: normals by plane fitting, oriented outward; mirror completion of a view."""

from __future__ import annotations

import numpy as np
import pytest

from toolkit.cloud import check_points, estimate_normals, mirror_complete, near_mesh_creases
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


def _box_edge_distance(p: np.ndarray, half: np.ndarray) -> np.ndarray:
    """Distance of points on a centred box's surface to its nearest edge: on a face, the
    distance to that face's border."""
    on = np.argmax(np.abs(p) / half, axis=1)  # the face each point lies on
    gap = half[None, :] - np.abs(p)
    gap[np.arange(len(p)), on] = np.inf
    return gap.min(axis=1)


def test_near_mesh_creases_is_the_distance_to_a_sharp_edge():
    """A box's 12 edges are creases: exactly the points within the radius of one are flagged
    (to the creases' sampling, a twentieth of the radius); a finely tessellated sphere has none
    at 20 deg, and at 1 deg every point is near one of its edges."""
    import trimesh

    half = np.array([0.2, 0.15, 0.125])
    box = trimesh.creation.box(2 * half)
    pts, _ = trimesh.sample.sample_surface(box, 4000, seed=1)
    near = near_mesh_creases(box, pts, 0.012, 20.0)
    d = _box_edge_distance(pts, half)
    assert near[d < 0.012 - 1e-4].all() and not near[d > 0.012 + 0.0007].any()
    assert 0.05 < near.mean() < 0.5
    assert not near_mesh_creases(box, pts, 0.0, 20.0).any()
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.2)
    sp, _ = trimesh.sample.sample_surface(sphere, 2000, seed=2)
    assert not near_mesh_creases(sphere, sp, 0.012, 20.0).any()
    assert near_mesh_creases(sphere, sp, 0.012, 1.0).all()


def _contact_stage(**cloud):
    from toolkit.pipeline import resolve_pipeline
    from toolkit.robot.description import default_description
    from toolkit.stages.contacts import ContactStage

    return ContactStage(resolve_pipeline({"cloud": {"points": 5000, **cloud}}), default_description(), 0.4, robot=False)


@pytest.fixture
def box_object(tmp_path):
    import trimesh

    from toolkit.objects import load_object

    path = tmp_path / "box.stl"
    trimesh.creation.box((0.4, 0.3, 0.25)).export(path)
    return load_object(str(path))


def test_the_searched_cloud_can_keep_a_pad_radius_from_the_creases(box_object):
    """With crease_radius_m: null the searched samples of a mesh lie at least the fingertip
    pad's radius (the robot description's) from every crease, carry their face's normal exactly,
    and the stage counts what it left out; the default, 0, searches them all."""
    from toolkit.robot.description import load_fingertips

    r = load_fingertips().pad_radius_m
    stage = _contact_stage(crease_radius_m=None, normals="face")
    cloud = stage.cloud(box_object, np.random.default_rng(0), {})
    local = cloud.points - box_object.position
    assert _box_edge_distance(local, np.array([0.2, 0.15, 0.125])).min() > r - 1e-4
    assert np.allclose(np.abs(cloud.normals).max(axis=1), 1.0, atol=1e-12)
    assert stage.crease_dropped > 0.1 * len(cloud)
    every = _contact_stage(normals="face")
    full = every.cloud(box_object, np.random.default_rng(0), {})
    assert every.crease_dropped == 0 and len(full) == len(cloud) + stage.crease_dropped


def test_a_mesh_with_nothing_far_from_its_creases_is_one_clear_error(box_object):
    stage = _contact_stage(crease_radius_m=0.2)
    with pytest.raises(CloudError, match="crease_radius_m: 0"):
        stage.cloud(box_object, np.random.default_rng(0), {})
