"""Conformance suite over every IK solver: reachable targets solved (checked by PyBullet FK),
joint limits respected, same seed gives the same answer."""

from __future__ import annotations

import numpy as np
import pytest

from toolkit.linalg import cross3, skew
from toolkit.strategies import IK
from toolkit.robot.description import FINGERS, default_description
from toolkit.robot.ik import IKWorld, SideProblem, kabsch
from toolkit.robot.kinematics import load_kinematics
from toolkit.robot.targets import random_side_target
from toolkit.robot.urdf import load_robot_model
from toolkit.robot.world import World

# solvers that need seconds per target get fewer targets (they are the baselines); the paper's
# Jacobian transpose solves one of its two (4 of the 6 with its default budget)
N_TARGETS = {"transpose": 2, "pybullet": 3}
MIN_SUCCESS = {"transpose": 0.5, "pybullet": 0.5}


@pytest.fixture(scope="module")
def setup():
    kin = load_kinematics()
    model = load_robot_model()
    world = World(model)
    stages = IKWorld.create(world, model, kin)
    perm = stages.perm
    home = stages.to_kin(model.home)
    rng = np.random.default_rng(7)
    centre = default_description().object_position
    targets = []
    for k in range(6):
        side = ("right", "left")[k % 2]
        off = np.array([0.17 if side == "right" else -0.17, 0.0, 0.0])
        targets.append(random_side_target(kin, side, home, rng, centre + off, valid=lambda q: not world.in_collision(q[perm]))[0])
    yield kin, home, stages, targets
    world.close()


def _solve(name, setup, target, seed=0):
    kin, home, stages, _ = setup
    solver = IK.build(name)
    pb = SideProblem(kin, target, home.copy(), solver.config.orientation_weight_m)
    x = next(iter(solver.solve(pb, home[pb.dofs], np.random.default_rng(seed), world=stages)), None)
    return pb, x


@pytest.mark.parametrize("name", IK.names())
def test_reachable_targets_are_solved_within_limits(name, setup):
    kin, home, stages, targets = setup
    targets = targets[: N_TARGETS.get(name, len(targets))]
    solved = 0
    for tg in targets:
        pb, x = _solve(name, setup, tg)
        if x is None:
            continue
        q = pb.full(x)
        assert np.all(q >= kin.lower - 1e-9) and np.all(q <= kin.upper + 1e-9)
        # independent check: PyBullet's forward kinematics of the answer
        pts = stages.world.contact_points(stages.to_model(q))
        err = max(np.linalg.norm(pts[(tg.side, f)] - tg.points[i]) for i, f in enumerate(FINGERS))
        assert err <= 0.005, f"{name} reported a solution {err * 1e3:.1f} mm off"
        # only the solved side moved
        other = np.setdiff1d(np.arange(kin.nq), pb.dofs)
        assert np.array_equal(q[other], home[other])
        solved += 1
    assert solved / len(targets) >= MIN_SUCCESS.get(name, 0.99), f"{name}: {solved}/{len(targets)}"


@pytest.mark.parametrize("name", [n for n in IK.names() if n not in N_TARGETS])
def test_same_seed_same_answer(name, setup):
    tg = setup[3][1]
    _, a = _solve(name, setup, tg, seed=3)
    _, b = _solve(name, setup, tg, seed=3)
    assert a is not None and np.array_equal(a, b)


@pytest.mark.parametrize("mode", ["always", "never"])
def test_analytic_with_the_arm_precheck_solves_the_same_targets(setup, mode):
    """``arm_precheck`` (a self-collision query of each analytic arm solution before LM) only
    skips starts: the reachable targets are solved with it on every start and with none."""
    kin, home, stages, targets = setup
    solver = IK.build({"name": "analytic", "arm_precheck": mode})
    for tg in targets:
        pb = SideProblem(kin, tg, home.copy(), solver.config.orientation_weight_m)
        x = next(iter(solver.solve(pb, home[pb.dofs], np.random.default_rng(0), world=stages)), None)
        assert x is not None and pb.ok(x, solver.config)


def test_unreachable_target_yields_nothing(setup):
    kin, home, stages, targets = setup
    far = targets[0].__class__(targets[0].side, targets[0].points + np.array([3.0, 0.0, 0.0]), targets[0].normals)
    for name in ("dls", "analytic"):
        pb, x = _solve(name, setup, far)
        assert x is None
        assert pb.best_err > 1.0  # the best attempt is reported, far from the target


def test_analytic_gives_up_on_contacts_its_first_starts_end_far_from(setup):
    """give_up_after: once that many starts ended more than give_up_error_m off, the side is
    left (a triangle three times the size of a reachable one: 3 descents, not 11); with 0 every
    start runs; the reachable targets are solved either way."""
    kin, home, stages, targets = setup
    tg = targets[0]
    c = tg.points.mean(axis=0)
    wide = tg.__class__(tg.side, c + 3.0 * (tg.points - c), tg.normals)
    descents = {}
    for after in (3, 0):
        solver = IK.build({"name": "analytic", "give_up_after": after})
        real, count = solver.descend, []

        def counted(pb, x0, deadline, real=real, count=count):
            count.append(1)
            return real(pb, x0, deadline)

        solver.descend = counted
        pb = SideProblem(kin, wide, home.copy(), solver.config.orientation_weight_m)
        assert next(iter(solver.solve(pb, home[pb.dofs], np.random.default_rng(0), world=stages)), None) is None
        assert pb.best_err > solver.config.give_up_error_m
        descents[after] = len(count)
        for t in targets:
            pb = SideProblem(kin, t, home.copy(), solver.config.orientation_weight_m)
            x = next(iter(solver.solve(pb, home[pb.dofs], np.random.default_rng(0), world=stages)), None)
            assert x is not None and pb.ok(x, solver.config)
    assert descents[3] == 3 and descents[0] == solver.max_starts(), descents


def test_kabsch_recovers_a_rigid_motion():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(6, 3))
    from scipy.spatial.transform import Rotation

    R = Rotation.random(random_state=1).as_matrix()
    t = np.array([0.3, -0.2, 0.5])
    R2, t2 = kabsch(a, a @ R.T + t)
    assert np.allclose(R2, R) and np.allclose(t2, t)


def test_kabsch_batch_matches_kabsch_and_stays_proper():
    """The batched fit equals the single one on every set, mirrored sets included (where the
    best orthogonal map is a reflection, both return the best proper rotation)."""
    from toolkit.robot.ik import kabsch_batch

    rng = np.random.default_rng(3)
    A = rng.normal(size=(20, 6, 3))
    b = rng.normal(size=(6, 3))
    A[::2] *= np.array([1.0, 1.0, -1.0])  # mirror half of them
    R, t = kabsch_batch(A, b)
    for k in range(len(A)):
        R1, t1 = kabsch(A[k], b)
        assert np.allclose(R[k], R1, atol=1e-12) and np.allclose(t[k], t1, atol=1e-12)
        assert np.isclose(np.linalg.det(R[k]), 1.0)


def test_cross3_and_skew_agree_with_numpy():
    rng = np.random.default_rng(3)
    a, b = rng.normal(size=(5, 4, 3)), rng.normal(size=(4, 3))
    assert np.allclose(cross3(a, b), np.cross(a, b), atol=1e-15)
    assert np.allclose(cross3(a[0, :1], b[:1]), np.cross(a[0, :1], b[:1]), atol=1e-15)
    v, J = rng.normal(size=(3, 3)), rng.normal(size=(3, 3, 7))
    assert np.allclose(skew(v) @ J, np.cross(v[:, None, :], J.transpose(0, 2, 1)).transpose(0, 2, 1), atol=1e-15)


def test_residual_jacobian_matches_finite_differences(setup):
    """SideProblem.residual's analytic Jacobian (positions and pad-normal rows) against central
    differences of its own residual, at a random configuration of each side."""
    kin, home, _, targets = setup
    rng = np.random.default_rng(5)
    for tg in targets[:2]:
        pb = SideProblem(kin, tg, home.copy(), 0.05)
        x = np.clip(home[pb.dofs] + rng.normal(scale=0.2, size=len(pb.dofs)), pb.lo, pb.hi)
        r, J = pb.residual(x)
        h = 1e-6
        num = np.empty_like(J)
        for j in range(len(x)):
            e = np.zeros(len(x))
            e[j] = h
            num[:, j] = (pb.residual(x + e, jac=False)[0][:18] - pb.residual(x - e, jac=False)[0][:18]) / (2 * h)
        assert np.abs(J[:18] - num).max() < 1e-6


def test_search_skips_the_neighbours_of_triplets_whose_ik_failed():
    """TripletExclusion: a triplet is skipped when it failed, and, with a positive exclusion
    radius, when each of its contacts lies within the radius of the same finger's contact in a
    failed triplet; farther triplets, and with radius 0 the neighbours, are kept."""
    from toolkit.contacts.search import TripletExclusion
    from toolkit.contacts.types import Triplets

    pts = np.array([[0.0, 0, 0], [0.05, 0, 0], [0.1, 0, 0],  # the failed triplet
                    [0.0, 0.01, 0], [0.05, 0.01, 0], [0.1, 0.01, 0],  # 1 cm beside it
                    [0.0, 0.06, 0]])  # a thumb 6 cm away
    trip = Triplets("right", 0, np.array([[0, 1, 2], [3, 4, 5], [6, 4, 5], [3, 4, 0]]), np.zeros(4))

    def excluded(radius):
        ex = TripletExclusion(pts, radius)
        ex.add("right", (0, 1, 2), pts[[0, 1, 2]])
        return ex.excluded(trip).tolist()

    assert excluded(0.02) == [True, True, False, False]  # the last: a finger on the wrong role
    assert excluded(0.0) == [True, False, False, False]
    left = Triplets("left", 0, trip.idx, np.zeros(4))
    ex = TripletExclusion(pts, 0.02)
    ex.add("right", (0, 1, 2), pts[[0, 1, 2]])
    assert ex.excluded(left).tolist() == [False] * 4  # the other hand's triplets are its own


def test_a_new_search_pass_keeps_failed_triplets_but_not_their_neighbourhoods():
    """TripletExclusion.new_pass (the looser sampler's pass): exact failures stay excluded, the
    triplets next to them are offered again; cross_slice's relaxed() is that looser sampler."""
    from toolkit.contacts.search import TripletExclusion
    from toolkit.contacts.types import Triplets
    from toolkit.strategies import SAMPLER

    pts = np.array([[0.0, 0, 0], [0.05, 0, 0], [0.1, 0, 0], [0.0, 0.01, 0], [0.05, 0.01, 0], [0.1, 0.01, 0]])
    trip = Triplets("right", 0, np.array([[0, 1, 2], [3, 4, 5]]), np.zeros(2))
    ex = TripletExclusion(pts, 0.02)
    ex.add("right", (0, 1, 2), pts[[0, 1, 2]])
    assert ex.excluded(trip).tolist() == [True, True]
    ex.new_pass()
    assert ex.excluded(trip).tolist() == [True, False]

    strict = SAMPLER.build({"name": "cross_slice", "min_axial_normal": 0.4, "relaxed_min_axial_normal": 0.0})
    loose = strict.relaxed()
    assert loose.config.min_axial_normal == 0.0 and loose.relaxed() is None
    assert loose.config.nmax == strict.config.nmax
    assert SAMPLER.build({"name": "cross_slice", "relaxed_min_axial_normal": None}).relaxed() is None
    assert SAMPLER.build({"name": "cross_slice", "min_axial_normal": -1.0}).relaxed() is None


@pytest.mark.slow
def test_the_mask_shell_is_reached_by_a_pinch():
    """End to end up to IK on the thin-walled mask (seed 0): the end-cap pass leaves its thin
    ends to the pinch pass, whose grasp the robot reaches: each hand's thumb on the outer face
    of its end, both fingers on the inner face, every fingertip within 5 mm."""
    from toolkit.query import run_query

    r = run_query("ironmanmask", seed=0, stages="ik")
    assert r.success and r.ik["success"] and r.ik["max_error_m"] <= 0.005
    g = r.grasp
    axis = np.asarray(g.axis, dtype=float)
    for rows, sign in ((slice(0, 3), 1.0), (slice(3, 6), -1.0)):
        d = g.normals[rows] @ (sign * axis)
        assert d[0] > 0.2 and (d[1:] < -0.2).all(), d


def test_bench_ik_checks_collisions_and_reports_whole_system_queries():
    """bench ik takes candidates until one is within 5 mm and collision-free (as the IK stage),
    and pairs each right target with the next left one for the whole-system figures."""
    from toolkit.bench import bench_ik

    (row,) = bench_ik(["analytic"], n_targets=6, seed=2)
    assert row["n"] == 6 and row["system_n"] == 3
    assert row["success"] == 1.0 and row["system_success"] == 1.0  # reachable by construction
    assert row["collided"] >= 0 and row["check_ms"] > 0 and row["median_ms"] > 0
    assert row["system_median_ms"] > 0
    assert row["mean_error_mm"] <= 5.0


def test_a_failed_plan_tries_other_ik_solutions_of_the_same_contacts():
    """IKStage.alternatives: other solutions of the same six contacts, one hand changed at a
    time, each at most search.ik_alternatives per hand, distinct from the first, verified here
    independently (PyBullet's fingertip positions, a full collision query).  The query plans
    them in turn when the first has no path and reports the one that was planned."""
    import time

    from toolkit.contacts.search import TripletExclusion
    from toolkit.failures import Failure
    from toolkit.objects import load_object
    from toolkit.pipeline import resolve_pipeline
    from toolkit.query import _Query, run_query
    from toolkit.stages import Candidate, IKOutcome, Session
    from toolkit.tolerances import ALT_DISTINCT_RAD, FK_CHECK_TOL_M

    obj = load_object("rugbyball")
    res = run_query(obj, seed=0, stages="ik")
    assert res.ik["success"]
    q = np.array(res.ik["q"])
    first = Candidate(res.grasp).with_ik(IKOutcome(q=q, max_error_m=res.ik["max_error_m"], iterations=1))
    stages = ("contacts", "ik", "plan")

    def query(pipe, session):
        return _Query(obj, pipe, 0, stages, default_description(), False, session, time.perf_counter())

    with Session() as session:
        st = query(resolve_pipeline({"search": {"ik_alternatives": 2}}), session)
        alts = list(st.ik.alternatives(first, session, 2))
        assert alts, "the rugby ball's grasp has more than one IK solution"
        world, model = session.world, session.model
        sides = {s: model.indices([*model.arm_joints[s], *(j for f in model.finger_joints[s].values() for j in f)])
                 for s in ("right", "left")}
        per_side = {"right": 0, "left": 0}
        for a in alts:
            assert a.ok and a.max_error_m <= FK_CHECK_TOL_M
            changed = [s for s, idx in sides.items() if np.abs(a.q[idx] - q[idx]).max() > ALT_DISTINCT_RAD]
            assert len(changed) == 1  # one hand at a time, the other as it was
            other = "left" if changed[0] == "right" else "right"
            assert np.abs(a.q[sides[other]] - q[sides[other]]).max() < 1e-12
            per_side[changed[0]] += 1
            pts = world.contact_points(a.q)
            for k, s in enumerate(("right", "left")):
                for i, f in enumerate(FINGERS):
                    assert np.linalg.norm(pts[(s, f)] - res.grasp.points[3 * k + i]) <= FK_CHECK_TOL_M
            assert world.collisions(a.q, allowed_object_links=world.touch_links) == []
        assert max(per_side.values()) <= 2
        for i, a in enumerate(alts):  # distinct from each other too
            for b in alts[:i]:
                assert np.abs(a.q - b.q).max() > ALT_DISTINCT_RAD
        none = query(resolve_pipeline({"search": {"ik_alternatives": 0}}), session)
        assert list(none.ik.alternatives(first, session, 0)) == []

        # the first has no path, the next one has: that one is reported
        st = query(resolve_pipeline({"search": {"ik_alternatives": 2}}), session)
        tried = []

        def plan_and_execute(c):
            tried.append(c.ik)
            return len(tried) == 2

        st.plan_and_execute = plan_and_execute
        assert st.plan_candidate(first)
        assert tried[0] is first.ik and np.allclose(tried[1].q, alts[0].q)
        assert st.result.ik["q"] == [float(v) for v in alts[0].q] and st.counts["ik_calls"] == 1
        assert st.result.timings.ik > 0
        tried.clear()
        st.plan_and_execute = lambda c: tried.append(c.ik) or False  # no path for any
        assert not st.plan_candidate(first)
        assert len(tried) == 1 + len(alts)

        # a candidate whose IK fails leaves its reason in the notes (bench plan --per-query shows it),
        # and a fresh failure of one hand's triplet is reported to the search
        fresh = query(resolve_pipeline({}), session)
        fresh.exclusion = TripletExclusion(np.zeros((0, 3)), 0.0)
        failed = IKOutcome(failure=Failure.IK_COLLISION, reason="right: in collision", q=q, max_error_m=0.012,
                           iterations=3, failed_side="right", failed_fresh=True)
        fresh.ik.run = lambda cand, session: failed
        assert not fresh.try_candidate(res.grasp)
        assert fresh.result.notes["ik"] == "right: in collision" and not fresh.result.ik["success"]
        assert tuple(int(i) for i in res.grasp.cloud_indices[:3]) in fresh.exclusion._failed["right"]
        fresh.ik.run = lambda cand, session: first.ik  # a later candidate is solved: no stale reason
        fresh.plan = None
        assert fresh.try_candidate(res.grasp)
        assert "ik" not in fresh.result.notes and fresh.result.ik["success"]


def test_a_fresh_process_gives_the_warm_sessions_answer():
    """A fresh ``toolkit grasp`` loads the IK's tables and compiled kernels (about 2 s) before
    the stages run (IKStage.warm_up), not inside the first IK call's time budget: its answer
    is the one a warm session gives (the angry bird's seed-0 grasp differed before), and the
    warm-up is made once per session and solver."""
    import json
    import subprocess
    import sys

    from toolkit.objects import load_object
    from toolkit.query import run_query
    from toolkit.stages import Session

    p = subprocess.run([sys.executable, "-m", "toolkit", "grasp", "angrybird", "--stages", "ik", "--json"],
                       capture_output=True, text=True)
    assert p.returncode in (0, 1), p.stderr[-2000:]
    cold = json.loads(p.stdout)
    with Session() as session:
        run_query("rugbyball", seed=1, stages="ik", session=session)
        assert session.warmed == {"AnalyticPalmLM"}
        warm = run_query(load_object("angrybird"), seed=0, stages="ik", session=session).to_json()
    assert cold["ik"]["success"] and warm["ik"]["success"]
    assert np.array_equal(np.array(cold["ik"]["q"]), np.array(warm["ik"]["q"]))
