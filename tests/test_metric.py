"""Property tests of the Ferrari-Canny metric (toolkit/contacts/metric.py).

Unless a test says otherwise a grasp is six points on an ellipsoid (semi-axes 0.15, 0.095,
0.095 m, the rugby ball) centred at ``CENTRE``, with their true outward normals; torques are
taken about the centre and divided by ``L`` = 0.15 m; mu = 0.4 and 8 cone edges.

What is and is not invariant (the reason for the tolerances below):

* translation of points, normals and torque origin together: exactly invariant in exact
  arithmetic (the wrenches do not change), so rel 1e-9;
* permutation of the contacts: the same wrench rows in another order. The verdict is identical;
  qhull's facet arithmetic depends on the input order, so the value may differ in the last
  bits (measured 7e-17 absolute on 3 of 226 grasps): rel 1e-12;
* rotation: the linearised cone's edges start at a tangent ``t1 = n x h`` with a fixed helper
  ``h`` (x, or y when |n_x| >= 0.9), so a rotated grasp gets its cone edges at other phases and
  a different polytope.  Exactly invariant (rel 1e-9) only for rotations that carry the helper
  onto itself: rotations about x when every |n_x| < 0.9 (then t1' = R t1, t2' = R t2).
  For a general rotation the value is only bracketed: every E-gon of radius mu contains the
  disc of radius mu cos(pi/E), which contains the E-gon of that radius at any phase, so
  Q(grasp, mu cos(pi/E)) <= Q(rotated grasp, mu) <= Q(grasp, mu / cos(pi/E)).
  Measured on 226 random force-closure grasps: median relative change 2.5 %, 95th percentile
  33 %, worst 148 % (absolute up to 0.013 on values near 0.05), so no tight tolerance is honest.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize
from scipy.spatial import ConvexHull
from scipy.spatial.transform import Rotation

from toolkit.contacts.metric import (
    FerrariCanny,
    hull_epsilon,
    hull_nearest_facets,
    primitive_wrenches,
    strict_force_closure,
    weak_directions,
)
from toolkit.contacts.types import Quality
from toolkit.query import run_query

SEMI_AXES = np.array([0.15, 0.095, 0.095])
CENTRE = np.array([0.1, 0.55, 0.3])
L = 0.15
MU = 0.4
EDGES = 8
HYP = settings(max_examples=40, deadline=None, derandomize=True, database=None)
seeds = st.integers(min_value=0, max_value=2**32 - 1)


# ---------------------------------------------------------------- helpers


def ellipsoid_contacts(rng: np.random.Generator, k: int = 6, semi=SEMI_AXES, centre=CENTRE):
    """k random points on an ellipsoid surface and their true outward unit normals, (k,3) each."""
    u = rng.normal(size=(k, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    p = u * semi
    n = p / semi**2
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    return p + centre, n


def metric(mu=MU, edges=EDGES, origin="object", threshold=0.03, screen_directions=256) -> FerrariCanny:
    return FerrariCanny(
        FerrariCanny.Config(
            mu=mu, cone_edges=edges, torque_scale_m=L, torque_origin=origin, threshold=threshold,
            screen_directions=screen_directions,
        )
    )


def quality(points, normals, mu=MU, edges=EDGES, centre=CENTRE, **kw) -> Quality:
    return metric(mu, edges, **kw).evaluate(points, normals, centre, 1.0)


def reference_wrenches(points, normals, mu, edges, origin, scale) -> np.ndarray:
    """Cone-edge wrenches from first principles, one contact and one edge at a time.

    Outward normal n (normalised here); the documented reference tangent t1 = n x h / |n x h|
    with helper h = x, or y when |n_x| >= 0.9; edge k is t1 rotated about n by 2 pi k / E
    (right-handed, scipy Rotation); the force presses inward with unit normal component,
    f = -n + mu t; torque (p - o) x f / scale.  Rows contact-major, edges in order k."""
    rows = []
    for p, n in zip(np.asarray(points, float), np.asarray(normals, float)):
        n = n / np.linalg.norm(n)
        h = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        t1 = np.cross(n, h)
        t1 /= np.linalg.norm(t1)
        angles = 2.0 * np.pi * np.arange(edges) / edges
        t = Rotation.from_rotvec(n[None, :] * angles[:, None]).apply(t1)  # (E, 3)
        f = -n + mu * t
        rows.append(np.concatenate([f, np.cross(p - origin, f) / scale], axis=1))
    return np.concatenate(rows)


def plain_hull(W: np.ndarray):
    """(origin strictly inside?, max facet offset, epsilon) from scipy's ConvexHull, default options."""
    hull = ConvexHull(W)
    off = hull.equations[:, -1]  # unit normal . x + offset <= 0 inside
    inside = bool((off < 0).all())
    return inside, float(off.max()), float(max(0.0, (-off).min())) if inside else 0.0


def octahedral_grasp():
    """Six contacts at +-x, +-y, +-z of the unit sphere, outward normals = positions."""
    P = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], dtype=float)
    return P, P.copy()


def fc_grasp(seed: int, mu=MU):
    """A random ellipsoid grasp in force closure at ``mu`` (deterministic in ``seed``)."""
    rng = np.random.default_rng(seed)
    for _ in range(200):
        p, n = ellipsoid_contacts(rng)
        if quality(p, n, mu=mu).force_closure:
            return p, n
    raise AssertionError("no force-closure grasp found")  # pragma: no cover


# ---------------------------------------------------------------- the cone wrenches


@given(seed=seeds, edges=st.sampled_from([3, 4, 8, 16]), mu=st.sampled_from([0.1, 0.4, 1.0]))
@HYP
def test_primitive_wrenches_match_first_principles(seed, edges, mu):
    rng = np.random.default_rng(seed)
    p = rng.normal(size=(6, 3))
    n_raw = rng.normal(size=(6, 3)) * rng.uniform(0.5, 2.0, size=(6, 1))  # not unit: must be normalised
    o = rng.normal(size=3)
    W = primitive_wrenches(p, n_raw, mu, edges, o, 0.3)
    assert W.shape == (6 * edges, 6)
    np.testing.assert_allclose(W, reference_wrenches(p, n_raw, mu, edges, o, 0.3), atol=1e-12)
    # the properties themselves, contact by contact
    n = n_raw / np.linalg.norm(n_raw, axis=1, keepdims=True)
    F = W[:, :3].reshape(6, edges, 3)
    T = W[:, 3:].reshape(6, edges, 3)
    np.testing.assert_allclose(np.einsum("kej,kj->ke", F, n), -1.0, atol=1e-12)  # unit normal push
    tang = F + n[:, None, :]
    np.testing.assert_allclose(np.linalg.norm(tang, axis=2), mu, rtol=1e-12)
    step = np.einsum("kej,kej->ke", tang, np.roll(tang, -1, axis=1)) / mu**2
    np.testing.assert_allclose(step, np.cos(2 * np.pi / edges), atol=1e-12)  # equally spaced
    turn = np.einsum("kej,kj->ke", np.cross(tang, np.roll(tang, -1, axis=1)), n)
    assert (turn > 0).all()  # counter-clockwise about the outward normal
    np.testing.assert_allclose(T, np.cross((p - o)[:, None, :], F) / 0.3, atol=1e-12)


# ---------------------------------------------------------------- not in force closure -> 0


def _assert_zero(q: Quality):
    assert q.value == 0.0 and q.force_closure is False and not q.accepted


def test_all_normals_the_same_way_is_not_force_closure():
    rng = np.random.default_rng(0)
    p, _ = ellipsoid_contacts(rng)
    n = np.tile([0.0, 0.0, 1.0], (6, 1))
    _assert_zero(quality(p, n))
    # however large the friction, every force has f . n = -1 along the common normal,
    # so no positive combination sums to zero force
    _assert_zero(quality(p, n, mu=5.0))


def test_one_hemisphere_with_tiny_friction_is_not_force_closure():
    # normals with n_z >= 0.1 and mu = 0.01: every force has f_z <= -0.1 + 0.01 < 0
    rng = np.random.default_rng(1)
    u = rng.normal(size=(6, 3))
    u[:, 2] = np.abs(u[:, 2])
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    u[:, 2] = np.maximum(u[:, 2], 0.2)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    assert (u[:, 2] >= 0.1).all()
    _assert_zero(quality(0.15 * u, u, mu=0.01, centre=np.zeros(3)))


@pytest.mark.parametrize("origin_offset", [0.0, 0.05])
def test_collinear_contacts_score_zero_without_error(origin_offset):
    # no force applied on a line has a moment about that line: W lies in a hyperplane
    rng = np.random.default_rng(2)
    p = np.zeros((6, 3))
    p[:, 0] = np.linspace(-0.12, 0.12, 6)
    n = rng.normal(size=(6, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    _assert_zero(quality(p, n, centre=np.array([0.0, origin_offset, 0.0])))
    # the hull alone on this rank-deficient set: 0, no QhullError
    W = primitive_wrenches(p, n, MU, EDGES, np.zeros(3), L)
    assert np.linalg.matrix_rank(W) < 6
    assert hull_epsilon(W) == 0.0


def test_coincident_contacts_score_zero():
    rng = np.random.default_rng(3)
    n = rng.normal(size=(6, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    p = np.tile([0.1, 0.0, 0.0], (6, 1))
    _assert_zero(quality(p, n, centre=np.zeros(3)))
    # fully degenerate: one point, one normal
    _assert_zero(quality(np.zeros((6, 3)), np.tile([0.0, 0.0, 1.0], (6, 1)), centre=np.zeros(3)))
    assert hull_epsilon(primitive_wrenches(p, n, MU, EDGES, np.zeros(3), L)) == 0.0


def test_hull_epsilon_is_zero_when_origin_is_outside():
    rng = np.random.default_rng(4)
    W = np.abs(rng.normal(size=(40, 6))) + 0.1  # every wrench in the positive orthant
    assert hull_epsilon(W) == 0.0
    assert not strict_force_closure(W)


def test_fewer_than_seven_wrenches_are_never_force_closure():
    assert not strict_force_closure(np.eye(6))
    # the 7-point simplex around the origin is, and its Q1 is its inradius 1/sqrt(41)
    # (the facet opposite e1 is -6 x1 + x2 + ... + x6 = 1)
    S = np.vstack([np.eye(6), -np.ones((1, 6))])
    assert strict_force_closure(S)
    assert hull_epsilon(S) == pytest.approx(1 / np.sqrt(41), rel=1e-12)


# ---------------------------------------------------------------- invariances


@given(seed=seeds, shift=st.tuples(*[st.floats(-2.0, 2.0)] * 3))
@HYP
def test_translation_leaves_value_unchanged(seed, shift):
    t = np.array(shift)
    p, n = ellipsoid_contacts(np.random.default_rng(seed))  # any grasp, in closure or not
    for origin in ("object", "contacts"):
        q0 = quality(p, n, origin=origin)
        q1 = quality(p + t, n, centre=CENTRE + t, origin=origin)
        assert q1.force_closure == q0.force_closure
        assert q1.value == pytest.approx(q0.value, rel=1e-9, abs=1e-12)


@given(seed=seeds, angle=st.floats(-np.pi, np.pi), shift=st.tuples(*[st.floats(-1.0, 1.0)] * 3))
@HYP
def test_rotation_about_the_helper_axis_is_exactly_invariant(seed, angle, shift):
    """Rotations about x map every tangent basis onto the rotated one when all |n_x| < 0.9."""
    p, n = ellipsoid_contacts(np.random.default_rng(seed))
    assume((np.abs(n[:, 0]) < 0.85).all())
    R = Rotation.from_rotvec([angle, 0.0, 0.0]).as_matrix()
    t = np.array(shift)
    for origin in ("object", "contacts"):
        q0 = quality(p, n, origin=origin)
        q1 = quality(p @ R.T + t, n @ R.T, centre=R @ CENTRE + t, origin=origin)
        assert q1.force_closure == q0.force_closure
        assert q1.value == pytest.approx(q0.value, rel=1e-9, abs=1e-12)
        if origin == "contacts":
            np.testing.assert_allclose(q1.torque_origin, R @ q0.torque_origin + t, atol=1e-12)


@given(seed=seeds, rot=st.integers(0, 2**32 - 1), edges=st.sampled_from([4, 8]))
@HYP
def test_general_rotation_is_bracketed_by_shrunk_and_grown_cones(seed, rot, edges):
    p, n = ellipsoid_contacts(np.random.default_rng(seed))
    R = Rotation.random(random_state=np.random.default_rng(rot)).as_matrix()
    c = np.cos(np.pi / edges)
    q_rot = quality(p @ R.T, n @ R.T, edges=edges, centre=R @ CENTRE).value
    lo = quality(p, n, mu=MU * c, edges=edges).value
    hi = quality(p, n, mu=MU / c, edges=edges).value
    assert lo - 1e-9 <= q_rot <= hi + 1e-9


@given(seed=seeds, perm=st.permutations(range(6)))
@HYP
def test_permuting_contacts_keeps_verdict_and_value(seed, perm):
    p, n = ellipsoid_contacts(np.random.default_rng(seed))
    perm = list(perm)
    for origin in ("object", "contacts"):
        q0 = quality(p, n, origin=origin)
        q1 = quality(p[perm], n[perm], origin=origin)
        assert q1.force_closure == q0.force_closure
        assert q1.value == pytest.approx(q0.value, rel=1e-12, abs=1e-15)


# ---------------------------------------------------------------- monotonicity


@given(seed=seeds)
@HYP
def test_more_friction_never_lowers_the_value(seed):
    p, n = ellipsoid_contacts(np.random.default_rng(seed))
    q = [quality(p, n, mu=m) for m in (0.2, 0.4, 0.8)]
    assume(q[0].force_closure)
    assert q[1].force_closure and q[2].force_closure  # more friction never breaks closure
    assert q[0].value <= q[1].value + 1e-12 and q[1].value <= q[2].value + 1e-12


@given(seed=seeds)
@settings(max_examples=20, deadline=None, derandomize=True, database=None)
def test_more_cone_edges_never_lower_the_value(seed):
    """4, 8, 16 edges at angles 2 pi k / E: each edge set contains the previous one, so do the hulls."""
    p, n = ellipsoid_contacts(np.random.default_rng(seed))
    q4, q8, q16 = (quality(p, n, edges=e) for e in (4, 8, 16))
    assume(q4.force_closure)
    assert q8.force_closure and q16.force_closure
    assert q4.value <= q8.value + 1e-12 and q8.value <= q16.value + 1e-12


# ---------------------------------------------------------------- an independent epsilon


def test_agrees_with_plain_qhull_epsilon_on_200_force_closure_grasps():
    rng = np.random.default_rng(20240601)
    fm = metric()
    n_fc = n_tried = 0
    worst = 0.0
    while n_fc < 200:
        n_tried += 1
        p, n = ellipsoid_contacts(rng)
        W = reference_wrenches(p, n, MU, EDGES, CENTRE, L)
        inside, off, eps = plain_hull(W)
        if not inside:
            continue
        n_fc += 1
        q = fm.evaluate(p, n, CENTRE, 1.0)
        assert q.force_closure
        worst = max(worst, abs(q.value - eps))
        if n_fc % 10 == 0:  # the hull step alone, on the test's own wrenches
            worst = max(worst, abs(hull_epsilon(W) - eps))
    assert worst <= 1e-6
    assert n_tried < 400  # about 3 in 4 random rugby-ball grasps are in closure at mu = 0.4


def test_strict_force_closure_agrees_with_origin_strictly_inside_hull():
    rng = np.random.default_rng(7)
    counts = {True: 0, False: 0}
    borderline = 0
    for _ in range(300):
        p, n = ellipsoid_contacts(rng)
        mu = float(rng.choice([0.05, 0.1, 0.2, 0.4, 0.8]))
        edges = int(rng.choice([4, 8]))
        W = primitive_wrenches(p, n, mu, edges, CENTRE, L)
        inside, off, _ = plain_hull(W)
        if abs(off) < 1e-9:  # origin on the boundary to rounding: no verdict to compare
            borderline += 1
            continue
        assert strict_force_closure(W) == inside, (mu, edges, off)
        counts[inside] += 1
    assert borderline <= 3
    assert counts[True] >= 50 and counts[False] >= 50


def _thin_octahedral(delta: float):
    """Octahedral contacts with the +-y, +-z pairs pulled to +-delta from the x axis: still
    in force closure (friction at those four resists torque about x, with arm delta), and
    Q1 = mu * delta (L = 1): a thin grasp, strictly interior by a margin of 4e-5 at delta=1e-4."""
    P, N = octahedral_grasp()
    P[2:] *= delta
    return primitive_wrenches(P, N, MU, 8, np.zeros(3), 1.0)


def test_thin_but_interior_grasp_is_force_closure_at_delta_3e_4():
    W = _thin_octahedral(3e-4)
    inside, off, eps = plain_hull(W)
    assert inside and off < -1e-4
    assert strict_force_closure(W)
    assert hull_epsilon(W) == pytest.approx(eps, rel=1e-6)


def test_thin_but_interior_grasp_is_force_closure_at_delta_1e_4():
    W = _thin_octahedral(1e-4)
    inside, off, eps = plain_hull(W)
    assert inside and off < -3e-5  # qhull: origin 4e-5 inside; W has full rank (sigma_min 1.6e-4)
    assert np.linalg.matrix_rank(W) == 6
    assert strict_force_closure(W)


# ---------------------------------------------------------------- known cases


def test_octahedral_squeeze_value_derived_by_hand():
    """Six contacts at +-x, +-y, +-z of the unit sphere, L = 1, origin at the centre.

    Normal forces all pass through the centre, so torques come from friction only:
    contact n, edge t gives w = (-n + mu t, mu n x t).  In the pure-torque direction
    u* = (0, b), b = (1,1,1)/sqrt(3): u*.w = mu t.(b x n); b x n has length sqrt(2/3) and points
    along a diagonal of the contact's tangent plane.  The edges start on a coordinate axis
    (t1 = n x h with h a coordinate axis), so with 8 edges a diagonal edge exists and
    h(u*) = mu sqrt(2/3); with 4 edges only axis edges exist and h(u*) = mu / sqrt(3).
    Q1 <= h(u*) for any direction; qhull must find exactly this facet, and an independent
    search over the 6-sphere (no qhull) finds no direction with a smaller support."""
    P, N = octahedral_grasp()
    fm = FerrariCanny(FerrariCanny.Config(mu=MU, cone_edges=8, torque_scale_m=1.0, threshold=0.0))
    q = fm.evaluate(P, N, np.zeros(3), 1.0)
    assert q.force_closure and q.accepted
    expected8 = MU * np.sqrt(2.0 / 3.0)
    assert q.value == pytest.approx(expected8, rel=1e-9)

    expected4 = MU / np.sqrt(3.0)
    W4 = primitive_wrenches(P, N, MU, 4, np.zeros(3), 1.0)
    assert hull_epsilon(W4) == pytest.approx(expected4, rel=1e-9)

    b = np.ones(3) / np.sqrt(3.0)
    ustar = np.concatenate([np.zeros(3), b])
    W8 = primitive_wrenches(P, N, MU, 8, np.zeros(3), 1.0)
    assert (W8 @ ustar).max() == pytest.approx(expected8, rel=1e-12)
    assert (W4 @ ustar).max() == pytest.approx(expected4, rel=1e-12)
    # u* is a facet normal: the wrenches on the supporting hyperplane span a 5-flat
    on = W8[np.isclose(W8 @ ustar, expected8, atol=1e-12)]
    assert np.linalg.matrix_rank(on[1:] - on[0]) == 5

    for W, expected in ((W8, expected8), (W4, expected4)):
        assert _min_support_local_search(W) == pytest.approx(expected, rel=1e-6)


def _min_support_local_search(W: np.ndarray, n_dirs: int = 100_000, n_starts: int = 20) -> float:
    """min over unit u of max_j u . w_j without qhull: random directions, then SLSQP on
    min s  s.t.  W u <= s, |u| = 1 from the best starts."""
    U = np.random.default_rng(0).normal(size=(n_dirs, 6))
    U /= np.linalg.norm(U, axis=1, keepdims=True)
    h = (U @ W.T).max(axis=1)
    best = float(h.min())
    cons = [
        {"type": "ineq", "fun": lambda x: x[6] - W @ x[:6], "jac": lambda x: np.c_[-W, np.ones(len(W))]},
        {"type": "eq", "fun": lambda x: x[:6] @ x[:6] - 1.0, "jac": lambda x: np.r_[2 * x[:6], 0.0]},
    ]
    for u0 in U[np.argsort(h)[:n_starts]]:
        r = minimize(
            lambda x: x[6], np.r_[u0, (W @ u0).max()], jac=lambda x: np.r_[np.zeros(6), 1.0],
            method="SLSQP", constraints=cons, options={"ftol": 1e-14, "maxiter": 500},
        )
        u = r.x[:6] / np.linalg.norm(r.x[:6])
        best = min(best, float((W @ u).max()))
    return best


def test_octahedral_cone_edges_4_8_16():
    """Edge sets are nested (4 in 8 in 16), so the values cannot decrease; 4 -> 8 strictly
    (mu/sqrt3 -> mu sqrt(2/3)); 8 -> 16 is equal here because the closest facet's support is
    already reached at the diagonal edge that all three share."""
    P, N = octahedral_grasp()
    v = [hull_epsilon(primitive_wrenches(P, N, MU, e, np.zeros(3), 1.0)) for e in (4, 8, 16)]
    assert v[0] < v[1] - 0.05
    assert v[1] <= v[2] + 1e-12
    assert v[2] == pytest.approx(MU * np.sqrt(2.0 / 3.0), rel=1e-9)


def test_one_antipodal_pair_is_not_force_closure():
    P, N = octahedral_grasp()
    for idx in ([0, 1], [2, 3], [4, 5]):
        fm = FerrariCanny(FerrariCanny.Config(mu=0.8, torque_scale_m=1.0))
        _assert_zero(fm.evaluate(P[idx], N[idx], np.zeros(3), 1.0))
        W = primitive_wrenches(P[idx], N[idx], 0.8, 8, np.zeros(3), 1.0)
        # no torque about the line through the pair: rank 5
        assert np.linalg.matrix_rank(W) == 5


# ---------------------------------------------------------------- the upper-bound screen


def test_screen_rejects_only_grasps_really_below_threshold():
    rng = np.random.default_rng(11)
    thr = 0.05  # near the median Q1 of random rugby-ball grasps: both branches are exercised
    fm = metric(threshold=thr)
    screened_out = passed = 0
    for _ in range(150):
        p, n = ellipsoid_contacts(rng)
        full = fm.evaluate(p, n, CENTRE, 1.0)
        scr = fm.evaluate(p, n, CENTRE, 1.0, screen=True)
        assert scr.force_closure == full.force_closure
        if not full.force_closure:
            assert scr.value == 0.0
            continue
        assert scr.value >= full.value - 1e-12  # the screen is an upper bound of Q1
        if scr.value < thr:
            screened_out += 1
            assert full.value < thr and not scr.accepted and not full.accepted
        else:
            passed += 1
            assert scr.value == full.value  # a hull was built: the exact value
            assert scr.accepted == full.accepted
    assert screened_out >= 10 and passed >= 10


def test_nearest_facets_are_supporting_planes_at_their_distance():
    """hull_nearest_facets: the first distance is Q1; each normal is a unit direction along which
    the wrenches reach exactly that facet's distance (the support function), in increasing order."""
    rng = np.random.default_rng(5)
    checked = 0
    for _ in range(40):
        p, n = ellipsoid_contacts(rng)
        W = primitive_wrenches(p, n, MU, EDGES, CENTRE, 1.0)
        value, normals, dist = hull_nearest_facets(W, 6)
        assert value == hull_epsilon(W)
        if value == 0.0:
            continue
        checked += 1
        assert dist[0] == pytest.approx(value, abs=1e-12) and np.all(np.diff(dist) >= 0)
        assert np.allclose(np.linalg.norm(normals, axis=1), 1.0)
        assert np.allclose((W @ normals.T).max(axis=0), dist, atol=1e-9)
    assert checked >= 10


def test_learned_facets_skip_hulls_without_changing_the_grasps(monkeypatch):
    """The search screens later pairs along the nearest facets of hulls below the threshold,
    looks for weak directions and bounds Q1 by circumscribed 4-edge cones first: on the pan (most
    pairs just below the threshold) the same grasps come out as with none of these, with several
    times fewer hulls of the 48 wrenches or of the 24 of the bound."""
    import toolkit.contacts.search as search

    def run(learn: int, bound: bool):
        calls = []
        real = search.hull_nearest_facets

        def counted(W, k):
            calls.append(1)
            return real(W, k)

        monkeypatch.setattr(search, "LEARN_PER_HULL", learn)
        monkeypatch.setattr(search, "LEARN_FROM_GATES", bound)
        monkeypatch.setattr(search, "BOUND_CONES", bound)
        monkeypatch.setattr(search, "WEAK_SEEDS", 2 if bound else 0)
        monkeypatch.setattr(search, "PRE_SEEDS", 1 if bound else 0)
        monkeypatch.setattr(search, "hull_nearest_facets", counted)
        out = [run_query("pan", seed=s, stages="contacts") for s in (0, 3)]
        monkeypatch.undo()
        return [(r.grasp.cloud_indices.tolist(), r.counts["pairs_tested"]) for r in out], len(calls)

    grasps_off, hulls_off = run(0, False)
    grasps_on, hulls_on = run(search.LEARN_PER_HULL, True)
    assert grasps_on == grasps_off
    assert hulls_on * 3 <= hulls_off, (hulls_on, hulls_off)


def test_weak_directions_prove_q1_below_the_threshold_and_only_then():
    """weak_directions returns unit directions along which W's support is below the threshold,
    so never for a grasp whose Q1 reaches it; seeded by the circumscribed bound's nearest facets
    it finds one for most grasps just below the threshold."""
    rng = np.random.default_rng(21)
    found = tried = 0
    for _ in range(200):
        p, n = ellipsoid_contacts(rng)
        W = primitive_wrenches(p, n, MU, 8, CENTRE, 0.15)
        if not strict_force_closure(W):
            continue
        q = hull_epsilon(W)
        _, seeds, _ = hull_nearest_facets(primitive_wrenches(p, n, MU * np.sqrt(2.0), 4, CENTRE, 0.15), 2)
        assert len(weak_directions(W, seeds, 0.999 * q)) == 0
        weak = weak_directions(W, seeds, 1.05 * q, k=5)
        tried += 1
        if len(weak):
            found += 1
            assert len(weak) <= 5 and np.allclose(np.linalg.norm(weak, axis=1), 1.0)
            support = (W @ weak.T).max(axis=0)
            assert np.all(support < 1.05 * q) and np.all(support >= q - 1e-12) and np.all(np.diff(support) >= 0)
    assert tried >= 30 and found >= 0.5 * tried, (found, tried)
    assert len(weak_directions(W[:16], seeds, 1.0)) == 0  # too few wrenches for a subset


def test_circumscribed_four_edge_cones_bound_q1_from_above():
    """The search's cheap bound: pyramids of 4 edges and half-width mu sqrt(2) contain the
    friction cone, so their Q1 is never below that of 8 (or 16) edges; and not far above."""
    rng = np.random.default_rng(9)
    ratios = []
    for _ in range(60):
        p, n = ellipsoid_contacts(rng)
        outer = hull_epsilon(primitive_wrenches(p, n, MU * np.sqrt(2.0), 4, CENTRE, 1.0))
        for edges in (8, 16):
            q = hull_epsilon(primitive_wrenches(p, n, MU, edges, CENTRE, 1.0))
            assert outer >= q - 1e-12
            if q > 0 and edges == 8:
                ratios.append(outer / q)
    assert len(ratios) >= 10 and np.median(ratios) < 1.6


def test_screen_off_when_no_directions():
    p, n = fc_grasp(5)
    fm = metric(threshold=10.0, screen_directions=0)
    assert fm.evaluate(p, n, CENTRE, 1.0, screen=True).value == fm.evaluate(p, n, CENTRE, 1.0).value


# ---------------------------------------------------------------- threshold and accepted


@pytest.mark.parametrize(
    "fc, value, threshold, accepted",
    [(True, 0.05, 0.03, True), (True, 0.03, 0.03, True), (True, 0.02, 0.03, False),
     (False, 0.0, 0.0, False), (False, 0.5, 0.03, False), (True, 0.0, 0.0, True)],
)
def test_quality_accepted_truth_table(fc, value, threshold, accepted):
    q = Quality("ferrari_canny", value, fc, MU, EDGES, L, np.zeros(3), threshold)
    assert q.accepted is accepted


def test_evaluate_threshold_and_accepted():
    p, n = fc_grasp(9)
    v = quality(p, n).value
    assert v > 0
    for thr, acc in ((0.0, True), (v, True), (v * (1 - 1e-9), True), (v * (1 + 1e-9), False), (1.0, False)):
        q = quality(p, n, threshold=thr)
        assert q.value == v and q.threshold == thr and q.accepted is acc
        assert (q.mu, q.cone_edges, q.torque_scale_m, q.metric) == (MU, EDGES, L, "ferrari_canny")
    # a non-closure grasp is rejected even at threshold 0
    bad = quality(p, np.tile([0.0, 0.0, 1.0], (6, 1)), threshold=0.0)
    assert bad.value == 0.0 and not bad.accepted


def test_default_torque_scale_is_the_object_radius():
    p, n = fc_grasp(13)
    fm = FerrariCanny(FerrariCanny.Config())
    q = fm.evaluate(p, n, CENTRE, 0.2)
    assert q.torque_scale_m == 0.2
    np.testing.assert_array_equal(q.torque_origin, CENTRE)
    assert q.value == pytest.approx(hull_epsilon(primitive_wrenches(p, n, 0.4, 8, CENTRE, 0.2)), rel=1e-12)
    qc = FerrariCanny(FerrariCanny.Config(torque_origin="contacts")).evaluate(p, n, CENTRE, 0.2)
    np.testing.assert_allclose(qc.torque_origin, p.mean(axis=0))


def test_bench_metric_reports_the_gate_warm_and_after_hulls_and_agrees_with_plain_qhull():
    from toolkit.bench import bench_metric

    rows = bench_metric(n_grasps=12, seed=1)
    assert [r["cone_edges"] for r in rows] == [4, 8, 16]
    for r in rows:
        assert r["force_closure"] == 12 and r["grasps_drawn"] >= 12
        assert r["max_abs_diff"] < 1e-6
        assert 0 < r["gate_us_median"] and 0 < r["gate_after_hull_us_median"]
        assert r["q1_ms_median"] > 0 and r["plain_qhull_ms_median"] > 0


def test_a_failed_gate_names_a_direction_no_wrench_reaches_along():
    """force_closure_gate: when the NNLS shows the origin outside conv(W), the direction it
    returns is a unit vector along which no wrench reaches above 0 (so the search may reject,
    without a gate, any pair whose support along it is below the threshold); a grasp in force
    closure passes with no direction."""
    from toolkit.contacts.metric import force_closure_gate, strict_force_closure

    rng = np.random.default_rng(11)
    n_out = 0
    for k in range(300):
        W = rng.normal(size=(int(rng.integers(7, 49)), 6))
        if k % 3:  # most of them pushed off the origin: not in force closure
            W = W + rng.uniform(0.2, 3.0) * rng.normal(size=6)
        closed, d = force_closure_gate(W)
        assert closed == strict_force_closure(W)
        if not closed and d is not None:
            n_out += 1
            assert abs(np.linalg.norm(d) - 1.0) < 1e-12
            assert (W @ d).max() <= 1e-9, (k, (W @ d).max())
        if closed:
            assert d is None
    assert n_out > 150, n_out


def test_scipys_private_solvers_are_checked_at_import(monkeypatch):
    """The NNLS and qhull wrappers of scipy's private modules are used only where they agree
    with the public nnls and ConvexHull (as on this scipy); one whose signature changed is not."""
    import toolkit.contacts.metric as metric

    assert metric._agrees_with_public_nnls() and metric._nnls_solution is metric._nnls_private
    assert metric._Qhull is not None and metric._qhull_agrees()

    def changed(*args):
        raise TypeError("_nnls() takes 2 positional arguments")

    monkeypatch.setattr(metric, "_nnls_core", changed)
    assert not metric._agrees_with_public_nnls()
    monkeypatch.setattr(metric, "_Qhull", changed)
    assert not metric._qhull_agrees()
