"""The command line as a user meets it: JSON on stdout, one-line errors with exit 2."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]


def run(*args: str, cwd: Path = REPO) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "toolkit", *args], cwd=cwd, capture_output=True, text=True, timeout=300
    )


def assert_clean_error(p: subprocess.CompletedProcess, *needles: str) -> None:
    assert p.returncode == 2, (p.returncode, p.stdout, p.stderr)
    assert "Traceback" not in p.stderr, p.stderr
    err = p.stderr.strip()
    for n in needles:
        assert n in err, err


@pytest.fixture(scope="module")
def ellipsoid_npy(tmp_path_factory) -> Path:
    rng = np.random.default_rng(0)
    u = rng.normal(size=(8000, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    path = tmp_path_factory.mktemp("clouds") / "ellipsoid.npy"
    np.save(path, u * [0.15, 0.095, 0.095])
    return path


def test_grasp_contacts_json_on_a_catalog_object():
    p = run("grasp", "rugbyball", "--stages", "contacts", "--json", "--seed", "3")
    assert p.returncode == 0, p.stderr
    doc = json.loads(p.stdout)  # nothing but the JSON on stdout
    assert doc["schema"] == "toolkit.grasp/1"
    assert doc["success"] is True and doc["failed_stage"] is None
    assert doc["stages"] == ["contacts"]
    assert doc["ik"] is None and doc["plan"] is None and doc["execution"] is None
    cs = doc["grasp"]["contacts"]
    assert [(c["hand"], c["finger"]) for c in cs] == [
        (h, f) for h in ("right", "left") for f in ("thumb", "index", "middle")
    ]
    for c in cs:
        assert np.linalg.norm(c["normal"]) == pytest.approx(1.0, abs=1e-6)
    q = doc["grasp"]["quality"]
    assert q["force_closure"] and q["value"] >= q["threshold"] == 0.03 and q["mu"] == 0.4
    assert set(doc["timings_ms"]) == {
        "cloud", "normals", "approach", "slicing", "triplets", "grasp_search", "ik", "planning", "execution", "total"
    }
    assert doc["counts"]["fc_pairs"] >= 1 and doc["counts"]["pairs_tested"] >= 1
    # 20000 surface samples, less the bottom 1 cm that rests on the support (not searched)
    assert 17000 < doc["object"]["n_points"] < 20000
    assert np.linalg.norm(doc["approach_axis"]) == pytest.approx(1.0)


def test_grasp_on_a_point_cloud_file_with_scale(ellipsoid_npy, tmp_path):
    mm = tmp_path / "ellipsoid_mm.xyz"
    np.savetxt(mm, np.load(ellipsoid_npy) * 1000.0)
    p = run("grasp", str(mm), "--scale", "0.001", "--stages", "contacts", "--json")
    assert p.returncode == 0, p.stderr
    doc = json.loads(p.stdout)
    assert doc["object"]["scale"] == 0.001 and 6000 < doc["object"]["n_points"] < 8000
    # the pose maps file coordinates (times scale) to the world
    pose = doc["object"]["pose"]
    pt = np.loadtxt(mm)[0] * 0.001
    from scipy.spatial.transform import Rotation

    world = Rotation.from_quat(pose["quaternion_xyzw"]).apply(pt) + pose["position"]
    contacts = np.array([c["point"] for c in doc["grasp"]["contacts"]])
    assert np.linalg.norm(contacts - world, axis=1).max() < 0.5  # same place in the world


def test_no_grasp_is_exit_1_with_failed_stage(ellipsoid_npy, tmp_path):
    cfg = tmp_path / "impossible.yaml"
    cfg.write_text("pipeline:\n  metric: {name: ferrari_canny, threshold: 5.0}\n  search: {max_pairs_per_axis: 2000}\n")
    p = run("grasp", str(ellipsoid_npy), "--config", str(cfg), "--stages", "contacts", "--json")
    assert p.returncode == 1, p.stderr
    doc = json.loads(p.stdout)
    assert doc["success"] is False and doc["failed_stage"] == "force_closure" and doc["grasp"] is None


@pytest.mark.parametrize(
    "args, needles",
    [
        (["grasp", "no_such_object", "--stages", "contacts"], ["no_such_object", "rugbyball"]),
        (["grasp", "rugbyball", "--sampler", "nope", "--stages", "contacts"], ["sampler", "nope", "random"]),
        (["grasp", "rugbyball", "--stages", "everything"], ["--stages", "contacts"]),
        (["grasp", "rugbyball", "--scale", "-1", "--stages", "contacts"], ["--scale"]),
        (["grasp", "rugbybal", "--stages", "contacts"], ["did you mean 'rugbyball'?"]),
        (["grasp", "rugbyball", "--sampler", "cross_slcie", "--stages", "contacts"], ["did you mean 'cross_slice'?"]),
        (["grasp", "rugbyball", "--stages", "contact"], ["did you mean 'contacts'?"]),
    ],
)
def test_bad_arguments(args, needles):
    assert_clean_error(run(*args), *needles)


@pytest.mark.parametrize(
    "content, needles",
    [
        ("pipeline:\n  sampler: {name: random, nmaxx: 3}\n", ["sampler.nmaxx", "unknown key", "did you mean 'nmax'?"]),
        ("pipeline:\n  sampler: {name: random, nmax: many}\n", ["sampler.nmax"]),
        ("pipeline:\n  samplr: {name: random}\n", ["samplr", "allowed"]),
        ("pipeline: [1, 2\n", ["not valid YAML"]),
        ("pipelines: {}\n", ["pipelines"]),
        ("pipeline:\n  cloud: {crease_radius_m: -1}\n", ["cloud.crease_radius_m", "greater than or equal to 0"]),
        ("pipeline:\n  cloud: {crease_angle_deg: 0}\n", ["cloud.crease_angle_deg"]),
        ("pipeline:\n  cloud: {crease_radius_m: 0.3, crease_angle_deg: 1}\n", ["crease_radius_m: 0 searches them all"]),
    ],
)
def test_bad_config_files(tmp_path, content, needles):
    cfg = tmp_path / "c.yaml"
    cfg.write_text(content)
    assert_clean_error(run("grasp", "rugbyball", "--config", str(cfg), "--stages", "contacts"), *needles)


def _npy(tmp_path: Path, name: str, a: np.ndarray) -> str:
    path = tmp_path / name
    np.save(path, a)
    return str(path)


@pytest.mark.parametrize(
    "make, needle",
    [
        (lambda: np.zeros((0, 3)), "empty"),
        (lambda: np.full((500, 3), np.nan), "NaN"),
        (lambda: np.c_[np.random.default_rng(0).uniform(size=(500, 2)), np.zeros(500)], "flat"),
        (lambda: np.outer(np.linspace(0, 1, 500), [1.0, 2.0, 3.0]), "collinear"),
        (lambda: np.random.default_rng(0).normal(size=(500, 3)) * 0.01, "two-hand grasp"),
        (lambda: np.zeros((10, 4)), "shape"),
    ],
)
def test_bad_clouds(tmp_path, make, needle):
    p = run("grasp", _npy(tmp_path, "bad.npy", make()), "--stages", "contacts", "--json")
    assert_clean_error(p, needle)
    assert p.stdout == ""


def test_unreadable_and_unsupported_files(tmp_path):
    bad = tmp_path / "broken.ply"
    bad.write_bytes(b"ply\nformat nonsense\n")
    p = run("grasp", str(bad), "--stages", "contacts")
    assert p.returncode == 2 and "Traceback" not in p.stderr
    other = tmp_path / "thing.docx"
    other.write_text("x")
    assert_clean_error(run("grasp", str(other), "--stages", "contacts"), "unsupported file type")


def test_objects_and_strategies_list():
    p = run("objects")
    assert p.returncode == 0, p.stderr
    for name in ("rugbyball", "wheel", "detergent", "detergent2", "football", "pan", "wood", "package", "ironmanmask", "angrybird"):
        assert name in p.stdout
    p = run("strategies")
    assert p.returncode == 0, p.stderr
    for name in ("closest_to_v", "planar", "random", "opposed", "cross_slice", "level_by_level", "ferrari_canny"):
        assert name in p.stdout


def test_out_writes_the_contact_picture(tmp_path):
    p = run("grasp", "wheel", "--stages", "contacts", "--out", str(tmp_path / "pics"))
    assert p.returncode == 0, p.stderr
    pngs = list((tmp_path / "pics").glob("*.png"))
    assert len(pngs) == 1 and pngs[0].stat().st_size > 20_000


def test_version_prints_the_packages_version():
    import tomllib

    p = run("--version")
    want = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["version"]
    assert p.returncode == 0 and p.stdout.strip() == f"toolkit {want}", (p.stdout, p.stderr)


@pytest.mark.parametrize(
    "command", [[], ["grasp"], ["objects"], ["strategies"], ["run"], ["validate"], ["bench"], ["bench", "ik"], ["bench", "e2e"]]
)
@pytest.mark.parametrize("flag", ["-h", "--help"])
def test_every_command_answers_h_and_help(command, flag):
    from typer.testing import CliRunner

    from toolkit.cli import app

    res = CliRunner().invoke(app, [*command, flag], prog_name="toolkit")
    assert res.exit_code == 0, res.output
    assert "Usage: toolkit" in res.output and " ".join(command) in res.output


def test_the_api_and_the_cli_run_the_same_stages_by_default():
    import inspect

    import toolkit
    from toolkit import cli

    api = inspect.signature(toolkit.run_query).parameters["stages"].default
    assert api == cli.grasp.__defaults__[[*inspect.signature(cli.grasp).parameters].index("stages")].default == "execute"
    assert {"run_query", "resolve_pipeline", "load_object", "Session", "Pipeline"} <= set(dir(toolkit))


def test_a_result_prints_as_one_readable_line():
    from toolkit import run_query

    r = run_query("rugbyball", seed=3, stages="contacts")
    line = repr(r)
    assert "\n" not in line and len(line) < 200, line
    assert line.startswith("GraspResult('rugbyball', seed=3, stages=contacts, success, quality=0.0") and line.endswith(" ms)")


def test_progress_lines_go_to_stderr_only_and_only_when_asked():
    """--progress: a line per stage on stderr, elapsed seconds first, the JSON alone on stdout;
    by default (stderr not a terminal, as here) none."""
    p = run("grasp", "rugbyball", "--stages", "ik", "--json", "--progress")
    assert p.returncode == 0, p.stderr
    json.loads(p.stdout)
    lines = [ln for ln in p.stderr.splitlines() if " s  " in ln]
    said = [ln.split(" s  ", 1)[1] for ln in lines]
    assert said[0].startswith("the robot's world") and "force closure: passed" in said and said[-1] == "ik: passed"
    times = [float(ln.split(" s  ")[0]) for ln in lines]
    assert times == sorted(times)
    quiet = run("grasp", "rugbyball", "--stages", "contacts", "--json")
    assert not any(" s  " in ln for ln in quiet.stderr.splitlines())


def test_the_shell_completes_strategy_names_and_stages():
    """TAB after --sampler lists the registered samplers (and after --stages the stages), from
    the registries at completion time: --help itself does not import them."""
    import os

    def complete(words: str, k: int) -> list[str]:
        env = {**os.environ, "_TOOLKIT_COMPLETE": "complete_bash", "COMP_WORDS": words, "COMP_CWORD": str(k)}
        script = Path(sys.executable).parent / "toolkit"  # the console script: its name is the variable's
        p = subprocess.run([str(script)], env=env, cwd=REPO, capture_output=True, text=True, timeout=120)
        assert p.returncode == 0, p.stderr
        return p.stdout.split()

    from toolkit.strategies import FAMILIES

    assert complete("toolkit grasp rugbyball --sampler ", 4) == FAMILIES["sampler"].names()
    assert complete("toolkit grasp rugbyball --ik an", 4) == ["analytic"]
    assert complete("toolkit grasp rugbyball --stages ", 4) == ["contacts", "ik", "plan", "execute"]


def test_camera_places_the_scan_and_a_bad_camera_is_one_line():
    """--camera X,Y,Z: the scan is taken from there (its points face that camera); a malformed
    value or a camera with --cloud surface is exit 2 naming the option."""
    from toolkit.objects import CloudConfig, load_object, make_cloud

    obj = load_object("rugbyball", position=np.array([0.0, 0.55, 0.3]))
    for cam in ([0.0, -0.2, 1.0], [0.9, 0.55, 0.35]):
        pts, _normals, viewpoint = make_cloud(obj, CloudConfig(name="scan", camera_m=cam, complete="none", min_extent_m=0.0), np.random.default_rng(0))
        assert np.allclose(viewpoint, cam)
        _, _, tri = obj.mesh.nearest.on_surface(pts)
        facing = ((np.asarray(cam) - pts) * obj.mesh.face_normals[tri]).sum(axis=1) > 0  # the faces cam sees
        assert facing.mean() > 0.95, (cam, facing.mean())
    p = run("grasp", "rugbyball", "--camera", "0,0.9,0.5", "--stages", "contacts", "--json")
    assert p.returncode in (0, 1), p.stderr
    assert json.loads(p.stdout)["object"]["n_points"] > 0
    assert_clean_error(run("grasp", "rugbyball", "--camera", "1,2"), "--camera: expected X,Y,Z")
    assert_clean_error(run("grasp", "rugbyball", "--camera", "0,1,1", "--cloud", "surface"), "--camera")
