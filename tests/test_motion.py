"""The plan stage on the real robot: the path goes from home to the IK answer, every
configuration along it (densified to 1 cm of link motion) passes an independent collision
query, and an obstacle in the way is gone around or reported."""

from __future__ import annotations

import json

import numpy as np
import pybullet as p
import pytest
import trimesh

from toolkit.planning.path import densify
from toolkit.strategies import PLANNER
from toolkit.robot.kinematics import RobotJoints, load_kinematics
from toolkit.robot.motion import GraspMotion
from toolkit.robot.urdf import load_robot_model
from toolkit.robot.world import World


@pytest.fixture(scope="module")
def model():
    return load_robot_model()


def _independent_collisions(world: World, q: np.ndarray, allow_touch: bool) -> list:
    """Contact points of the robot with the object, the table and itself by PyBullet's own
    getClosestPoints (not the World's query code)."""
    world.set_q(q)
    k = {"physicsClientId": world.client}
    touch = {world.link_index(n) for n in world.touch_links} if allow_touch else set()
    bad = []
    for body in (world.object_id, world.support_id):
        if body is None:
            continue
        for c in p.getClosestPoints(world.robot, body, 0.0, **k):
            if c[8] < -1e-4 and not (body == world.object_id and c[3] in touch and c[8] > -0.005):
                bad.append((c[3], body, c[8]))
    return bad


def test_grasp_plan_stage_end_to_end(tmp_path):
    from typer.testing import CliRunner

    from toolkit.cli import app

    res = CliRunner().invoke(app, ["grasp", "package", "--stages", "plan", "--seed", "0", "--json"])
    assert res.exit_code in (0, 1), res.output
    d = json.loads(res.stdout)
    if not d["success"]:
        pytest.skip(f"no grasp for this seed: {d['failed_stage']}")
    plan, ik = d["plan"], d["ik"]
    assert plan["success"] and plan["planner"] == "rrt_connect"
    model = load_robot_model()
    wp = np.array(plan["waypoints"])
    assert plan["joint_names"] == list(model.joint_names)
    assert np.allclose(wp[0], model.home) and np.allclose(wp[-1], ik["q"])
    assert np.all(wp >= model.lower - 1e-9) and np.all(wp <= model.upper + 1e-9)
    # independent re-check: every densified configuration, by PyBullet's closest points
    from toolkit.objects import load_object
    from toolkit.robot.description import default_description

    obj = load_object("package", position=default_description().object_position)
    with World(model) as w:
        w.load_object(obj.mesh)
        kin = load_kinematics()
        gm = GraspMotion(w, RobotJoints.create(model, kin), PLANNER.build("rrt_connect"))
        dense = densify(wp, gm.displacement, 0.01)
        steps = [gm.displacement(a, b) for a, b in zip(dense[:-1], dense[1:])]
        assert max(steps) <= 0.01 + 1e-9
        n_approach = 3  # the last segments may touch with the fingertips
        for i, q in enumerate(dense):
            near_end = np.linalg.norm(q - wp[-1]) <= np.linalg.norm(wp[-n_approach] - wp[-1]) + 1e-9
            assert not _independent_collisions(w, q, allow_touch=near_end), f"state {i} of {len(dense)} collides"


def test_obstacle_is_gone_around_or_reported(model):
    """A box between the right hand's home pose and a goal: the straight line is blocked;
    rrt_connect goes around (every densified state clear) or reports failure."""
    from toolkit.planning.base import PlanProblem

    kin = load_kinematics()
    with World(model) as w:
        gm = GraspMotion(w, RobotJoints.create(model, kin), PLANNER.build({"name": "rrt_connect", "time_limit_s": 5.0}))
        arm = gm.arm_idx
        home = model.home.copy()
        goal = home.copy()
        goal[model.index("right_shoulder_pan_joint")] += 0.9
        # a box around the midpoint of the right palm's sweep
        w.set_q(home)
        a = w.link_pose("right_palm_link")[0]
        w.set_q(goal)
        b = w.link_pose("right_palm_link")[0]
        box = trimesh.creation.box([0.12, 0.12, 0.12])
        box.apply_translation((a + b) / 2)
        w.load_object(box, support=False)
        line = [home + t * (goal - home) for t in np.linspace(0, 1, 60)]
        assert any(w.in_collision(q) for q in line), "the box does not block the straight line"
        assert not w.in_collision(home) and not w.in_collision(goal)

        def valid(x):
            q = home.copy()
            q[arm] = x
            return not w.in_collision(q)

        def disp(xa, xb):
            qa, qb = home.copy(), home.copy()
            qa[arm], qb[arm] = xa, xb
            return gm.displacement(qa, qb)

        res = gm.planner.plan(PlanProblem(home[arm], goal[arm], model.lower[arm], model.upper[arm], valid, seed=3, displacement=disp))
        if not res.success:
            assert res.reason
            return
        dense = densify(res.waypoints, disp, 0.01)
        for x in dense:
            q = home.copy()
            q[arm] = x
            assert not _independent_collisions(w, q, allow_touch=False)
        assert len(res.waypoints) > 2  # it did not go straight through


def test_bench_plan_prints_the_plan_stage_figures():
    from typer.testing import CliRunner

    from toolkit.cli import app

    res = CliRunner().invoke(app, ["bench", "plan", "--objects", "package", "--seeds", "1", "--json"])
    assert res.exit_code == 0, res.output
    rows = json.loads(res.stdout)
    assert [r["object"] for r in rows] == ["package", "all"]
    for r in rows:
        assert r["queries"] == 1 and r["planned"] <= r["ik_solved"] <= 1
        if r["planned"]:
            assert r["plan_pct_of_ik"] == 100.0 and r["planning_ms_median"] > 0 and r["path_rad_median"] > 0
    # the cost of one state check, the planner's unit of work (a figure printed, not a bound)
    assert rows[-1]["state_check_us"] > 0 and "state_check_us" not in rows[0]
    bad = CliRunner().invoke(app, ["bench", "plan", "--objects", "package", "--planner", "nosuch"])
    assert bad.exit_code == 2 and "unknown strategy 'nosuch'" in bad.output


def test_bench_plan_execute_reports_lifts_and_the_execution_speed():
    """--execute adds the lifts (holdable, lifted, held, lifted of holdable, every push held) and
    the execution's real-time factor, which the issue's speed target (at least 2x) is read from."""
    from typer.testing import CliRunner

    from toolkit.cli import app

    res = CliRunner().invoke(app, ["bench", "plan", "--objects", "rugbyball", "--seeds", "1", "--execute", "--json"])
    assert res.exit_code == 0, res.output
    rows = json.loads(res.stdout)
    for r in rows:
        assert r["lifted_of_holdable"] <= r["holdable"] <= r["planned"] and r["lifted"] <= r["planned"]
        assert r["disturbance_held"] <= r["held"] <= r["lifted"]
        if r["planned"]:
            assert 0 < r["realtime_min"] <= r["realtime_median"] < 1000
    assert rows[-1]["realtime_min"] == rows[0]["realtime_min"]


def test_bench_plan_per_query_says_where_and_why_each_query_ended():
    """--per-query: one row per query with the stage it failed at ("-" when it succeeded) and
    that stage's note, the holding screen's appended; the same queries as the object rows."""
    from typer.testing import CliRunner

    from toolkit.bench import _query_row
    from toolkit.cli import app
    from toolkit.objects import load_object
    from toolkit.result import GraspResult

    res = CliRunner().invoke(app, ["bench", "plan", "--objects", "rugbyball", "--seeds", "1", "--execute", "--per-query", "--json"])
    assert res.exit_code == 0, res.output
    (row,) = json.loads(res.stdout)
    assert row["object"] == "rugbyball" and row["seed"] == 0
    assert (row["failed"] == "-") == row["held"] and row["ik"] and row["planned"]
    assert row["path_rad"] > 0 and row["realtime"] > 0 and 0 < row["holding_torque_nm"] < 0.7
    assert row["holding_margin"] >= 0.5 and 0 <= row["directions_held"] <= 6
    if row["held"]:
        assert row["reason"] == "-"
    # a query that failed at the plan: its planning note, then the holding screen's
    r = GraspResult.start(load_object("rugbyball"), 3, ("contacts", "ik", "plan", "execute"))
    r.failed_stage = "planning"
    r.notes.update(planning="the final approach to the grasp collides", holding="1 IK solution(s) skipped", ik="unused")
    out = _query_row("rugbyball", r, execute=True)
    assert out["failed"] == "planning" and not out["planned"] and np.isnan(out["realtime"])
    assert out["reason"] == "the final approach to the grasp collides; 1 IK solution(s) skipped"
    assert "lifted" not in _query_row("rugbyball", r, execute=False)
