"""Collision and physics models of point clouds (toolkit.reconstruction), the robot stages on
a cloud file, and the reviewer's check of a cloud's grasp against the true mesh (toolkit.verify)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import trimesh

from toolkit.errors import CloudError
from toolkit.strategies import RECONSTRUCTION


def _sphere_cloud(n=6000, r=0.15, noise=0.0015, seed=0):
    rng = np.random.default_rng(seed)
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    return u * r + rng.normal(scale=noise, size=(n, 3)), u


def test_the_hull_is_closed_and_holds_every_point():
    pts, _ = _sphere_cloud()
    m = RECONSTRUCTION.build("hull").build(pts, None, "sphere")
    assert m.is_watertight and m.volume > 0
    assert (trimesh.proximity.signed_distance(m, pts[:2000]) >= -1e-9).all()  # none outside
    assert m.volume == pytest.approx(4 / 3 * np.pi * 0.15**3, rel=0.08)


def test_poisson_follows_the_surface_and_is_closed():
    pts, normals = _sphere_cloud()
    m = RECONSTRUCTION.build("poisson").build(pts, normals, "sphere")
    assert m.is_watertight
    assert m.volume == pytest.approx(4 / 3 * np.pi * 0.15**3, rel=0.05)
    assert np.percentile(np.abs(np.linalg.norm(m.vertices, axis=1) - 0.15), 90) < 0.003


@pytest.mark.parametrize("name", RECONSTRUCTION.names())
@pytest.mark.parametrize("pts, message", [
    (np.zeros((5, 3)), "only 5 points"),
    (np.outer(np.linspace(0, 1, 100), [1.0, 2.0, 3.0]), "collinear"),
    (np.c_[np.random.default_rng(0).random((200, 2)), np.zeros(200)], "flat"),
])
def test_clouds_without_volume_are_one_cloud_error(name, pts, message):
    with pytest.raises(CloudError, match=f"flat.npy: .*{message}"):
        RECONSTRUCTION.build(name).build(pts, None, "flat.npy")


def test_a_flat_cloud_file_asked_for_ik_is_exit_2_with_one_line(tmp_path):
    f = tmp_path / "flat.npy"
    rng = np.random.default_rng(0)
    np.save(f, np.c_[rng.random((3000, 2)) * 0.4, np.zeros(3000)])
    r = subprocess.run([sys.executable, "-m", "toolkit", "grasp", str(f), "--stages", "ik"], capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "flat (all in one plane)" in r.stderr and "Traceback" not in r.stderr


def test_an_experiment_may_run_robot_stages_on_a_cloud_file(tmp_path):
    pts, _ = _sphere_cloud()
    np.save(tmp_path / "ball.npy", pts)
    (tmp_path / "e.yaml").write_text("name: e\nobjects: [ball.npy]\ntrials: 1\nstages: plan\n"
                                     "pipeline: {reconstruction: {name: poisson, depth: 6}}\n")
    r = subprocess.run([sys.executable, "-m", "toolkit", "validate", str(tmp_path / "e.yaml")], capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    (tmp_path / "bad.yaml").write_text("name: e\nobjects: [ball.npy]\ntrials: 1\nstages: plan\n"
                                       "pipeline: {reconstruction: {name: poison}}\n")
    r = subprocess.run([sys.executable, "-m", "toolkit", "validate", str(tmp_path / "bad.yaml")], capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 2 and "did you mean 'poisson'" in r.stderr, r.stderr


@pytest.mark.slow
@pytest.mark.ci
def test_a_noisy_cloud_file_is_planned_and_the_grasp_exists_on_the_true_mesh(tmp_path):
    """A 1.5 mm noisy cloud of the rugby ball, saved as a file (no normals, no mesh), its normals
    fitted over 2 cm: every stage up to the plan runs on its hull, and the grasp holds up
    against the true mesh:
    contacts within 5 mm and normals within 20 deg of it, fingertips on them by PyBullet FK, the
    path clear of the true object."""
    from toolkit.objects import load_object
    from toolkit.verify import verify_grasp

    true = load_object("rugbyball")
    pts, _ = trimesh.sample.sample_surface(true.mesh, 20000, seed=1)
    pts = np.asarray(pts) + np.random.default_rng(0).normal(scale=0.0015, size=pts.shape)
    f = tmp_path / "rugby_cloud.npy"
    np.save(f, pts)
    cfg = tmp_path / "fused.yaml"  # a dense cloud: normals fitted over 2 cm, the unreliable ones not searched
    cfg.write_text("pipeline: {cloud: {sensor_normals_radius_m: 0.02, max_surface_variation: 0.02}}\n")
    r = subprocess.run([sys.executable, "-m", "toolkit", "grasp", str(f), "--stages", "plan", "--json", "--config",
                        str(cfg)], capture_output=True, text=True, timeout=600)
    assert r.returncode in (0, 1), r.stderr
    doc = json.loads(r.stdout)
    assert doc["object"]["model"] == "hull"
    assert doc["success"], doc["failed_stage"]
    placed = true.mesh.copy()  # where the file's points were put: moved by the pose's translation
    placed.apply_translation(doc["object"]["pose"]["position"])
    v = verify_grasp(doc, placed)
    assert v.ok, v.why()
    assert v.path_states > 50 and max(v.contact_error_m) < 0.005


def test_several_view_files_of_one_object_are_fused(tmp_path):
    """objects: [{paths: [...], viewpoints: [...]}] (shared/INTERFACE.md): two scans of the rugby
    ball saved as files are one object, each point's normal turned towards its own camera, and
    a grasp is found on the fused cloud; lengths that differ are one ConfigError line."""
    from toolkit.errors import ConfigError
    from toolkit.experiment import build_experiment
    from toolkit.objects import CloudConfig, load_object, make_cloud
    from toolkit.scan import synthetic_scan

    true = load_object("rugbyball")
    cams = [true.position + [0.0, -0.7, 0.6], true.position + [0.0, 0.9, 0.5]]
    rng = np.random.default_rng(0)
    for name, cam in zip(("front.npy", "back.npy"), cams):
        np.save(tmp_path / name, synthetic_scan(true.mesh, cam, true.position, rng).points)
    raw = {"name": "v", "objects": [{"paths": ["front.npy", "back.npy"], "viewpoints": [c.tolist() for c in cams]}],
           "trials": 1, "stages": "contacts"}
    exp = build_experiment(raw, tmp_path / "v.yaml")
    ref = exp.objects[0]
    assert ref.label == "front+back" and ref.kind == "views"
    obj = ref.load()
    assert obj.seen_from.shape == obj.points.shape
    pts, normals, _ = make_cloud(obj, CloudConfig(), np.random.default_rng(0))
    assert (((obj.seen_from - pts) * normals).sum(axis=1) > 0).all()  # each towards its camera
    from toolkit import run_query

    assert run_query(obj, stages="contacts", seed=0).success
    bad = {**raw, "objects": [{"paths": ["front.npy", "back.npy"], "viewpoints": [cams[0].tolist()]}]}
    with pytest.raises(ConfigError, match=r"objects\[0\].viewpoints: 1 viewpoints for 2 paths"):
        build_experiment(bad, tmp_path / "v.yaml")
    both = {**raw, "objects": [{"path": "front.npy", "paths": ["back.npy"], "viewpoints": [cams[0].tolist()]}]}
    with pytest.raises(ConfigError, match="not both or neither"):
        build_experiment(both, tmp_path / "v.yaml")


def test_bench_clouds_counts_grasps_that_exist_on_the_true_mesh():
    from toolkit.bench import bench_clouds
    from toolkit.errors import ConfigError

    rows = bench_clouds("rugbyball", generated=0, seeds=2, setups="robot:mirror,robot+far")
    assert [(r["views"], r["complete"]) for r in rows] == [("robot", "mirror"), ("robot+far", "none")]
    for r in rows:
        assert r["queries"] == 2 and 0 <= r["valid"] <= r["grasps"] <= 2
    assert rows[0]["valid"] == 0  # the mirrored thumbs are centimetres off the true surface
    assert rows[1]["grasps"] >= 1
    with pytest.raises(ConfigError, match="--setups"):
        bench_clouds("rugbyball", generated=0, seeds=1, setups="side:none")


def _write_pcd(path, pts, viewpoint="0 0 0 1 0 0 0"):
    head = (f"# .PCD v0.7\nVERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH {len(pts)}\n"
            f"HEIGHT 1\nVIEWPOINT {viewpoint}\nPOINTS {len(pts)}\nDATA ascii\n")
    path.write_text(head + "\n".join(" ".join(f"{x:.6f}" for x in p) for p in pts) + "\n")


def test_a_pcd_viewpoint_is_where_its_points_were_seen_from(tmp_path):
    """A PCD's VIEWPOINT places its camera: the normals face it (and mirror completion may use
    it); the default VIEWPOINT says nothing and is ignored."""
    from toolkit.objects import CloudConfig, load_object, make_cloud, pcd_viewpoint
    from toolkit.scan import synthetic_scan

    true = load_object("rugbyball")
    cam = true.position + np.array([0.0, -0.7, 0.6])
    pts = synthetic_scan(true.mesh, cam, true.position, np.random.default_rng(0)).points
    f = tmp_path / "view.pcd"
    _write_pcd(f, pts, f"{cam[0]} {cam[1]} {cam[2]} 1 0 0 0")
    assert np.allclose(pcd_viewpoint(f), cam)
    obj = load_object(str(f))
    assert np.allclose(obj.seen_from[0], cam + obj.pose[:3, 3])  # placed with the points
    p, n, viewpoint = make_cloud(obj, CloudConfig(), np.random.default_rng(0))
    assert np.allclose(viewpoint, obj.seen_from[0])
    assert (((viewpoint - p) * n).sum(axis=1) > 0).all()
    done, _, _ = make_cloud(obj, CloudConfig(complete="mirror"), np.random.default_rng(0))
    assert len(done) > len(p)  # completed from the file's own viewpoint
    g = tmp_path / "plain.pcd"
    _write_pcd(g, pts)
    assert pcd_viewpoint(g) is None and load_object(str(g)).seen_from is None
