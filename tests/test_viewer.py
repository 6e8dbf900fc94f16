"""The viewer's model, without a browser (toolkit.viewer): the scene of a query and of a result
file, the geometry it draws, the widgets built from strategy configs, a results folder, and
``toolkit view``'s refusals (a port in use, a bad target)."""

from __future__ import annotations

import csv
import json
import socket
import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pytest
import yaml

from toolkit.errors import ConfigError, InputError
from toolkit.strategies import FAMILIES
from toolkit.viewer import check_port, target_of
from toolkit.viewer.results import ALL, ResultsFolder
from toolkit.viewer.scene import (
    friction_cones,
    load_replay,
    load_result_file,
    path_frames,
    point_colours,
    save_replay,
    scene_of_result,
    triplet_segments,
)
from toolkit.viewer.widgets import add_fields, bounds, read_spec


@pytest.fixture(scope="module")
def contacts_result():
    from toolkit import run_query

    return run_query("rugbyball", seed=0, stages="contacts")


# ----------------------------------------------------------------------------- geometry
def test_path_frames_run_evenly_from_home_to_the_grasp():
    w = np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 1.0]])
    f = path_frames(w, 9)
    assert np.allclose(f[0], w[0]) and np.allclose(f[-1], w[-1])
    steps = np.linalg.norm(np.diff(f, axis=0), axis=1)
    assert np.allclose(steps, 0.5)  # 4 rad of path in 8 equal steps
    assert np.allclose(path_frames(w[:1], 5), w[0])


def test_friction_cones_open_at_atan_mu_around_the_normal():
    p = np.array([[0.0, 0.0, 0.0], [1.0, 2.0, 3.0]])
    n = np.array([[0.0, 0.0, 1.0], [1.0, 1.0, 0.0]]) / np.array([[1.0], [np.sqrt(2)]])
    m = friction_cones(p, n, mu=0.5, height=0.1, sides=12)
    assert len(m.vertices) == 2 * 13 and len(m.faces) == 2 * 12
    for k in range(2):
        apex, rim = m.vertices[13 * k], m.vertices[13 * k + 1:13 * (k + 1)]
        assert np.allclose(apex, p[k])
        d = rim - apex
        cos = d @ n[k] / np.linalg.norm(d, axis=1)
        assert np.allclose(np.degrees(np.arccos(cos)), np.degrees(np.arctan(0.5)))
        assert np.allclose(d @ n[k], 0.1)


def test_point_colours_grey_outside_slices_and_by_level_inside():
    levels = {"right": [(0, np.array([0, 1])), (1, np.array([2]))], "left": [(0, np.array([5]))]}
    c = point_colours(7, levels)
    assert c.shape == (7, 3) and c.dtype == np.uint8
    assert (c[3] == c[4]).all() and (c[3] == c[6]).all() and tuple(c[3]) == (196, 196, 196)
    assert (c[0] == c[1]).all() and not (c[0] == c[2]).all() and not (c[0] == c[5]).all()


def test_triplet_segments_are_the_triangles_sides():
    pts = np.eye(3)
    seg = triplet_segments(pts, np.array([[0, 1, 2]]))
    assert seg.shape == (3, 2, 3)
    assert {tuple(map(tuple, s)) for s in seg} == {((1, 0, 0), (0, 1, 0)), ((0, 1, 0), (0, 0, 1)), ((0, 0, 1), (1, 0, 0))}
    assert len(triplet_segments(np.random.default_rng(0).random((50, 3)), np.arange(600).reshape(-1, 3) % 50, most=20)) == 60


# ----------------------------------------------------------------------------- scenes
def test_scene_of_a_query_has_its_cloud_slices_triplets_and_contacts(contacts_result):
    r = contacts_result
    sc = scene_of_result(r)
    assert sc.points.shape == np.asarray(r.trace.cloud.points).shape and sc.colours.shape == sc.points.shape
    assert {"right", "left"} <= set(sc.levels) and all(sc.levels[s] for s in ("right", "left"))
    in_slices = np.concatenate([i for s in sc.levels.values() for _, i in s])
    grey = np.ones(len(sc.points), bool)
    grey[in_slices] = False
    assert (sc.colours[grey] == 196).all() and not (sc.colours[in_slices] == 196).all(axis=1).any()
    assert sc.triplets["right"] and all(t.shape[1] == 3 for t in sc.triplets["right"].values())
    assert np.allclose(sc.contacts, r.grasp.points) and np.allclose(np.linalg.norm(sc.contact_normals, axis=1), 1)
    assert sc.axis_segment.shape == (2, 3)
    assert sc.q is None and sc.waypoints is None and sc.replay is None
    text = sc.summary()
    assert "rugbyball" in text and "ferrari_canny" in text and "IK" not in text


def test_a_result_file_is_shown_where_it_was_found(tmp_path, contacts_result):
    doc = contacts_result.to_json()
    f = tmp_path / "r.json"
    f.write_text(json.dumps(doc))
    sc = load_result_file(f)
    assert sc.name == "rugbyball" and sc.mesh is not None and sc.replay is None
    assert np.allclose(sc.contacts, [c["point"] for c in doc["grasp"]["contacts"]])
    # the mesh is where the file's pose puts it: the contacts lie on it
    d = np.abs(sc.mesh.nearest.signed_distance(sc.contacts))
    assert d.max() < 0.003
    moved = json.loads(json.dumps(doc))
    moved["object"]["pose"]["position"][2] += 0.5
    f2 = tmp_path / "moved.json"
    f2.write_text(json.dumps(moved))
    assert load_result_file(f2).mesh.bounds[0][2] == pytest.approx(sc.mesh.bounds[0][2] + 0.5)


@pytest.mark.parametrize("text, message", [
    ("{", "not JSON"), ('{"schema": "other"}', "not a grasp result"), ('{"schema": "toolkit.grasp/1"}', "not a complete"),
])
def test_a_bad_result_file_is_one_input_error(tmp_path, text, message):
    f = tmp_path / "bad.json"
    f.write_text(text)
    with pytest.raises(InputError, match=message):
        load_result_file(f)


@pytest.mark.parametrize("damage", ["no timings", "quality null", "three contacts"])
def test_a_damaged_result_file_is_one_input_error(tmp_path, contacts_result, damage):
    doc = contacts_result.to_json()
    if damage == "no timings":
        del doc["timings_ms"]
    elif damage == "quality null":
        doc["grasp"]["quality"]["value"] = None
    else:
        doc["grasp"]["contacts"] = doc["grasp"]["contacts"][:3]
    f = tmp_path / "damaged.json"
    f.write_text(json.dumps(doc))
    with pytest.raises(InputError, match="not a complete grasp result"):
        load_result_file(f)


def test_a_scaled_catalog_object_is_shown_at_its_size(tmp_path):
    """object.scale of a catalog object includes the catalog's own scale (the bunny's 0.18):
    the mesh is not scaled twice, and the contacts lie on it."""
    from toolkit import run_query

    for scale in (None, 1.2):
        r = run_query("bunny", seed=0, stages="contacts", scale=scale)
        f = tmp_path / "bunny.json"
        f.write_text(json.dumps(r.to_json()))
        sc = load_result_file(f)
        assert np.abs(sc.mesh.nearest.signed_distance(sc.contacts)).max() < 0.003, scale


def test_a_replay_beside_a_result_without_execution_is_not_shown(tmp_path, contacts_result):
    from toolkit.robot.physics import Replay

    f = tmp_path / "r.json"
    f.write_text(json.dumps(contacts_result.to_json()))
    save_replay(Replay(np.zeros(2), np.zeros((2, 44)), np.tile(np.eye(4), (2, 1, 1)), {"hold": 1.0}), tmp_path / "r_replay.npz")
    assert load_result_file(f).replay is None


def test_replay_files_round_trip(tmp_path):
    from toolkit.robot.physics import Replay

    T = np.tile(np.eye(4), (3, 1, 1))
    T[:, 2, 3] = [0.0, 0.05, 0.1]
    rp = Replay(np.array([0.0, 0.5, 1.0]), np.arange(6.0).reshape(3, 2), T, {"settle": 0.2, "lift": 1.0})
    back = load_replay(save_replay(rp, tmp_path / "x_replay.npz"))
    assert np.allclose(back.t, rp.t) and np.allclose(back.q, rp.q) and np.allclose(back.object_motion, T)
    assert back.phases == rp.phases and back.phase_at(0.1) == "settle" and back.phase_at(0.7) == "lift"
    (tmp_path / "junk_replay.npz").write_bytes(b"no")
    with pytest.raises(InputError, match="not a replay"):
        load_replay(tmp_path / "junk_replay.npz")


# ----------------------------------------------------------------------------- widgets
class _Gui:
    """Records the widgets asked for; each handle holds its initial value."""

    def __init__(self):
        self.made = []

    def _add(self, kind, label, **kw):
        h = SimpleNamespace(value=kw.get("initial_value"), kind=kind, label=label, kw=kw)
        self.made.append(h)
        return h

    def add_checkbox(self, label, **kw):
        return self._add("checkbox", label, **kw)

    def add_number(self, label, **kw):
        return self._add("number", label, **kw)

    def add_dropdown(self, label, **kw):
        return self._add("dropdown", label, **kw)

    def add_text(self, label, **kw):
        return self._add("text", label, **kw)


@pytest.mark.parametrize("family", sorted(FAMILIES))
def test_every_strategys_widgets_give_back_its_defaults(family):
    """For every registered strategy: one widget per parameter, and the values read back
    untouched validate to the strategy's default config."""
    reg = FAMILIES[family]
    for name in reg.names():
        cls = reg.get(name).Config
        gui = _Gui()
        ws = add_fields(gui, cls)
        assert [w.key for w in ws] == [k for k in cls.model_fields if k != "name"]
        cfg = reg.config(read_spec(name, ws))
        assert cfg == reg.config({"name": name}), (family, name)


def test_number_widgets_carry_the_fields_bounds_and_bad_values_are_config_errors():
    from toolkit.strategies import SAMPLER

    cls = SAMPLER.get("random").Config
    gui = _Gui()
    ws = {w.key: w for w in add_fields(gui, cls)}
    nmax = ws["nmax"]
    assert nmax.kind == "int" and nmax.handle.kind == "number"
    assert (nmax.handle.kw["min"], nmax.handle.kw["max"]) == bounds(cls.model_fields["nmax"])
    nmax.handle.value = -3
    with pytest.raises(ConfigError, match="sampler.nmax"):
        SAMPLER.config(read_spec("random", list(ws.values())), where="sampler")
    yaml_w = next((w for w in ws.values() if w.kind == "yaml"), None)
    if yaml_w is not None:
        yaml_w.handle.value = "[unclosed"
        with pytest.raises(ConfigError, match="not a YAML value"):
            read_spec("random", list(ws.values()))


# ----------------------------------------------------------------------------- results folders
def _results(tmp_path, rows):
    d = tmp_path / "results" / "mini"
    d.mkdir(parents=True)
    cols = ["object", "variant", "trial", "seed", "success", "failed_stage", "quality", "ik_error_m", "held", "t_total_ms"]
    with (d / "trials.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, cols)
        w.writeheader()
        for r in rows:
            w.writerow({c: r.get(c, "") for c in cols})
    from toolkit.pipeline import resolve_pipeline

    cfg = {"name": "mini", "stages": ["contacts"], "objects": [{"label": "rugbyball", "ref": "rugbyball", "kind": "catalog"}],
           "variants": [{"name": "a", "pipeline": resolve_pipeline().as_dict()}]}
    (d / "config.resolved.yaml").write_text(yaml.safe_dump(cfg))
    return d


def test_results_folder_filters_and_replays_a_trial(tmp_path):
    d = _results(tmp_path, [
        {"object": "rugbyball", "variant": "a", "trial": 0, "seed": 11, "success": "true", "quality": "0.05"},
        {"object": "rugbyball", "variant": "a", "trial": 1, "seed": 12, "success": "false", "failed_stage": "ik"},
        {"object": "wheel", "variant": "b", "trial": 0, "seed": 13, "success": "false", "failed_stage": "ik"},
    ])
    rf = ResultsFolder(d)
    assert rf.name == "mini" and rf.values("outcome") == ["success", "ik"] and rf.values("variant") == ["a", "b"]
    assert len(rf.filtered(outcome="ik")) == 2 and len(rf.filtered("rugbyball", "a", ALL)) == 2
    assert [r["seed"] for r in rf.filtered(obj="wheel")] == ["13"]
    assert "| rugbyball | a | 1 | ik |" in rf.table(rf.rows) and rf.table([]) == "*no trial matches*"
    t = rf.replay(rf.row("rugbyball / a / trial 1"))
    assert t.seed == 12 and t.stages == ("contacts",) and t.obj.label == "rugbyball" and t.variant == "a"
    with pytest.raises(InputError, match="no object 'wheel' or variant 'b'"):
        rf.replay(rf.row("wheel / b / trial 0"))
    with pytest.raises(InputError, match="no trial"):
        rf.row("nothing")


def test_a_damaged_results_folder_is_one_input_error_or_a_shown_row(tmp_path):
    d = _results(tmp_path, [{"object": "rugbyball", "variant": "a", "trial": 0, "seed": "x", "success": "true",
                             "ik_error_m": "n/a"}])
    rf = ResultsFolder(d)
    assert "n/a" in rf.table(rf.rows)  # shown as it is, not a crash
    with pytest.raises(InputError, match="cannot be run again"):
        rf.replay(rf.rows[0])
    (d / "config.resolved.yaml").write_text("- a list\n")
    with pytest.raises(InputError, match="expected a mapping"):
        ResultsFolder(d)


def test_drawing_from_several_threads_at_once_raises_nothing(contacts_result):
    """show() on the query thread while a checkbox and the sliders change on others."""
    import threading

    from toolkit.viewer import serve
    from toolkit.viewer.scene import scene_of_result

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    v = serve(None, port=port, robot=False)
    errors = []
    a = scene_of_result(contacts_result)
    b = scene_of_result(contacts_result)
    b.waypoints = np.zeros((3, 44))
    stop = threading.Event()

    def poke(fn):
        while not stop.is_set():
            try:
                fn()
            except Exception as e:  # noqa: BLE001 - every error is the finding
                errors.append(repr(e))

    threads = [threading.Thread(target=poke, args=(lambda: setattr(v.w_show_cones, "value", not v.w_show_cones.value),)),
               threading.Thread(target=poke, args=(lambda: setattr(v.w_path, "value", int(np.random.randint(0, 120))),))]
    try:
        for t in threads:
            t.start()
        for i in range(30):
            v.show(a if i % 2 else b)
    except Exception as e:  # noqa: BLE001
        errors.append(repr(e))
    finally:
        stop.set()
        for t in threads:
            t.join()
        v.close()
    assert not errors, errors[:3]


def test_targets_of_toolkit_view(tmp_path):
    assert target_of(None) is None and target_of("rugbyball") == "rugbyball"
    assert isinstance(target_of(str(_results(tmp_path, []))), ResultsFolder)
    with pytest.raises(InputError, match="not a results folder"):
        target_of(str(tmp_path))
    with pytest.raises(InputError, match="not a catalog object"):
        target_of("no_such_object")


def test_a_port_in_use_is_refused_before_the_server_starts():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen(1)
        port = s.getsockname()[1]
        with pytest.raises(InputError, match=f"--port {port}: 127.0.0.1:{port} is in use"):
            check_port("127.0.0.1", port)
        r = subprocess.run([sys.executable, "-m", "toolkit", "view", "rugbyball", "--port", str(port)],
                           capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and r.stderr.strip().count("\n") == 0 and "is in use" in r.stderr, r.stderr
    assert "Traceback" not in r.stderr and r.stdout == ""


def test_view_with_a_bad_target_or_port_exits_2_with_one_line(tmp_path):
    for args in (["view", str(tmp_path)], ["view", "rugbyball", "--port", "0"]):
        r = subprocess.run([sys.executable, "-m", "toolkit", *args], capture_output=True, text=True, timeout=120)
        assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr, r.stderr


def test_gui_without_a_display_is_one_line_and_exit_2():
    import os

    if not sys.platform.startswith("linux"):
        pytest.skip("a display is assumed off Linux")
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    for display, why in ((None, "DISPLAY is not set"), (":93", "DISPLAY=':93' does not answer")):
        e = env if display is None else {**env, "DISPLAY": display}
        r = subprocess.run([sys.executable, "-m", "toolkit", "grasp", "rugbyball", "--gui"], capture_output=True,
                           text=True, timeout=120, env=e)
        assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
        assert "--gui: no X display" in r.stderr and why in r.stderr, r.stderr


def test_show_puts_a_result_in_one_kept_viewer(contacts_result):
    import urllib.request

    import toolkit
    from toolkit.viewer import _SHOWN

    try:
        v = toolkit.show(contacts_result)
        v = _SHOWN["viewer"]  # in a notebook show() returns the IFrame of this viewer
        assert v.scene.name == "rugbyball" and np.allclose(v.scene.contacts, contacts_result.grasp.points)
        assert v.scene.mesh is not None and np.abs(v.scene.mesh.nearest.signed_distance(v.scene.contacts)).max() < 0.003
        with urllib.request.urlopen(v.url, timeout=10) as r:
            assert r.status == 200
        toolkit.show(contacts_result)
        assert _SHOWN["viewer"] is v  # the same server, the scene replaced
    finally:
        if "viewer" in _SHOWN:
            _SHOWN.pop("viewer").close()


def test_the_viewer_reports_bad_values_and_failed_queries_and_keeps_serving(tmp_path):
    """A parameter out of its bounds is the command line's one-line message in the status; a
    query that raises (an object too small for two hands) too; then a good query runs."""
    import trimesh

    from toolkit.viewer import serve

    small = tmp_path / "small_box.stl"
    trimesh.creation.box((0.05, 0.05, 0.05)).export(small)

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    v = serve(None, port=port, robot=False)
    try:
        _folder, dd, fields = v.families["sampler"]
        dd.value = "random"
        v._strategy_changed("sampler")
        nmax = next(f for f in v.families["sampler"][2] if f.key == "nmax")
        nmax.handle.value = -5
        assert v.run() is None
        assert v.w_status.content.startswith("**error**") and "sampler.nmax" in v.w_status.content
        assert "\n" not in v.w_status.content and not v.w_run.disabled
        nmax.handle.value = 50
        v.w_object.options = [str(small), *v.objects]
        v.w_object.value = str(small)  # 5 cm across: refused by the cloud stage
        v.run(stage="contacts").result(timeout=120)
        assert "**error**" in v.w_status.content and "two-hand grasp" in v.w_status.content, v.w_status.content
        assert not v.w_run.disabled
        v.w_object.value = "rugbyball"
        res = v.run(stage="contacts").result(timeout=120)
        assert res is not None and res.success and v.scene.name == "rugbyball" and v.queries == 2
        assert "success" in v.w_status.content
    finally:
        v.close()
