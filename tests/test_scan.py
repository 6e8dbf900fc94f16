"""Tests of the synthetic single-view depth scan (toolkit.scan)."""

from __future__ import annotations

import os
import tempfile
import time

import numpy as np
import pybullet as p
import pytest
import trimesh

import toolkit.scan as scan_mod
from toolkit.errors import CloudError, InputError
from toolkit.scan import MIN_POINTS, CameraModel, Scan, synthetic_scan

R = 0.15
CENTRE = np.array([0.1, -0.2, 0.5])
VIEW_DIR = np.array([1.0, -0.5, 0.3]) / np.linalg.norm([1.0, -0.5, 0.3])
EYE = CENTRE + 1.0 * VIEW_DIR  # 1 m from the sphere centre


@pytest.fixture(scope="module")
def sphere() -> trimesh.Trimesh:
    m = trimesh.creation.icosphere(subdivisions=4, radius=R)
    m.apply_translation(CENTRE)
    return m


@pytest.fixture(scope="module")
def box() -> trimesh.Trimesh:
    return trimesh.creation.box(extents=[0.4, 0.3, 0.25])


@pytest.fixture(scope="module")
def clean(sphere) -> Scan:
    return synthetic_scan(sphere, EYE, CENTRE, np.random.default_rng(0), noise=False)


def _depth(points, eye, target):
    f = (np.asarray(target, float) - eye) / np.linalg.norm(np.asarray(target, float) - eye)
    return (points - eye) @ f


def test_clean_sphere_on_surface_and_facing_camera(clean):
    assert clean.points.dtype == np.float64 and clean.points.shape[1] == 3
    assert len(clean) > 1000
    np.testing.assert_allclose(clean.viewpoint, EYE, atol=1e-6)
    radial = np.linalg.norm(clean.points - CENTRE, axis=1) - R
    assert np.abs(radial).max() < 2e-3
    facing = (clean.points - CENTRE) @ (clean.viewpoint - CENTRE)
    assert facing.min() > -1e-3 * R
    # the visible cap is about a hemisphere: points spread over most of it
    assert facing.max() > 0.95 * R * 1.0


def test_pixels_are_valid_and_unique(clean):
    px = clean.pixels
    assert px.shape == (len(clean), 2) and np.issubdtype(px.dtype, np.integer)
    cam = CameraModel()
    assert px[:, 0].min() >= 0 and px[:, 0].max() < cam.height
    assert px[:, 1].min() >= 0 and px[:, 1].max() < cam.width
    assert len(np.unique(px, axis=0)) == len(px)


def test_image_row_zero_is_up(box):
    s = synthetic_scan(box, [1.0, 0.3, 0.4], [0, 0, 0], np.random.default_rng(0), noise=False)
    top = s.points[s.pixels[:, 0] == s.pixels[:, 0].min()]
    bottom = s.points[s.pixels[:, 0] == s.pixels[:, 0].max()]
    assert top[:, 2].mean() > bottom[:, 2].mean() + 0.2


def test_noisy_sphere_rms_matches_model_sigma(sphere, clean):
    cam = CameraModel()
    s = synthetic_scan(sphere, EYE, CENTRE, np.random.default_rng(1), camera=cam)
    assert 0.7 * len(clean) < len(s) < len(clean)  # grazing dropout removed the rim only
    rms = np.sqrt(np.mean((np.linalg.norm(s.points - CENTRE, axis=1) - R) ** 2))
    sigma = cam.axial_sigma(_depth(s.points, EYE, CENTRE)).mean()
    assert 1.5e-3 < sigma < 2.2e-3
    assert sigma / 2 < rms < 2 * sigma


def test_head_on_box_face_is_a_plane(box):
    eye = np.array([1.2, 0.0, 0.0])  # the +x face (x = 0.2) is exactly 1.0 m away
    s = synthetic_scan(box, eye, [0, 0, 0], np.random.default_rng(0), noise=False)
    centred = s.points - s.points.mean(axis=0)
    normal = np.linalg.svd(centred, full_matrices=False)[2][-1]
    resid = centred @ normal
    assert np.abs(resid).max() < 1e-4
    assert abs(abs(normal[0]) - 1.0) < 1e-6
    np.testing.assert_allclose(s.points[:, 0], 0.2, atol=1e-4)
    # the face spans 0.3 x 0.25 m
    assert np.ptp(s.points[:, 1]) == pytest.approx(0.3, abs=0.01)
    assert np.ptp(s.points[:, 2]) == pytest.approx(0.25, abs=0.01)

    # with noise, a plane seen head-on only gets the axial noise: residual = sigma_z(1.0)
    cam = CameraModel()
    n = synthetic_scan(box, eye, [0, 0, 0], np.random.default_rng(3), camera=cam)
    resid = n.points[:, 0] - 0.2
    assert np.std(resid) == pytest.approx(float(cam.axial_sigma(1.0)), rel=0.1)
    assert abs(np.mean(resid)) < 2e-4


def test_same_seed_same_scan_different_seed_differs(sphere):
    a = synthetic_scan(sphere, EYE, CENTRE, np.random.default_rng(42))
    b = synthetic_scan(sphere, EYE, CENTRE, np.random.default_rng(42))
    c = synthetic_scan(sphere, EYE, CENTRE, np.random.default_rng(43))
    np.testing.assert_array_equal(a.points, b.points)
    np.testing.assert_array_equal(a.pixels, b.pixels)
    assert a.points.shape != c.points.shape or not np.array_equal(a.points, c.points)


def test_noise_false_ignores_rng(sphere, clean):
    other = synthetic_scan(sphere, EYE, CENTRE, np.random.default_rng(99), noise=False)
    np.testing.assert_array_equal(clean.points, other.points)


def test_point_count_grows_with_resolution(sphere):
    counts = [len(synthetic_scan(sphere, EYE, CENTRE, np.random.default_rng(0), noise=False,
                                 camera=CameraModel(width=w, height=h)))
              for w, h in [(160, 120), (320, 240), (640, 480)]]
    assert counts[0] < counts[1] < counts[2]
    assert 3.0 < counts[2] / counts[1] < 5.0  # about the pixel ratio
    assert CameraModel.vga().width == 640


def test_grazing_dropout_limits_incidence_angle(sphere):
    cam = CameraModel(axial_noise=(0.0, 0.0, 0.0), lateral_noise_px=0.0,
                      grazing_dropout_deg=60.0)
    s = synthetic_scan(sphere, EYE, CENTRE, np.random.default_rng(0), camera=cam)
    normal = (s.points - CENTRE) / np.linalg.norm(s.points - CENTRE, axis=1, keepdims=True)
    ray = (s.points - EYE) / np.linalg.norm(s.points - EYE, axis=1, keepdims=True)
    angle = np.degrees(np.arccos(np.clip(-np.einsum("ij,ij->i", normal, ray), -1, 1)))
    assert angle.max() < 60.0 + 2.0
    assert angle.max() > 55.0


def test_depth_gradient_fallback_agrees_with_ray_cast(sphere, monkeypatch):
    cam = CameraModel(grazing_dropout_deg=60.0)
    rays = synthetic_scan(sphere, EYE, CENTRE, np.random.default_rng(0), camera=cam)
    monkeypatch.setattr(trimesh.ray, "has_embree", False)
    grad = synthetic_scan(sphere, EYE, CENTRE, np.random.default_rng(0), camera=cam)
    assert abs(len(grad) - len(rays)) < 0.05 * len(rays)


def test_random_dropout_and_quantisation(sphere, clean):
    cam = CameraModel(dropout_prob=0.5, grazing_dropout_deg=90.0)
    s = synthetic_scan(sphere, EYE, CENTRE, np.random.default_rng(0), camera=cam)
    assert 0.4 * len(clean) < len(s) < 0.6 * len(clean)

    q = 0.005
    cam = CameraModel(depth_quantization_m=q, lateral_noise_px=0.0)
    s = synthetic_scan(sphere, EYE, CENTRE, np.random.default_rng(0), camera=cam)
    z = _depth(s.points, EYE, CENTRE)
    np.testing.assert_allclose(z / q, np.round(z / q), atol=1e-6)


def test_camera_pointing_away_raises(sphere):
    with pytest.raises(InputError, match="sees nothing"):
        synthetic_scan(sphere, EYE, EYE + VIEW_DIR, np.random.default_rng(0))


def test_object_beyond_far_plane_raises(sphere):
    with pytest.raises(InputError, match="sees nothing"):
        synthetic_scan(sphere, CENTRE + 5.0 * VIEW_DIR, CENTRE, np.random.default_rng(0))


def test_camera_inside_or_too_close_raises(sphere):
    with pytest.raises(InputError, match="inside"):
        synthetic_scan(sphere, CENTRE + [0.01, 0, 0], CENTRE + [1, 0, 0],
                       np.random.default_rng(0))
    with pytest.raises(InputError, match="near plane"):
        synthetic_scan(sphere, CENTRE + (R + 0.1) * VIEW_DIR, CENTRE, np.random.default_rng(0))


def test_bad_arguments_raise(sphere):
    rng = np.random.default_rng(0)
    with pytest.raises(InputError, match="coincide"):
        synthetic_scan(sphere, EYE, EYE, rng)
    with pytest.raises(InputError, match="parallel"):
        synthetic_scan(sphere, EYE, CENTRE, rng, up=tuple(VIEW_DIR))
    with pytest.raises(InputError, match="camera_position"):
        synthetic_scan(sphere, [1.0, np.nan, 0.0], CENTRE, rng)
    with pytest.raises(InputError, match="rng"):
        synthetic_scan(sphere, EYE, CENTRE, 0)
    with pytest.raises(InputError, match="trimesh"):
        synthetic_scan("sphere.obj", EYE, CENTRE, rng)
    with pytest.raises(InputError, match="near_m"):
        CameraModel(near_m=5.0)
    with pytest.raises(InputError, match="width"):
        CameraModel(width=0)


def test_too_few_points_is_cloud_error():
    tiny = trimesh.creation.icosphere(subdivisions=2, radius=0.03)
    with pytest.raises(CloudError, match=str(MIN_POINTS)):
        synthetic_scan(tiny, [2.0, 0, 0], [0, 0, 0], np.random.default_rng(0))


def test_flipped_winding_still_sees_near_side(box):
    flipped = box.copy()
    flipped.invert()
    eye = np.array([1.0, 0.3, 0.4])
    a = synthetic_scan(box, eye, [0, 0, 0], np.random.default_rng(0), noise=False)
    b = synthetic_scan(flipped, eye, [0, 0, 0], np.random.default_rng(0), noise=False)
    np.testing.assert_allclose(a.points, b.points, atol=1e-6)


def test_temp_file_removed_and_client_disconnected_on_error(sphere, monkeypatch, tmp_path):
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    clients = []
    real_connect = p.connect

    def connect(*args, **kwargs):
        cid = real_connect(*args, **kwargs)
        clients.append(cid)
        return cid

    monkeypatch.setattr(p, "connect", connect)  # the module the scan imports when it renders
    synthetic_scan(sphere, EYE, CENTRE, np.random.default_rng(0))
    assert os.listdir(tmp_path) == []

    def broken(*args, **kwargs):
        raise RuntimeError("renderer failed")

    monkeypatch.setattr(p, "getCameraImage", broken)
    with pytest.raises(RuntimeError, match="renderer failed"):
        synthetic_scan(sphere, EYE, CENTRE, np.random.default_rng(0))
    assert os.listdir(tmp_path) == []
    assert len(clients) == 2
    assert not any(p.isConnected(physicsClientId=c) for c in clients)


def test_qvga_scan_is_fast(sphere):
    synthetic_scan(sphere, EYE, CENTRE, np.random.default_rng(0))  # warm the mesh caches
    t0 = time.perf_counter()
    synthetic_scan(sphere, EYE + [0, 0.05, 0], CENTRE, np.random.default_rng(1))
    assert time.perf_counter() - t0 < 1.0


def test_a_contacts_only_search_goes_on_to_the_later_passes():
    """Without robot stages, when the sampler's first pass finds no grasp in force closure the
    search tries its later passes (cross_slice: the pinch, then the relaxed end-cap test), as it
    does with robot stages: the mask's seed-5 scan has no triplet in the first pass alone."""
    from toolkit.pipeline import resolve_pipeline
    from toolkit.query import run_query

    first_only = resolve_pipeline({"cloud": {"name": "scan"}, "sampler": {"pinch_pass": False, "relaxed_min_axial_normal": None}})
    assert run_query("ironmanmask", pipeline=first_only, seed=5, stages="contacts").grasp is None
    r = run_query("ironmanmask", pipeline=resolve_pipeline({"cloud": {"name": "scan"}}), seed=5, stages="contacts")
    assert r.grasp is not None and r.grasp.quality.accepted


def test_contacts_on_completed_points_are_flagged():
    """With mirror completion every contact says whether it came from completion, and those
    that did are mirrored points (none of them is observed); without completion the key is
    absent, as in shared/INTERFACE.md."""
    from toolkit import run_query
    from toolkit.pipeline import resolve_pipeline

    seen_completed = False
    for seed in range(4):
        r = run_query("wheel", resolve_pipeline({"cloud": {"name": "scan", "complete": "mirror"}}), seed=seed,
                      stages="contacts")
        if r.grasp is None:
            continue
        cs = r.to_json()["grasp"]["contacts"]
        assert all(isinstance(c["completed"], bool) for c in cs)
        flags = np.array([c["completed"] for c in cs])
        assert (flags == r.completed[r.grasp.cloud_indices]).all()
        seen_completed |= flags.any()
        if flags.any():
            assert "completed (mirrored) points" in r.notes["contacts"]
    assert seen_completed  # the wheel's far side is only ever completed
    r = run_query("wheel", resolve_pipeline({"cloud": {"name": "scan"}}), seed=0, stages="contacts")
    assert r.completed is None
    if r.grasp is not None:
        assert all("completed" not in c for c in r.to_json()["grasp"]["contacts"])


def test_views_are_fused_with_each_normal_towards_its_camera():
    """cloud.views: one scan per camera, fused; every normal faces the camera that saw its
    point, and both ends of the object are seen (a single view from the robot's side sees one)."""
    from toolkit.errors import ConfigError
    from toolkit.objects import CloudConfig, load_object, make_cloud
    from toolkit.pipeline import resolve_pipeline

    obj = load_object("rugbyball", position=np.array([0.0, 0.55, 0.3]))
    cams = [[0.0, -0.15, 0.9], [0.0, 1.45, 0.8]]
    pts, normals, viewpoint = make_cloud(obj, CloudConfig(name="scan", views=cams), np.random.default_rng(0))
    assert viewpoint is None  # several: nothing to complete from
    one, _, _ = make_cloud(obj, CloudConfig(name="scan", camera_m=cams[0]), np.random.default_rng(0))
    assert len(pts) > 1.5 * len(one)
    facing = np.stack([((np.asarray(c) - pts) * normals).sum(axis=1) > 0 for c in cams])
    assert facing.any(axis=0).mean() > 0.99  # each normal faces one camera at least
    far = (pts[:, 1] > obj.position[1] + 0.02).mean()
    assert far > 0.2  # the far side is in the cloud
    with pytest.raises(ConfigError, match="cloud.views"):
        resolve_pipeline({"cloud": {"name": "scan", "views": [[0.0, 1.0]]}})
