"""The web viewer (``toolkit view``): a viser server showing one query at a time, with the
controls to run queries and to open the trials of an experiment.

Threads: viser serves the page and runs the widgets' callbacks; queries run one at a time on
the viewer's own worker thread (a Run never blocks the page, and a second Run waits for the
first); the robot's meshes load on another thread at start, so the object and its contacts are
on screen before the robot is.  Every failure of a query is shown in the status line as the
command line's one-line message; the server keeps running.
"""

from __future__ import annotations

import threading
import time
import traceback
import typing
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ConfigError, InputError, ToolkitError
from ..robot.description import SIDES
from .scene import Scene, friction_cones, node_pose, path_frames, scene_of_result, triplet_segments
from .widgets import add_fields, read_spec

#: frames of a planned path's slider, and the playback rate (frames per second)
PATH_FRAMES = 120
PLAY_FPS = 30.0
HAND_RGB = {"right": (230, 40, 40), "left": (40, 110, 240)}
MESH_RGB = (215, 140, 50)
COMPLETED_RGB = (150, 150, 150)  # a contact on a point from shape completion: not observed
STAGE_CHOICES = ("contacts", "ik", "plan", "execute")
#: how long the robot's meshes wait for a first page before they load all the same (s)
ROBOT_DELAY_S = 3.0
#: then, once a page has connected, how long it has to draw the panel, object and contacts
#: before the robot's meshes load (s); sooner, they hold its first picture back
ROBOT_GRACE_S = 2.0
#: the camera's offset from what it looks at: in front of the robot, above and to its right
CAMERA_OFFSET_M = np.array([0.45, 0.9, 0.45])


class Viewer:
    """A running viewer on ``host:port``.  ``target``: what to show first -- an object name or
    file (its contacts are computed at once), a :class:`Scene`, or a
    :class:`~toolkit.viewer.results.ResultsFolder`; ``robot``: load and draw the robot; ``log``:
    called with a line as each query ends (``toolkit view`` writes it on stderr).  :meth:`close`
    stops it."""

    def __init__(self, host: str = "127.0.0.1", port: int = 8080, target: Any = None, *, robot: bool = True,
                 log=None, scale: float | None = None):
        import viser

        from ..catalog import catalog_names

        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        self.host, self.port = host, self.server.get_port()
        self.server.scene.set_up_direction("+z")
        self.pool = ThreadPoolExecutor(1, thread_name_prefix="toolkit-query")
        self.session = None
        self.scene: Scene | None = None
        self.nodes: dict[str, Any] = {}
        self.robot = None
        self.robot_q: np.ndarray | None = None  # where the robot is drawn (RobotModel joint order)
        self.robot_ready = threading.Event()
        self.queries = 0  # finished, for tests and notebooks
        self._closing = False
        self.log = log or (lambda line: None)
        self.t_start = time.perf_counter()
        self._playing: threading.Event | None = None
        # the scene is drawn from the query thread (show), viser's callback threads and the play
        # thread: one re-entrant lock (a widget's value setter runs its callbacks at once)
        self._lock = threading.RLock()
        self._pending = 0  # queries submitted and not finished
        self._motion: np.ndarray | None = None  # the object mesh's rigid motion now (None: as loaded)
        self._frames: np.ndarray | None = None  # the path's slider frames
        self.objects = catalog_names()
        self.scales: dict[str, float | None] = {}  # a file's --scale
        self.results = None
        self._client = threading.Event()  # a page has connected
        from .results import ResultsFolder

        shown = None  # the object the Query tab starts on: the target's
        if isinstance(target, ResultsFolder):
            self.results = target
        elif isinstance(target, Scene):
            self.scene = target
            shown = str(target.doc["object"]["source"])
        elif isinstance(target, str):
            shown = target
            self.scales[target] = scale
        if shown is not None and shown not in self.objects:
            self.objects = [shown, *self.objects]
        self._build_gui(shown)
        if self.scene is not None:
            self.show(self.scene)
        elif shown is not None:  # an object: its contacts first, the robot's meshes load after them
            self.run(stage="contacts")
        if robot:
            # on the query thread, after the first query, and once a page has its contacts (or
            # ROBOT_DELAY_S on): what was asked for first, the robot's meshes after it
            self.server.on_client_connect(lambda _c: self._client.set())
            self.pool.submit(self._load_robot)
        else:
            self.robot_ready.set()

    @property
    def url(self) -> str:
        host = "localhost" if self.host in ("0.0.0.0", "::") else self.host
        if ":" in host:  # an IPv6 literal
            host = f"[{host}]"
        return f"http://{host}:{self.port}/"

    def close(self) -> None:
        """Stop the server; a query still running is not waited for (nor its world closed)."""
        self._closing = True
        self._client.set()  # the robot's loader stops waiting for a page
        self.stop_playing()
        busy = self._pending > 0
        self.pool.shutdown(wait=not busy, cancel_futures=True)
        if self.session is not None and not busy:
            self.session.close()
            self.session = None
        self.server.stop()

    # ------------------------------------------------------------------ GUI
    def _build_gui(self, first_object: str | None) -> None:
        from ..objects import CloudConfig
        from ..pipeline import DEFAULTS
        from ..strategies import FAMILIES

        gui = self.server.gui
        gui.configure_theme(control_width="large")
        tabs = gui.add_tab_group()
        with tabs.add_tab("Query"):
            self.w_object = gui.add_dropdown("object", self.objects,
                                             initial_value=first_object or self.objects[0])
            self.w_seed = gui.add_number("seed", 0, min=0, step=1)
            self.w_stage = gui.add_dropdown("stage", STAGE_CHOICES, initial_value="execute",
                                            hint="run up to and including this stage")
            self.w_run = gui.add_button("Run")
            self.w_status = gui.add_markdown("*ready*")
            self.families: dict[str, tuple[Any, Any, list]] = {}
            with gui.add_folder("cloud", expand_by_default=False):
                kinds = typing.get_args(CloudConfig.model_fields["name"].annotation)
                self.w_cloud = gui.add_dropdown("kind", kinds, initial_value=CloudConfig.model_fields["name"].default,
                                                hint=CloudConfig.model_fields["name"].description)
                self.cloud_fields = add_fields(gui, CloudConfig)
            for fam, reg in FAMILIES.items():
                default = DEFAULTS.get(fam, {}).get("name") or reg.names()[0]
                with gui.add_folder(fam, expand_by_default=False) as folder:
                    dd = gui.add_dropdown("strategy", reg.names(), initial_value=default)
                    self.families[fam] = (folder, dd, add_fields(gui, reg.get(default).Config))
                dd.on_update(lambda _e, fam=fam: self._strategy_changed(fam))
        self.w_run.on_click(lambda _e: self.run())
        with tabs.add_tab("Scene"):
            self.w_summary = gui.add_markdown("*no query yet*")
            self.w_show_mesh = gui.add_checkbox("mesh", True)
            self.w_show_cloud = gui.add_checkbox("cloud (slice colours)", True)
            self.w_show_normals = gui.add_checkbox("cloud normals", False)
            self.w_show_cones = gui.add_checkbox("friction cones", True)
            self.w_show_robot = gui.add_checkbox("robot", True)
            self.w_level = gui.add_slider("triplets of level", -1, 20, 1, -1, hint="-1: none; the triplets sampled at this slice level")
            self.w_levels_note = gui.add_markdown("")
            for w in (self.w_show_mesh, self.w_show_cloud, self.w_show_normals, self.w_show_cones, self.w_level):
                w.on_update(lambda _e: self._redraw())
            self.w_show_robot.on_update(lambda _e: self._robot_visible())
            gui.add_markdown("**Path** (home to grasp)")
            self.w_path = gui.add_slider("path", 0, PATH_FRAMES - 1, 1, PATH_FRAMES - 1, disabled=True)
            self.w_path_play = gui.add_button("Play path", disabled=True)
            gui.add_markdown("**Execution** (physics)")
            self.w_exec = gui.add_slider("execution", 0, 1, 1, 0, disabled=True)
            self.w_exec_play = gui.add_button("Play execution", disabled=True)
            self.w_phase = gui.add_markdown("")
        self.w_path.on_update(lambda _e: self._path_to(int(self.w_path.value)))
        self.w_exec.on_update(lambda _e: self._exec_to(int(self.w_exec.value)))
        self.w_path_play.on_click(lambda _e: self._play(self.w_path, PATH_FRAMES))
        self.w_exec_play.on_click(lambda _e: self._play(self.w_exec, self._n_replay()))
        if self.results is not None:
            self._build_results_tab(tabs)

    def _strategy_changed(self, fam: str) -> None:
        from ..strategies import FAMILIES

        with self._lock:
            folder, dd, fields = self.families[fam]
            for f in fields:
                f.handle.remove()
            with folder:
                fields = add_fields(self.server.gui, FAMILIES[fam].get(dd.value).Config)
            self.families[fam] = (folder, dd, fields)

    def _build_results_tab(self, tabs) -> None:
        from .results import ALL

        rf, gui = self.results, self.server.gui
        with tabs.add_tab("Experiment"):
            gui.add_markdown(f"**{rf.name}**: {len(rf.rows)} trials ({rf.path})")
            self.w_f_object = gui.add_dropdown("object", [ALL, *rf.values("object")], initial_value=ALL)
            self.w_f_variant = gui.add_dropdown("variant", [ALL, *rf.values("variant")], initial_value=ALL)
            self.w_f_outcome = gui.add_dropdown("outcome", [ALL, *rf.values("outcome")], initial_value=ALL)
            keys = [rf.key(r) for r in rf.rows] or ["(none)"]
            self.w_trial = gui.add_dropdown("trial", keys, initial_value=keys[0])
            self.w_replay = gui.add_button("Replay trial", disabled=not rf.rows)
            self.w_table = gui.add_markdown(rf.table(rf.rows))
            if rf.plots:
                self.w_plot = gui.add_dropdown("plot", [p.name for p in rf.plots], initial_value=rf.plots[0].name)
                self.w_plot_image = gui.add_image(_read_png(rf.plots[0]), label=rf.plots[0].name)
                self.w_plot.on_update(lambda _e: self._show_plot())
        for w in (self.w_f_object, self.w_f_variant, self.w_f_outcome):
            w.on_update(lambda _e: self._filter())
        self.w_replay.on_click(lambda _e: self.replay_trial(self.w_trial.value))

    def _filter(self) -> None:
        rf = self.results
        rows = rf.filtered(self.w_f_object.value, self.w_f_variant.value, self.w_f_outcome.value)
        self.w_table.content = rf.table(rows)
        keys = [rf.key(r) for r in rows] or ["(none)"]
        self.w_trial.options = keys
        self.w_trial.value = keys[0]
        self.w_replay.disabled = not rows

    def _show_plot(self) -> None:
        p = self.results.path / self.w_plot.value
        self.w_plot_image.image = _read_png(p)
        self.w_plot_image.label = p.name

    # ------------------------------------------------------------------ queries
    def status(self, text: str) -> None:
        self.w_status.content = text

    def pipeline_spec(self) -> dict[str, Any]:
        """The pipeline block the widgets describe (raises ConfigError for a bad value)."""
        raw: dict[str, Any] = {"cloud": read_spec(self.w_cloud.value, self.cloud_fields)}
        for fam, (_folder, dd, fields) in self.families.items():
            raw[fam] = read_spec(dd.value, fields)
        return raw

    def run(self, stage: str | None = None):
        """Run the query the widgets describe on the worker thread (returns its future)."""
        from ..pipeline import resolve_pipeline, stages_upto

        try:
            pipe = resolve_pipeline(self.pipeline_spec(), validate_robot=True)
            stages = stages_upto(stage or self.w_stage.value)
        except (ConfigError, InputError) as e:
            self.status(f"**error**: {e}")
            return None
        name, seed = str(self.w_object.value), int(self.w_seed.value)
        return self._submit(lambda: self._load(name), pipe, seed, stages, f"{name}, seed {seed}")

    def replay_trial(self, key: str):
        """Run a trial of the results folder again: the same object, pipeline, seed and stages."""
        from ..pipeline import resolve_pipeline

        try:
            t = self.results.replay(self.results.row(key))
            pipe = resolve_pipeline(t.pipeline, where=f"variant {t.variant}", validate_robot=True)
        except ToolkitError as e:
            self.status(f"**error**: {e}")
            return None
        return self._submit(t.obj.load, pipe, t.seed, t.stages, key)

    def _load(self, name: str):
        from ..objects import load_object
        from ..robot.description import default_description

        return load_object(name, scale=self.scales.get(name), position=default_description().object_position)

    def _submit(self, load, pipe, seed: int, stages: tuple[str, ...], what: str):
        with self._lock:
            self._pending += 1
            self._buttons(False)
        self.status(f"*running {what}, up to {stages[-1]}...*")
        return self.pool.submit(self._query, load, pipe, seed, stages, what)

    def _buttons(self, enabled: bool) -> None:
        """Run (and Replay trial) while no query is running or waiting."""
        self.w_run.disabled = not enabled
        if self.results is not None:
            self.w_replay.disabled = not enabled or not self.results.rows

    def _query(self, load, pipe, seed: int, stages, what: str):
        from ..query import run_query
        from ..stages.session import Session

        t0 = time.perf_counter()
        try:
            obj = load()
            session = None
            if len(stages) > 1 and obj.mesh is not None:
                if self.session is None:
                    self.session = Session()
                session = self.session
            res = run_query(obj, pipe, seed=seed, stages=stages, session=session,
                            progress=lambda line: self.status(f"*{what}*: {line}"))
            self.show(scene_of_result(res, obj.mesh if obj.mesh is not None else res.model_mesh))
            verdict = "success" if res.success else f"failed at {res.failed_stage}"
            self.status(f"**{what}**: {verdict} ({(time.perf_counter() - t0):.1f} s)")
            self.log(f"{what}, up to {stages[-1]}: {verdict} in {time.perf_counter() - t0:.2f} s "
                     f"(shown {time.perf_counter() - self.t_start:.2f} s after the viewer started)")
            return res
        except (ToolkitError, ValueError) as e:
            self.status(f"**error**: {e}")
            self.log(f"{what}: error: {e}")
        except Exception as e:  # the server must outlive any query
            self.status(f"**error**: {type(e).__name__}: {e}")
            self.log(f"{what}: error: {type(e).__name__}: {e}")
            traceback.print_exc()
        finally:
            with self._lock:
                self.queries += 1
                self._pending -= 1
                if self._pending == 0:
                    self._buttons(True)
        return None

    # ------------------------------------------------------------------ drawing
    def show(self, scene: Scene) -> None:
        """Draw ``scene`` (replacing the last one) and point the camera at it."""
        self.stop_playing()
        with self._lock:
            self.scene = scene
            self._motion = None  # the object where it was loaded
            self.w_summary.content = scene.summary()
            self._redraw()
            self._aim(self._centre())
            top = max([lv for side in scene.levels.values() for lv, _ in side], default=0)
            self.w_level.max = max(top, 1)
            self.w_level.value = min(int(self.w_level.value), top)
            sampled = {s: sorted(t) for s, t in scene.triplets.items() if t}
            self.w_levels_note.content = "" if not sampled else "triplets sampled at levels " + "; ".join(
                f"{s} {', '.join(map(str, lv))}" for s, lv in sampled.items())
            self.w_path.disabled = self.w_path_play.disabled = scene.waypoints is None
            n = self._n_replay()
            self.w_exec.disabled = self.w_exec_play.disabled = n == 0
            self._frames = None  # no path callback while the execution slider is reset
            if n:
                self.w_exec.max = n - 1
                self.w_exec.value = 0
            self.w_phase.content = "" if n == 0 else self._phase_text(0)
            self._frames = None if scene.waypoints is None else path_frames(scene.waypoints, PATH_FRAMES)
            if self._frames is not None:
                self.w_path.value = PATH_FRAMES - 1
            self._set_motion(None)  # the scene as found: the object where it was loaded, the robot at the grasp
            self._robot_to(scene.q)

    def _aim(self, c: np.ndarray) -> None:
        """Look at ``c`` from the front of the robot (the robot faces +y), above and to its right:
        for clients that come later and for those already there."""
        eye = tuple(c + CAMERA_OFFSET_M)
        # position first: setting it moves look_at by the same offset
        self.server.initial_camera.position = eye
        self.server.initial_camera.look_at = tuple(c)
        for client in self.server.get_clients().values():
            with client.atomic():
                client.camera.position = eye
                client.camera.look_at = tuple(c)

    def _centre(self) -> np.ndarray:
        s = self.scene
        if s.points is not None and len(s.points):
            return s.points.mean(axis=0)
        if s.mesh is not None:
            return np.asarray(s.mesh.bounds).mean(axis=0)
        return np.zeros(3)

    def _node(self, name: str, make=None) -> None:
        """Replace the scene node ``name`` by ``make()`` (None: remove it).  The old node goes
        first: a new node of the same path would take its place, and removing the old handle then
        would remove the new one."""
        old = self.nodes.pop(name, None)
        if old is not None:
            old.remove()
        if make is not None:
            self.nodes[name] = make()

    def _redraw(self) -> None:
        with self._lock:
            self._redraw_locked()
            self._set_motion(self._motion)  # a redrawn mesh where the execution slider has it

    def _set_motion(self, T: np.ndarray | None) -> None:
        """The object's mesh moved by the rigid motion ``T`` (None: where it was loaded)."""
        self._motion = T
        node = self.nodes.get("mesh")
        if node is not None:
            node.wxyz, node.position = ((1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0)) if T is None else node_pose(T)

    def _redraw_locked(self) -> None:
        s, sc = self.scene, self.server.scene
        if s is None:
            return
        size = s.size
        self._node("mesh", None if s.mesh is None or not self.w_show_mesh.value else lambda: sc.add_mesh_simple(
            "/query/mesh", np.asarray(s.mesh.vertices, np.float32), np.asarray(s.mesh.faces, np.uint32),
            color=MESH_RGB, opacity=0.55 if self.w_show_cloud.value and s.points is not None else 1.0))
        show_cloud = s.points is not None and self.w_show_cloud.value
        self._node("cloud", None if not show_cloud else lambda: sc.add_point_cloud(
            "/query/cloud", s.points.astype(np.float32), s.colours, point_size=0.004, point_shape="circle"))
        seg = None
        if s.points is not None and s.normals is not None and self.w_show_normals.value:
            k = np.arange(0, len(s.points), max(1, len(s.points) // 1500))
            seg = np.stack([s.points[k], s.points[k] + 0.03 * s.normals[k]], axis=1).astype(np.float32)
        self._node("normals", None if seg is None else lambda: sc.add_line_segments(
            "/query/normals", seg, (90, 90, 90), thickness=1.0, thickness_units="screen"))
        self._node("axis", None if s.axis_segment is None else lambda: sc.add_line_segments(
            "/query/axis", s.axis_segment[None].astype(np.float32), (30, 30, 30), thickness=3.0, thickness_units="screen"))
        self._draw_triplets()
        self._draw_contacts(size)

    def _draw_triplets(self) -> None:
        s, level = self.scene, int(self.w_level.value)
        for side in SIDES:
            tri = s.triplets.get(side, {}).get(level) if level >= 0 and s.points is not None else None
            make = None
            if tri is not None and len(tri):
                seg = triplet_segments(s.points, tri).astype(np.float32)
                make = lambda seg=seg, side=side: self.server.scene.add_line_segments(  # noqa: E731
                    f"/query/triplets_{side}", seg, HAND_RGB[side], thickness=1.0, thickness_units="screen")
            self._node(f"triplets_{side}", make)

    def _draw_contacts(self, size: float) -> None:
        s, sc = self.scene, self.server.scene
        for i in range(len(s.contact_labels)):
            self._node(f"contact{i}")
            self._node(f"label{i}")
        self._node("contact_normals")
        self._node("cones")
        if s.contacts is None:
            return
        arrow = float(np.clip(0.15 * size, 0.03, 0.08))
        for i, label in enumerate(s.contact_labels):
            side, p, n = label.split()[0], s.contacts[i], s.contact_normals[i]
            rgb = COMPLETED_RGB if label.endswith("(completed)") else HAND_RGB[side]
            self._node(f"contact{i}", lambda i=i, rgb=rgb, p=p: sc.add_icosphere(
                f"/query/contacts/{i}", radius=0.006, color=rgb, position=tuple(p)))
            self._node(f"label{i}", lambda i=i, label=label, p=p, n=n: sc.add_label(
                f"/query/labels/{i}", label, position=tuple(p + 1.1 * arrow * n)))
        seg = np.stack([s.contacts, s.contacts + arrow * s.contact_normals], axis=1).astype(np.float32)
        self._node("contact_normals", lambda: sc.add_line_segments(
            "/query/contact_normals", seg, (20, 20, 20), thickness=3.0, thickness_units="screen"))
        if self.w_show_cones.value:
            cones = friction_cones(s.contacts, s.contact_normals, s.mu, 0.6 * arrow)
            self._node("cones", lambda: sc.add_mesh_simple(
                "/query/cones", np.asarray(cones.vertices, np.float32), np.asarray(cones.faces, np.uint32),
                color=(250, 200, 40), opacity=0.45, side="double"))

    # ------------------------------------------------------------------ robot
    def _load_robot(self) -> None:
        if self._client.wait(ROBOT_DELAY_S):
            time.sleep(ROBOT_GRACE_S)  # the new page draws its panel, object and contacts first
        if self._closing:
            self.robot_ready.set()
            return
        try:
            import yourdfpy
            from viser.extras import ViserUrdf

            from ..robot.urdf import load_robot_model, resolved_urdf

            u = yourdfpy.URDF.load(str(resolved_urdf()), load_meshes=True, build_scene_graph=True)
            robot = ViserUrdf(self.server, u, root_node_name="/robot")
            names = list(robot.get_actuated_joint_names())
            model = load_robot_model()
            self._home = np.asarray(model.home, float)
            self._model_names = list(model.joint_names)
            self._order = np.array([self._model_names.index(n) for n in names])
            self.robot = robot
        except Exception as e:  # the viewer works without the robot
            self.status(f"**robot not shown**: {type(e).__name__}: {e}")
        try:
            with self._lock:
                self._robot_visible()
                self._robot_to(None if self.scene is None else self.scene.q)
        finally:
            self.robot_ready.set()

    def _robot_visible(self) -> None:
        with self._lock:
            if self.robot is not None:
                self.robot.show_visual = bool(self.w_show_robot.value)

    def _robot_to(self, q: np.ndarray | None) -> None:
        """Put the robot at ``q`` (the scene's joint order; None: home)."""
        if self.robot is None:
            return
        s = self.scene
        if q is None:
            q = self._home
        elif s is not None and s.joint_names is not None and s.joint_names != self._model_names:
            q = np.asarray([q[s.joint_names.index(n)] for n in self._model_names])
        self.robot_q = np.asarray(q, float)
        with self.server.atomic():  # every link's pose in one message
            self.robot.update_cfg(self.robot_q[self._order])

    # ------------------------------------------------------------------ path and replay
    def _path_to(self, k: int) -> None:
        with self._lock:
            if self._frames is not None:
                self._robot_to(self._frames[min(k, len(self._frames) - 1)])
                self._set_motion(None)  # the path is planned with the object where it was loaded

    def _n_replay(self) -> int:
        s = self.scene
        return 0 if s is None or s.replay is None else len(s.replay.t)

    def _phase_text(self, k: int) -> str:
        rp = self.scene.replay
        t = float(rp.t[k])
        return f"t = {t:.2f} s, phase **{rp.phase_at(t)}**"

    def _exec_to(self, k: int) -> None:
        with self._lock:
            s = self.scene
            if s is None or s.replay is None or not len(s.replay.t):
                return
            k = min(max(k, 0), len(s.replay.t) - 1)
            self._robot_to(s.replay.q[k])
            self._set_motion(s.replay.object_motion[k])
            self.w_phase.content = self._phase_text(k)

    def _play(self, slider, n: int) -> None:
        if self._playing is not None:  # a second press stops the playback
            self.stop_playing()
            return
        stop = self._playing = threading.Event()

        def loop():
            try:
                for k in range(n):
                    if stop.is_set():
                        return
                    t = time.perf_counter()
                    slider.value = k
                    stop.wait(max(0.0, 1.0 / PLAY_FPS - (time.perf_counter() - t)))
            finally:
                if self._playing is stop:
                    self._playing = None

        threading.Thread(target=loop, name="toolkit-play", daemon=True).start()

    def stop_playing(self) -> None:
        if self._playing is not None:
            self._playing.set()
            self._playing = None


def _read_png(path: Path) -> np.ndarray:
    import imageio.v3 as iio

    img = iio.imread(path)
    return img[..., :3] if img.ndim == 3 else img
