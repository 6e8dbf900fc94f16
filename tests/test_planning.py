"""Motion planners on toy joint-space worlds (no simulator): paths around a wall, valid
waypoints and densified paths, start/goal checks, reproducibility, time limits, the 1 cm
re-check and its retries, path helpers, and the registry entries."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from toolkit.errors import ConfigError, InputError
from toolkit.planning import PlanProblem, PlanResult, densify, interpolate, path_length, recheck
from toolkit.planning.path import bisection_order, lerp, segment_is_valid
from toolkit.planning.planners import OmplConfig
from toolkit.strategies import PLANNER

N = 6
LO, HI = -np.pi * np.ones(N), np.pi * np.ones(N)
#: every registered planner, and those that run an OMPL search (their config has OMPL's keys)
ALL_PLANNERS = PLANNER.names()
OMPL_PLANNERS = [n for n in ALL_PLANNERS if issubclass(PLANNER.get(n).Config, OmplConfig)]
M_PER_RAD = 0.5  # the toy robot: no link moves more than 0.5 m per radian of any joint


def linear_displacement(a: np.ndarray, b: np.ndarray) -> float:
    return M_PER_RAD * float(np.max(np.abs(b - a)))


def in_limits(q: np.ndarray) -> bool:
    return bool(np.all(q >= LO) and np.all(q <= HI))


def wall_free(q: np.ndarray) -> bool:
    """A wall across the first two joints: |q0| < 0.3 and |q1| < 2 is blocked."""
    return in_limits(q) and not (abs(q[0]) < 0.3 and abs(q[1]) < 2.0)


def vec(*head: float) -> np.ndarray:
    v = np.zeros(N)
    v[: len(head)] = head
    return v


START, GOAL = vec(-1.0), vec(1.0)


def wall_problem(seed: int = 0, **kw) -> PlanProblem:
    kw.setdefault("displacement", linear_displacement)
    return PlanProblem(START, GOAL, LO, HI, wall_free, seed=seed, **kw)


def assert_valid_path(r: PlanResult, problem: PlanProblem):
    w = r.waypoints
    assert w.shape[1] == N and len(w) >= 2
    assert np.array_equal(w[0], problem.start) and np.array_equal(w[-1], problem.goal)
    assert all(problem.is_valid(q) for q in w)
    dense = densify(w, linear_displacement, 0.01)
    assert all(problem.is_valid(q) for q in dense)
    assert r.path_length_rad == pytest.approx(path_length(w))


# ---------------------------------------------------------------- planners around the wall


@pytest.mark.parametrize("name", OMPL_PLANNERS)
def test_planner_goes_around_the_wall(name):
    problem = wall_problem(seed=1)
    r = PLANNER.build({"name": name, "time_limit_s": 5.0}).plan(problem)
    assert r.success, r.reason
    assert r.planner == name
    assert_valid_path(r, problem)
    assert r.path_length_rad > 2.0  # longer than the blocked straight line
    assert r.n_checks > 0 and r.planning_time_ms > 0
    assert r.planning_time_ms < 5000


@pytest.mark.parametrize("name", OMPL_PLANNERS)
def test_planner_without_simplification_still_valid(name):
    problem = wall_problem(seed=2)
    r = PLANNER.build({"name": name, "simplify": False}).plan(problem)
    assert r.success, r.reason
    assert_valid_path(r, problem)


def test_simplification_shortens_the_path():
    raw = PLANNER.build({"name": "rrt_connect", "simplify": False}).plan(wall_problem(seed=3))
    short = PLANNER.build({"name": "rrt_connect"}).plan(wall_problem(seed=3))
    assert raw.success and short.success
    assert short.path_length_rad < raw.path_length_rad


def test_simplification_spends_at_most_its_budget_of_checks_and_is_reproducible():
    """The shortcutting stops once it has spent ``simplify_checks`` state checks (the edge it is
    on is finished: at most one edge's checks more), so a seed gives the same path on a
    fast or a slow machine; a bigger budget shortens the path at least as much."""
    problem = lambda: wall_problem(seed=5)  # noqa: E731
    step = problem().resolution_rad
    one_edge = int(np.ceil(2 * np.pi / step)) + 1  # the most states an edge inside the bounds can have
    runs = {}
    for budget in (40, 40, 5000):
        r = PLANNER.build({"name": "rrt_connect", "simplify_checks": budget, "straight_line_first": False}).plan(problem())
        assert r.success, r.reason
        assert r.extras["simplify_checks"] <= budget + one_edge
        runs.setdefault(budget, []).append(r)
    a, b = runs[40]
    assert np.array_equal(a.waypoints, b.waypoints)
    assert runs[5000][0].extras["simplify_checks"] > 40 + one_edge or runs[5000][0].extras["simplify_rounds"] < 3
    assert runs[5000][0].path_length_rad <= a.path_length_rad + 1e-9


def test_straight_line_first_returns_the_line_when_free():
    problem = PlanProblem(vec(-1.0, 2.5), vec(1.0, 2.5), LO, HI, wall_free, displacement=linear_displacement)
    for name in OMPL_PLANNERS:
        r = PLANNER.build({"name": name}).plan(problem)
        assert r.success and len(r.waypoints) == 2, (name, r.reason)
        assert r.extras.get("straight_line") is True


def test_straight_line_is_checked_once_at_the_recheck_spacing():
    """With a displacement, the straight line is checked at the 1 cm re-check's states (in
    bisection order) and not re-checked again: every state once, the ends once each."""
    a, b = vec(-1.0, 2.5), vec(1.0, 2.5)
    seen: list[bytes] = []

    def counting(q):
        seen.append(np.asarray(q).tobytes())
        return wall_free(q)

    r = PLANNER.build("rrt_connect").plan(PlanProblem(a, b, LO, HI, counting, displacement=linear_displacement))
    assert r.success and r.extras.get("straight_line") is True
    dense = densify(np.stack([a, b]), linear_displacement, 0.01)
    assert len(seen) == len(set(seen)) == len(dense) == r.n_checks  # start, goal and the 99 between
    assert set(seen) == {q.tobytes() for q in dense}


def test_via_point_around_the_wall_is_tried_before_searching():
    """The wall blocks the straight line; start -> via -> goal goes over it (q1 = 3): every
    OMPL planner returns those two lines, checked once at the re-check spacing, without a
    search; a via point inside the wall is skipped and the next one used."""
    over, blocked = vec(0.0, 3.0), vec(0.0, 0.0)
    for name in OMPL_PLANNERS:
        problem = wall_problem(seed=4, via=(blocked, over))
        r = PLANNER.build({"name": name}).plan(problem)
        assert r.success, (name, r.reason)
        assert r.extras.get("via") == 1 and "ompl_status" not in r.extras
        assert np.array_equal(r.waypoints, np.stack([START, over, GOAL]))
        assert_valid_path(r, problem)
    off = PLANNER.build({"name": "rrt_connect", "straight_line_first": False}).plan(wall_problem(seed=4, via=(over,)))
    assert off.success and "via" not in off.extras  # the planner searched


def test_via_points_are_validated():
    with pytest.raises(InputError, match=r"via\[0\]"):
        PlanProblem(START, GOAL, LO, HI, wall_free, via=(np.zeros(N + 1),))
    with pytest.raises(InputError, match="limits"):
        PlanProblem(START, GOAL, LO, HI, wall_free, via=(HI + 1.0,))


def test_via_callable_is_called_only_when_the_line_is_blocked():
    """A callable via is computed once, when the straight line is blocked, and validated then;
    a clear straight line never calls it."""
    over = vec(0.0, 3.0)
    calls = []

    def via():
        calls.append(1)
        return (over,)

    clear = PlanProblem(vec(-1.0, 2.5), vec(1.0, 2.5), LO, HI, wall_free, displacement=linear_displacement, via=via)
    assert PLANNER.build("rrt_connect").plan(clear).extras.get("straight_line") is True and calls == []
    r = PLANNER.build("rrt_connect").plan(wall_problem(seed=4, via=via))
    assert r.success and r.extras.get("via") == 0 and calls == [1]
    assert np.array_equal(r.waypoints, np.stack([START, over, GOAL]))
    bad = PlanProblem(START, GOAL, LO, HI, wall_free, via=lambda: (HI + 1.0,))
    with pytest.raises(InputError, match="limits"):
        bad.via_points()


def test_interpolate_fails_through_the_wall_naming_the_fraction():
    r = PLANNER.build("interpolate").plan(wall_problem())
    assert not r.success
    # the line enters the wall at q0 = -0.3, 35% of the way; the first checked state inside is at 36%
    assert "blocked at fraction 0.360" in r.reason
    assert np.array_equal(r.waypoints[0], START)
    assert all(wall_free(q) for q in r.waypoints)


def test_interpolate_succeeds_on_a_free_line():
    problem = PlanProblem(vec(-1.0, 2.5), vec(1.0, 2.5), LO, HI, wall_free, displacement=linear_displacement)
    r = PLANNER.build("interpolate").plan(problem)
    assert r.success and r.waypoints.shape == (2, N)
    assert r.n_checks >= 100  # 2 rad at 0.02 rad, plus the start, goal and re-check
    assert r.path_length_rad == pytest.approx(2.0)


# ---------------------------------------------------------------- start and goal


@pytest.mark.parametrize("name", ALL_PLANNERS)
def test_start_or_goal_in_collision(name):
    planner = PLANNER.build(name)
    r = planner.plan(PlanProblem(vec(0.0), GOAL, LO, HI, wall_free))
    assert not r.success and r.reason == "start is in collision"
    assert r.n_checks == 1 and r.waypoints.shape == (1, N)
    r = planner.plan(PlanProblem(START, vec(0.1, 0.5), LO, HI, wall_free))
    assert not r.success and r.reason == "goal is in collision"
    assert r.n_checks == 2


def test_start_outside_the_limits():
    r = PLANNER.build("rrt_connect").plan(PlanProblem(vec(-4.0), GOAL, LO, HI, wall_free))
    assert not r.success
    assert r.reason.startswith("start is outside the joint limits (joint 0")
    assert r.n_checks == 0


@pytest.mark.parametrize("name", ALL_PLANNERS)
def test_start_equals_goal(name):
    r = PLANNER.build(name).plan(PlanProblem(START, START.copy(), LO, HI, wall_free))
    assert r.success and r.waypoints.shape == (1, N)
    assert r.path_length_rad == 0.0 and r.reason == "start equals goal"


def test_fixed_joint_stays_exactly_in_its_zero_width_limits():
    lo, hi = LO.copy(), HI.copy()
    lo[5] = hi[5] = 0.3
    start, goal = vec(-1.0), vec(1.0)
    start[5] = goal[5] = 0.3

    def ok(q):
        return bool(np.all(q >= lo) and np.all(q <= hi)) and wall_free(q)

    for name in OMPL_PLANNERS:
        r = PLANNER.build(name).plan(PlanProblem(start, goal, lo, hi, ok, displacement=linear_displacement))
        assert r.success, (name, r.reason)
        assert np.all(r.waypoints[:, 5] == 0.3)


# ---------------------------------------------------------------- reproducibility, time, errors


@pytest.mark.parametrize("name", [n for n in OMPL_PLANNERS if PLANNER.get(n).deterministic])
def test_same_seed_same_path(name):
    planner = PLANNER.build(name)
    a, b = planner.plan(wall_problem(seed=11)), planner.plan(wall_problem(seed=11))
    assert a.success and b.success
    assert a.n_checks == b.n_checks
    np.testing.assert_array_equal(a.waypoints, b.waypoints)


def test_other_seed_other_path():
    planner = PLANNER.build({"name": "rrt_connect", "simplify": False})
    a, b = planner.plan(wall_problem(seed=1)), planner.plan(wall_problem(seed=2))
    assert a.waypoints.shape != b.waypoints.shape or not np.array_equal(a.waypoints, b.waypoints)


@pytest.mark.parametrize("name", ["aorrtc", "bit_star"])
def test_improvement_budget_runs_more_iterations(name):
    first = PLANNER.build({"name": name, "simplify": False}).plan(wall_problem(seed=7))
    more = PLANNER.build({"name": name, "simplify": False, "improve_iterations": 300}).plan(wall_problem(seed=7))
    assert first.success and more.success
    assert more.n_checks > first.n_checks
    assert more.path_length_rad <= first.path_length_rad + 1e-9


def test_prm_is_declared_not_reproducible():
    assert PLANNER.get("prm").deterministic is False


def enclosed_goal_free(q: np.ndarray) -> bool:
    """A square ring (in joints 0 and 1) around the goal: the goal is valid but unreachable."""
    d = float(np.max(np.abs(q[:2] - GOAL[:2])))
    return in_limits(q) and not (0.2 < d < 0.4)


@pytest.mark.parametrize("name", OMPL_PLANNERS)
def test_time_limit_on_an_impossible_problem(name):
    limit = 0.3
    problem = PlanProblem(START, GOAL, LO, HI, enclosed_goal_free, displacement=linear_displacement)
    t = time.perf_counter()
    r = PLANNER.build({"name": name, "time_limit_s": limit}).plan(problem)
    elapsed = time.perf_counter() - t
    assert not r.success
    assert r.reason.startswith(f"no path found within {limit:g} s")
    assert elapsed < limit + 0.5
    assert np.array_equal(r.waypoints[0], START)
    assert all(enclosed_goal_free(q) for q in r.waypoints)  # a partial path is still a valid one


@pytest.mark.parametrize("name", ALL_PLANNERS)
def test_callback_errors_become_results(name):
    def broken(q):
        if abs(q[0]) < 0.9:
            raise RuntimeError("simulator gone")
        return True

    r = PLANNER.build(name).plan(PlanProblem(START, GOAL, LO, HI, broken))
    assert not r.success
    assert r.reason == "planner error: RuntimeError: simulator gone"


def test_ompl_keeps_stdout_clean(capfd):
    PLANNER.build({"name": "rrt_connect"}).plan(wall_problem(seed=4))
    PLANNER.build({"name": "prm", "time_limit_s": 0.2}).plan(
        PlanProblem(START, GOAL, LO, HI, enclosed_goal_free)
    )
    out, _ = capfd.readouterr()
    assert out == ""


def test_result_as_dict_is_json():
    r = PLANNER.build("rrt_connect").plan(wall_problem(seed=5))
    d = json.loads(json.dumps(r.as_dict()))
    assert d["success"] is True and d["planner"] == "rrt_connect"
    assert np.allclose(np.array(d["waypoints"]), r.waypoints)


# ---------------------------------------------------------------- the fine re-check


def thin_slab_free(q: np.ndarray) -> bool:
    """A wall only 0.01 rad thick (0.005 < q0 < 0.015, |q1| < 2): a 0.02 rad grid from
    q0 = -1 steps over it (..., -0.02, 0.0, 0.02, ...)."""
    return in_limits(q) and not (0.005 < q[0] < 0.015 and abs(q[1]) < 2.0)


def fine_displacement(a, b):
    return 10.0 * float(np.max(np.abs(b - a)))  # 1 cm = 0.001 rad


def test_recheck_catches_what_the_planning_grid_missed():
    problem = PlanProblem(START, GOAL, LO, HI, thin_slab_free, displacement=fine_displacement)
    r = PLANNER.build("interpolate").plan(problem)
    assert not r.success
    assert r.reason.startswith("path fails the 1 cm re-check at waypoint 0 + 50% of segment 0-1")
    r = PLANNER.build("interpolate").plan(PlanProblem(START, GOAL, LO, HI, thin_slab_free))
    assert r.success  # without a displacement function there is no re-check


def test_failed_recheck_searches_again():
    problem = PlanProblem(START, GOAL, LO, HI, thin_slab_free, displacement=fine_displacement)
    r = PLANNER.build({"name": "rrt_connect", "recheck_retries": 0}).plan(problem)
    assert not r.success and "re-check" in r.reason  # the straight line passes the grid
    r = PLANNER.build({"name": "rrt_connect", "recheck_retries": 3}).plan(problem)
    assert r.success, r.reason
    assert len(r.extras["recheck_failures"]) >= 1
    assert all(thin_slab_free(q) for q in densify(r.waypoints, fine_displacement, 0.01))


def test_recheck_reports_the_first_bad_position():
    w = np.stack([START, vec(-0.5), GOAL])
    ok, first_bad, n = recheck(w, thin_slab_free, fine_displacement, 0.01)
    assert not ok
    # segment 1 runs from q0 = -0.5 to 1.0; the first state inside the slab is q0 = 0.006
    assert first_bad == pytest.approx(1 + 0.506 / 1.5, abs=1e-3)
    dense = densify(w, fine_displacement, 0.01)
    assert n == 1 + next(j for j, q in enumerate(dense) if not thin_slab_free(q))  # stopped at the first
    ok, first_bad, n = recheck(w, wall_free, linear_displacement, 0.05)
    assert not ok and 1.0 < first_bad < 2.0
    ok, first_bad, n = recheck(np.stack([vec(-1.0, 2.5), vec(1.0, 2.5)]), wall_free, linear_displacement)
    assert ok and first_bad is None and n == 101


# ---------------------------------------------------------------- path helpers


def test_densify_respects_the_step_for_a_linear_displacement():
    rng = np.random.default_rng(0)
    w = rng.uniform(-2, 2, size=(5, N))
    for step in (0.01, 0.05):
        d = densify(w, linear_displacement, step)
        gaps = [linear_displacement(a, b) for a, b in zip(d[:-1], d[1:])]
        assert max(gaps) <= step * (1 + 1e-9)
        assert np.array_equal(d[0], w[0]) and np.array_equal(d[-1], w[-1])
        for q in w:  # every waypoint is kept exactly
            assert np.any(np.all(d == q, axis=1))
        # uniform subdivision: not more states than the bound needs
        need = sum(int(np.ceil(linear_displacement(a, b) / step - 1e-9)) for a, b in zip(w[:-1], w[1:]))
        assert len(d) == need + 1


def test_densify_steps_in_proportion_where_the_displacement_is_not_uniform():
    """A link whose speed varies along the segment (and whose chord end to end says little):
    every step is within the bound, and the steps are close to it (few more checks than the
    bound needs: halving the uniform pieces gave steps of about half of it)."""
    def lever(a, b):  # a link whose speed grows with q0: |sin| differences plus a floor
        return float(np.max(np.abs(np.sin(3 * b[:1]) - np.sin(3 * a[:1])))) + 0.01 * float(np.max(np.abs(b - a)))

    w = np.stack([vec(-1.0), vec(1.0)])
    d = densify(w, lever, 0.01)
    steps = [lever(a, b) for a, b in zip(d[:-1], d[1:])]
    assert max(steps) <= 0.01
    assert np.median(steps) > 0.009
    assert np.array_equal(d[-1], w[-1])


def test_densify_rejects_a_bad_displacement():
    w = np.stack([vec(-1.0), vec(1.0)])
    with pytest.raises(ValueError, match="does not shrink|not a displacement"):
        densify(w, lambda a, b: 1.0, 0.01)
    with pytest.raises(ValueError, match="finite"):
        densify(w, lambda a, b: float("nan"), 0.01)


def test_densify_of_short_paths():
    assert densify(START[None], linear_displacement).shape == (1, N)
    assert densify(np.zeros((0, N)), linear_displacement).shape == (0, N)


def test_path_length_and_interpolate():
    w = np.stack([vec(0.0), vec(3.0), vec(3.0, 4.0)])
    assert path_length(w) == pytest.approx(7.0)
    assert path_length(w[:1]) == 0.0
    fine = interpolate(w, 0.5)
    assert len(fine) == 1 + 6 + 8
    assert np.max(np.abs(np.diff(fine, axis=0))) <= 0.5 + 1e-12


def test_lerp_is_exact_at_the_ends_and_for_still_joints():
    a, b = vec(0.1, 0.3, 0.7), vec(0.2, 0.3, -0.7)
    q = lerp(a, b, np.linspace(0, 1, 7))
    assert np.array_equal(q[0], a) and np.array_equal(q[-1], b)
    assert np.all(q[:, 1] == 0.3)
    assert np.all(q[:, 0] >= 0.1) and np.all(q[:, 0] <= 0.2)


def test_bisection_order_is_a_permutation_end_first():
    for k in range(1, 200):
        order = bisection_order(k)
        assert order[0] == k - 1
        assert sorted(order.tolist()) == list(range(k))


def test_segment_check_stops_early_in_bisection_order():
    calls = []

    def valid(q):
        calls.append(q[0])
        return wall_free(q)

    assert not segment_is_valid(START, GOAL, 0.02, valid)
    assert len(calls) == 2  # the end, then the midpoint q0 = 0 inside the wall


# ---------------------------------------------------------------- problem and registry


def test_problem_validation():
    with pytest.raises(InputError, match="goal"):
        PlanProblem(START, np.zeros(N + 1), LO, HI, wall_free)
    with pytest.raises(InputError, match="lower"):
        PlanProblem(START, GOAL, HI, LO, wall_free)
    with pytest.raises(InputError, match="resolution"):
        PlanProblem(START, GOAL, LO, HI, wall_free, resolution_rad=0.0)
    with pytest.raises(InputError, match="seed"):
        PlanProblem(START, GOAL, LO, HI, wall_free, seed=-1)
    with pytest.raises(InputError, match="finite"):
        PlanProblem(vec(np.nan), GOAL, LO, HI, wall_free)


def test_registry_lists_the_planners():
    names = PLANNER.names()
    assert {"aorrtc", "bit_star", "interpolate", "prm", "rrt_connect"} <= set(names)
    assert set(OMPL_PLANNERS) >= {"aorrtc", "bit_star", "prm", "rrt_connect"} and "interpolate" not in OMPL_PLANNERS
    described = {name: params for name, _, params in PLANNER.describe()}
    assert described["rrt_connect"]["time_limit_s"] == 5.0
    assert described["rrt_connect"]["simplify"] is True


@pytest.mark.parametrize("name", ALL_PLANNERS)
def test_unknown_or_bad_config_rejected(name):
    with pytest.raises(ConfigError, match="unknown key"):
        PLANNER.build({"name": name, "no_such_param": 1})
    with pytest.raises(ConfigError, match="time_limit_s"):
        PLANNER.build({"name": name, "time_limit_s": 0.0})
    cfg = PLANNER.config({"name": name, "time_limit_s": 1.5, "simplify": False})
    assert cfg.time_limit_s == 1.5 and cfg.simplify is False
