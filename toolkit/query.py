"""One bimanual grasp query: Algorithm 1 with Algorithm 3's loop over the robot stages.

:func:`run_query` is the task; the stages (:mod:`toolkit.stages`) judge candidates and never
call one another.  The loop, in order:

1. the contact stage makes the cloud, the approach axes and, per axis, the slices and the
   triplets, and yields right/left pairs in force closure (for each of the sampler's passes);
2. each pair is a candidate for IK; a hand whose IK fails is reported to the search, which then
   skips that triplet and its neighbours (``search.ik_exclusion_radius_m``);
3. with stage execute, an IK solution whose holding margin fails the metric's thresholds
   (:mod:`toolkit.stages.holding`) is refused and the search goes on
   (``search.screen_holding``); it is never executed unless ``search.execute_unholdable``
   (then it is kept, and after ``screen_max_skips`` refusals the screen is off);
4. the solution is planned; when no path is found, other IK solutions of the same contacts
   are planned (``search.ik_alternatives`` per hand) before the search moves on;
5. a planned grasp is executed, and its verdict ends the query (the lift is the test of the
   planned grasp, not a filter on candidates); with ``search.rank_holdable`` k > 1 the search
   first collects k solutions that pass the holding screen, then plans them by margin,
   largest first;
6. with ``execute_unholdable``, when the search ends without an execution, the refused
   solutions are planned by their margin, largest first, and the first with a path is
   executed.

Every IK solution reported has its holding margin in the result (``grasp.holding``).

The query is the only writer of the :class:`~toolkit.result.GraspResult`: its records, timings,
counts and notes.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from .contacts.search import SearchCounts, TripletExclusion
from .objects import LoadedObject, load_object, sensor_radius
from .pipeline import FAIL_ORDER, Pipeline, resolve_pipeline, stages_upto
from .result import GraspResult, SearchTrace, Timings
from .robot.description import FINGERS, SIDES, RobotDescription, default_description
from .stages.contacts import ContactStage

COUNT_KEYS = ("slices_right", "slices_left", "triplets_right", "triplets_left", "pairs_tested", "fc_pairs", "ik_calls")


def run_query(
    obj: LoadedObject | str,
    pipeline: Pipeline | None = None,
    seed: int = 0,
    stages: tuple[str, ...] | str = "execute",
    description: RobotDescription | None = None,
    scale: float | None = None,
    record: bool = False,
    session=None,
    progress: Callable[[str], None] | None = None,
) -> GraspResult:
    """One bimanual grasp query on ``obj`` (a LoadedObject, or a catalog name or file).

    ``stages``: the deepest stage (``"contacts" | "ik" | "plan" | "execute"``; by default
    ``execute``, as for ``toolkit grasp``) or the tuple of stages; ``record``: render frames of
    the execution (``result.frames``); ``session``: a :class:`~toolkit.stages.Session` to run the
    robot stages in (its world is kept for the next query); without one, a session is made for
    this query and closed at its end; ``progress``: called with a short line (elapsed seconds
    first) as each stage is first passed and, at most once a second, as candidates go to IK."""
    t_start = time.perf_counter()
    pipeline = pipeline or resolve_pipeline()
    stages = stages_upto(stages) if isinstance(stages, str) else tuple(stages)
    description = description or default_description()
    if isinstance(obj, str):
        obj = load_object(obj, scale=scale, position=description.object_position)
    q = _Query(obj, pipeline, seed, stages, description, record, session, t_start, progress)
    try:
        q.search()
    finally:
        q.finish()
    q.result.timings.total = (time.perf_counter() - t_start) * 1e3
    return q.result


class _Query:
    """The state of one query's loop; every write to the result happens here."""

    def __init__(self, obj: LoadedObject, pipeline: Pipeline, seed: int, stages: tuple[str, ...],
                 description: RobotDescription, record: bool, session, t_start: float, progress=None):
        self.t_start = t_start  # the search's deadline counts from here
        self.progress, self.last_said, self.tried = progress, -1.0, 0
        self.obj, self.pipeline, self.seed, self.stages = obj, pipeline, int(seed), stages
        self.result = GraspResult.start(obj, seed, stages)
        self.result.timings = Timings()
        self.counts = dict.fromkeys(COUNT_KEYS, 0)
        self.deepest = -1  # index into FAIL_ORDER of the deepest stage passed
        self.goal = FAIL_ORDER.index(_last_fail_stage(stages))
        self.search_cfg = pipeline.search
        robot = len(stages) > 1
        self.contacts = ContactStage(pipeline, description, obj.friction, robot)
        self.mu = self.contacts.metric.mu  # the friction the planner assumes
        self.session = None
        self.own_session = False
        self.ik = self.plan = self.execute = self.hold = self.margins = None
        self.stop = False  # a grasp was executed: its verdict ends the query
        self.unheld = 0  # IK solutions the holding screen refused
        self.refused_pairs = 0  # force-closure pairs its contact bound refused before IK
        self.plans_tried = 0
        self.fallbacks: list = []  # (-margin, order, candidate) of each refused solution
        self.ranked: list = []  # (-margin, order, candidate, axis, trace) of solutions that passed, to rank
        self.enough = False  # search.rank_holdable solutions passed: the search ends, they are planned
        self.exclusion: TripletExclusion | None = None
        self.sc = SearchCounts()
        self.frames: list = []  # of the execution, with record
        self.record = record
        self.pending_session = None  # a cloud's: begun once the cloud has its collision model
        if robot:
            self._robot_stages(pipeline, stages)
            if session is None:
                from .stages.session import Session

                session, self.own_session = Session(visuals=record), True
            if obj.mesh is None:
                self.pending_session = session
            else:
                self.begin(session, obj)

    def begin(self, session, obj: LoadedObject) -> None:
        """Start the robot stages' session on ``obj`` (its mesh the collision and physics model)."""
        self.say("the robot's world and the object's collision model", force=True)
        self.session = session.begin(obj, self.seed, record=self.record)
        self.ik.warm_up(self.session)

    def reconstruct(self) -> None:
        """A cloud object with robot stages: its collision and physics model from the whole
        cloud (``pipeline.reconstruction``), then the session on it."""
        from dataclasses import replace

        t = time.perf_counter()
        strategy = self.pipeline.build("reconstruction")
        pts, normals = self.contacts.whole_cloud
        mesh = strategy.build(pts, normals, self.obj.source)
        self.result.model = strategy.strategy_name
        self.result.model_mesh = mesh
        self.result.timings.cloud += (time.perf_counter() - t) * 1e3
        self.result.notes["model"] = (f"collision and physics model: {strategy.strategy_name} of the {len(pts)} points "
                                      f"({len(mesh.faces)} faces, {(time.perf_counter() - t) * 1e3:.0f} ms)")
        self.begin(self.pending_session, replace(self.obj, mesh=mesh))

    def _robot_stages(self, pipeline: Pipeline, stages: tuple[str, ...]) -> None:
        from .stages.execute import ExecuteStage
        from .stages.holding import HoldingScreen
        from .stages.ik import IKStage
        from .stages.plan import PlanStage
        from .contacts.metric import holding_requirement

        self.ik = IKStage(pipeline.build("ik"))
        self.plan = PlanStage(pipeline.build("planner")) if "plan" in stages else None
        controller = pipeline.build("controller")
        self.margins = HoldingScreen(holding_requirement(self.contacts.metric), controller.finger_torque_limit_nm(), self.mu)
        if "execute" in stages:
            self.execute = ExecuteStage(controller, self.mu)
            if self.search_cfg.screen_holding:
                self.hold = self.margins

    # ------------------------------------------------------------------ bookkeeping
    def passed(self, stage: str) -> None:
        k = FAIL_ORDER.index(stage)
        if k > self.deepest:
            self.say(f"{stage.replace('_', ' ')}: passed", force=True)
        self.deepest = max(self.deepest, k)

    def say(self, what: str, force: bool = False) -> None:
        """Tell ``progress`` where the query is (at most once a second unless ``force``)."""
        if self.progress is None:
            return
        t = time.perf_counter() - self.t_start
        if force or t - self.last_said >= 1.0:
            self.last_said = t
            self.progress(f"{t:6.1f} s  {what}")

    def done(self) -> bool:
        return self.deepest >= self.goal or self.stop

    def report(self, grasp, axis, trace) -> None:
        self.result.grasp, self.result.approach_axis, self.result.trace = grasp, axis, trace

    # ------------------------------------------------------------------ Algorithm 1
    def search(self) -> None:
        res, timings, counts = self.result, self.result.timings, self.counts
        ss = np.random.SeedSequence(self.seed)
        rng_cloud, rng_sampler = (np.random.default_rng(s) for s in ss.spawn(2))
        td: dict[str, float] = {}
        cloud = self.contacts.cloud(self.obj, rng_cloud, td)
        timings.cloud, timings.normals = td["cloud"], td["normals"]
        res.n_points = len(cloud)
        res.completed = self.contacts.completed
        if self.contacts.crease_dropped:
            cc = self.pipeline.cloud
            res.notes["cloud"] = (
                f"{self.contacts.crease_dropped} sample(s) within {self.contacts.crease_radius_m * 1e3:.0f} mm of a "
                f"crease sharper than {cc.crease_angle_deg:g} deg are not searched"
            )
        if self.contacts.unreliable_dropped:
            cc = self.pipeline.cloud
            res.notes["normals"] = (
                f"{self.contacts.unreliable_dropped} of {len(self.contacts.whole_cloud[0])} point(s) are not searched: "
                f"their normal fit over {sensor_radius(self.obj, cc) * 1e3:.0f} mm has a surface variation above "
                f"{cc.max_surface_variation:g} (an edge, a corner or noise)"
            )
        self.passed("cloud")
        if self.pending_session is not None:
            self.reconstruct()
        robot = self.session is not None
        if robot:
            self.exclusion = TripletExclusion(cloud.points, float(self.search_cfg.ik_exclusion_radius_m))

        t = time.perf_counter()
        ap = self.contacts.axes(cloud)
        timings.approach = (time.perf_counter() - t) * 1e3
        self.passed("approach")

        sc = self.sc
        deadline = self.t_start + self.search_cfg.time_budget_s
        max_candidates = self.search_cfg.max_candidates
        max_refused = self.search_cfg.max_refused_pairs
        for i_pass, sampler in enumerate(self.contacts.passes):
            n_candidates = 0  # each pass has the candidate budget
            refused0 = self.refused_pairs

            def used_up() -> bool:
                return n_candidates >= max_candidates or self.refused_pairs - refused0 >= max_refused

            if i_pass and robot:
                self.exclusion.new_pass()
            for axis in ap.axes:
                if res.approach_axis is None:
                    res.approach_axis = axis
                t = time.perf_counter()
                sets = self.contacts.slices(cloud, axis, ap.origin)
                timings.slicing += (time.perf_counter() - t) * 1e3
                nonempty = {s: [x for x in sets[s].slices if len(x.indices) > 0] for s in sets}
                counts["slices_right"] += len(nonempty["right"])
                counts["slices_left"] += len(nonempty["left"])
                if not nonempty["right"] or not nonempty["left"]:
                    continue
                self.passed("slicing")
                r_dir = self.contacts.robot_direction(ap.origin, axis)
                trip = self.contacts.triplets(cloud, sets, sampler, r_dir, rng_sampler)
                s_before = sc.search_s
                gen = self.contacts.candidates(cloud, trip, axis, sc, deadline, self.exclusion)
                trace = SearchTrace(cloud, axis, ap.origin, r_dir, sets, trip)
                if res.trace is None or res.grasp is None:
                    res.trace = trace
                for grasp in gen:
                    self.passed("force_closure")
                    if res.grasp is None or not robot:
                        self.report(grasp, axis, trace)
                    if not robot:
                        break
                    refused = self.refused_pairs
                    ok = self.try_candidate(grasp, axis, trace)
                    n_candidates += self.refused_pairs == refused  # a pair refused before IK was not handed on
                    if ok or self.stop:  # report the grasp that was executed, held or not
                        self.report(grasp, axis, trace)
                        break
                    if used_up() or self.enough:
                        break
                timings.triplets += (trip["right"].elapsed_s + trip["left"].elapsed_s) * 1e3
                timings.grasp_search += (sc.search_s - s_before) * 1e3
                nr, nl = trip["right"].n_triplets, trip["left"].n_triplets
                counts["triplets_right"] += nr
                counts["triplets_left"] += nl
                if nr and nl:
                    self.passed("triplets")
                if self.done() or self.enough or used_up() or time.perf_counter() > deadline:
                    break
            if self.done() or self.enough or time.perf_counter() > deadline:
                break
        if robot and self.ranked and not self.stop:
            self.try_ranked()
        if robot and self.deepest < self.goal:
            fallback = self.try_fallback()
            if fallback is not None:
                res.grasp, res.approach_axis = fallback, fallback.axis
        if self.margins is not None and res.ik is not None and res.ik["success"]:
            res.holding = self.margins.margin(np.asarray(res.ik["q"]), self.session).to_json()

    def finish(self) -> None:
        res = self.result
        res.frames = self.frames
        if res.grasp is not None and res.completed is not None:
            k = int(res.completed[np.asarray(res.grasp.cloud_indices, dtype=np.int64)].sum())
            if k:
                res.notes["contacts"] = (f"{k} of 6 contacts lie on completed (mirrored) points, not on observed "
                                         "surface (cloud.complete: none searches what was seen)")
        if self.own_session:
            self.session.close()
        self.counts["pairs_tested"], self.counts["fc_pairs"] = self.sc.pairs_tested, self.sc.fc_pairs
        res.counts = self.counts
        res.success = self.deepest >= self.goal
        res.failed_stage = None if res.success else FAIL_ORDER[min(self.deepest + 1, len(FAIL_ORDER) - 1)]
        if not res.success and (self.unheld or self.refused_pairs) and not self.plans_tried and res.execution is None:
            res.failed_stage = "execution"  # grasps were found; none would hold, none was executed

    # ------------------------------------------------------------------ Algorithm 3
    def try_candidate(self, grasp, axis=None, trace=None) -> bool:
        """IK, the holding screen, planning (and execution) of one force-closure pair (found
        along ``axis``, its search ``trace``: what a ranked solution is reported with)."""
        from .stages.outcome import Candidate

        res, timings = self.result, self.result.timings
        if self.refuse_before_ik(grasp):
            return False
        self.tried += 1
        self.say(f"IK on force-closure candidate {self.tried} ({self.counts['ik_calls']} IK calls so far)")
        t = time.perf_counter()
        out = self.ik.run(Candidate(grasp), self.session)
        timings.ik += (time.perf_counter() - t) * 1e3
        self.counts["ik_calls"] += out.side_solves
        if out.failed_side is not None and out.failed_fresh:
            k = SIDES.index(out.failed_side)
            self.exclusion.add(out.failed_side, grasp.cloud_indices[3 * k : 3 * k + 3], grasp.points[3 * k : 3 * k + 3])
        prev = res.ik
        if out.ok or prev is None or (not prev["success"] and out.max_error_m < prev["max_error_m"]):
            res.ik = self.ik_record(out)
            if out.ok:
                res.notes.pop("ik", None)
            else:
                res.notes["ik"] = out.reason
        if not out.ok:
            return False
        self.passed("ik")
        if self.plan is None:
            return True
        cand = Candidate(grasp).with_ik(out)
        if self.skip_unheld(cand):
            return False
        rank = self.search_cfg.rank_holdable
        if self.hold is not None and rank > 1:
            h = self.hold.margin(cand.ik.q, self.session)
            self.ranked.append((-h.margin, len(self.ranked), cand, axis, trace))
            self.enough = len(self.ranked) >= rank
            return False
        return self.plan_candidate(cand)

    def try_ranked(self) -> None:
        """Plan the solutions that passed the holding screen (``search.rank_holdable``) by their
        margin, largest first, until one is executed; it is the grasp reported.  When none of
        them has a path the query ends there: the search is not resumed."""
        kept, self.ranked = sorted(self.ranked, key=lambda r: r[:2]), []
        for _, _, cand, axis, trace in kept:
            self.result.ik = self.ik_record(cand.ik)
            ok = self.plan_candidate(cand)
            if ok or self.stop:
                self.report(cand.grasp, axis, trace)
                return
        _, _, cand, axis, trace = kept[0]
        self.result.ik = self.ik_record(cand.ik)
        self.report(cand.grasp, axis, trace)

    def plan_candidate(self, cand, screen: bool = True) -> bool:
        """Plan (and execute) the candidate's IK solution; when no path is found, the same
        contacts' other IK solutions (another arm branch or hand shape may reach the pre-grasp
        where the first folds the forearm onto the wrist) before the search moves on.  With
        ``screen``, an alternative the fingertips cannot carry at is skipped and kept."""
        ok = self.plan_and_execute(cand)
        n_alt = self.search_cfg.ik_alternatives
        if ok or self.stop or n_alt <= 0:
            return ok
        timings = self.result.timings
        alts = self.ik.alternatives(cand, self.session, n_alt)
        while True:
            t = time.perf_counter()
            alt = next(alts, None)
            timings.ik += (time.perf_counter() - t) * 1e3
            if alt is None:
                return False
            self.counts["ik_calls"] += alt.side_solves
            other = cand.with_ik(alt)
            if screen and self.skip_unheld(other):
                continue
            self.result.ik = self.ik_record(alt)
            ok = self.plan_and_execute(other)
            if ok or self.stop:
                return ok

    def plan_and_execute(self, cand) -> bool:
        res, timings = self.result, self.result.timings
        self.plans_tried += 1
        t = time.perf_counter()
        mo = self.plan.run(cand, self.session)
        timings.planning += (time.perf_counter() - t) * 1e3
        if mo.ok or res.plan is None or not res.plan["success"]:
            res.plan = self.plan_record(mo)
            res.notes["planning"] = mo.reason or f"path of {len(mo.waypoints)} waypoints, {mo.path_length_rad:.2f} rad"
        if not mo.ok:
            return False
        self.passed("planning")
        if self.execute is None:
            return True
        return self.run_execution(cand.with_plan(mo))

    def run_execution(self, cand) -> bool:
        """Run the planned grasp in physics once; its verdict ends the search."""
        res, timings = self.result, self.result.timings
        self.say("execution in physics: approach, grip, lift, hold, pushes", force=True)
        t = time.perf_counter()
        out = self.execute.run(cand, self.session)
        timings.execution += (time.perf_counter() - t) * 1e3
        ex = out.execution
        self.stop = True
        self.frames = list(ex.frames)
        self.result.frame_times = list(ex.frame_times)
        res.holding_torque_nm = out.holding_torque_nm
        res.realtime_factor = float(ex.realtime_factor)
        res.replay = ex.replay
        res.execution = {
            "controller": self.execute.controller.strategy_name,
            "lifted": bool(ex.lifted),
            "lift_height_m": float(ex.lift_height_m),
            "object_displacement_m": float(ex.object_displacement_m),
            "held_s": float(ex.held_s),
            "held": bool(ex.held),
            "disturbance": None if ex.disturbance is None else {
                k: ex.disturbance[k] for k in ("fraction_of_weight", "directions_held", "directions", "max_slip_m")},
        }
        dist = ""
        if ex.disturbance is not None:
            d = ex.disturbance
            dist = (f"; {d['directions_held']} of {d['directions']} pushes of {d['fraction_of_weight']:g} weights held, "
                    f"slip up to {d['max_slip_m'] * 1e3:.0f} mm")
        res.notes["execution"] = (
            f"{ex.reason or 'held'}{dist}; grip {ex.grip_force_min_n:.1f}-{ex.grip_force_max_n:.1f} N, "
            f"{ex.realtime_factor:.1f}x real time"
        )
        if out.ok:
            self.passed("execution")
        return out.ok

    def refuse_before_ik(self, grasp) -> bool:
        """True (skip the pair) when the holding screen's contact bound refuses it: not even the
        strongest fingertips could hold it (``search.contact_screen_levers_m``).  Not with
        ``search.execute_unholdable``, whose refused solutions may be executed."""
        cfg = self.search_cfg
        levers = cfg.contact_screen_levers_m
        if self.hold is None or levers is None or cfg.execute_unholdable:
            return False
        out = self.hold.bound(grasp, self.session, levers)
        if out.ok:
            return False
        self.refused_pairs += 1
        self.result.notes["holding_bound"] = f"{self.refused_pairs} force-closure pair(s) refused before IK, the last: {out.reason}"
        return True

    def skip_unheld(self, cand) -> bool:
        """True (skip this candidate) when the holding screen refuses its IK solution.  With
        ``search.execute_unholdable`` at most ``screen_max_skips`` times (then the screen is
        off), and the refused solutions are kept for :meth:`try_fallback`."""
        cfg = self.search_cfg
        if self.hold is None or (cfg.execute_unholdable and self.unheld >= cfg.screen_max_skips):
            return False
        out = self.hold.run(cand, self.session)
        if out.ok:
            return False
        self.unheld += 1
        self.fallbacks.append((-out.margin.margin, self.unheld, cand))
        best = -min(f[0] for f in self.fallbacks)
        self.result.notes["holding"] = (
            f"{self.unheld} IK solution(s) refused, the last: {out.reason}; best margin {best:.2f} weights"
            + ("" if cfg.execute_unholdable else " (search.execute_unholdable: false, none is executed)")
        )
        return True

    def try_fallback(self):
        """With ``search.execute_unholdable``, when the search ended without an execution and
        the holding screen refused IK solutions: plan them by their margin, largest first, and
        execute the first that has a path.  Returns its grasp (or, when none has a path, the one
        with the largest margin), None when there was none."""
        if self.stop or not self.fallbacks or not self.search_cfg.execute_unholdable:
            return None
        kept, self.fallbacks = sorted(self.fallbacks, key=lambda f: f[:2]), []
        for _, _, cand in kept:
            self.result.ik = self.ik_record(cand.ik)
            self.plan_candidate(cand, screen=False)
            if self.stop:
                return cand.grasp
        cand = kept[0][2]
        self.result.ik = self.ik_record(cand.ik)
        return cand.grasp

    # ------------------------------------------------------------------ records (JSON)
    def plan_record(self, mo) -> dict:
        return {
            "planner": self.plan.planner.strategy_name,
            "success": bool(mo.ok),
            "joint_names": list(self.session.model.joint_names),
            "waypoints": [[float(v) for v in w] for w in mo.waypoints],
        }

    def ik_record(self, out) -> dict:
        from .robot.urdf import urdf_relative_path

        m = self.session.model
        return {
            "solver": self.ik.solver.strategy_name,
            "success": bool(out.ok),
            "urdf": urdf_relative_path(),
            "joint_names": list(m.joint_names),
            "q": [float(v) for v in out.q],
            "fingertip_links": {f"{s}_{f}": m.contact_links[s][f] for s in SIDES for f in FINGERS},
            "max_error_m": float(out.max_error_m),
            "iterations": int(out.iterations),
        }


def _last_fail_stage(stages: tuple[str, ...]) -> str:
    return {"contacts": "force_closure", "ik": "ik", "plan": "planning", "execute": "execution"}[stages[-1]]


__all__ = ["run_query"]
