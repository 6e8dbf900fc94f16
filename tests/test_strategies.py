"""Conformance suite: every registered strategy of every contact-search family.

Each test is parametrized over ``REG.names()``, so a strategy registered later is tested
automatically.  Strategy-specific expectations (which rotations an approach rule is
equivariant under, which samplers are random) are tables keyed by name; a new name that is
not in a table gets the generic tests only.

Fixtures: the rugby ball, an ellipsoid 0.30 x 0.19 x 0.19 m (semi-axes 0.15, 0.095, 0.095)
at the robot description's object position, as 20 000 surface points with true normals.
Approach tests use 400-point clouds: ``bbox_closest_to_v`` is about O(n^2) (0.1 s at 400
points, 10 s at 4 000, 177 s at 20 000).
"""

from __future__ import annotations

import json
from math import comb

import numpy as np
import pydantic
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from toolkit.cloud import Cloud
from toolkit.contacts.sampling import FLAT_CAP_AXIAL, outward_axis
from toolkit.contacts.metric import hull_epsilon, primitive_wrenches
from toolkit.contacts.types import Approach, Quality, SearchContext, Slice, SliceSet, Triplets
from toolkit.errors import CloudError, ConfigError, InputError, ToolkitError
from toolkit.pipeline import resolve_pipeline
from toolkit.query import run_query
from toolkit.registry import Registry, Strategy, StrategyConfig
from toolkit.strategies import APPROACH, FAMILIES as FAMILIES_ALL, METRIC, PAIRING, SAMPLER, SLICER
from toolkit.robot.description import FINGERS, SIDES, default_description

SEMI = np.array([0.15, 0.095, 0.095])
DESC = default_description()
CTX = SearchContext.from_description(DESC)
CENTRE = np.asarray(DESC.object_position, float)
FAMILIES = dict(FAMILIES_ALL)  # every family: the contact search's, ik, planner and controller

# rotations of the whole scene (cloud, v, robot point) that each approach rule is equivariant
# under, with the tolerance measured for it ("any": every rotation; "z": about the vertical,
# because fixed_v uses world z as "up")
APPROACH_EQUIVARIANCE = {
    "closest_to_v": ("any", 1e-9),
    "longest_axis": ("any", 1e-9),
    "bbox_closest_to_v": ("any", 1e-6),  # open3d's minimal box: measured 5e-8 over 8 rotations
    "fixed_v": ("z", 1e-9),
}
# first axis expected for a cloud elongated along world y (v is world x)
FIRST_AXIS_FOR_Y_ELONGATED = {
    "closest_to_v": "x",  # closest to v wins over longest
    "bbox_closest_to_v": "x",
    "fixed_v": "x",
    "longest_axis": "y",
}
DETERMINISTIC_SAMPLERS: set[str] = set()  # samplers that ignore the rng (none yet)


# ---------------------------------------------------------------- clouds


def ellipsoid(n: int, semi=SEMI, centre=CENTRE, seed: int = 0) -> Cloud:
    rng = np.random.default_rng(seed)
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    p = u * semi
    nr = p / np.asarray(semi) ** 2
    nr /= np.linalg.norm(nr, axis=1, keepdims=True)
    return Cloud(p + centre, nr)


def rotated(cloud: Cloud, ctx: SearchContext, R: np.ndarray) -> tuple[Cloud, SearchContext]:
    """The whole scene rotated about the world origin: cloud, v and the robot point."""
    return Cloud(cloud.points @ R.T, cloud.normals @ R.T), SearchContext(R @ ctx.v, R @ ctx.robot_point, ctx.hand)


@pytest.fixture(scope="module")
def rugby() -> Cloud:
    return ellipsoid(20_000)


@pytest.fixture(scope="module")
def rugby_slices(rugby):
    """(axis, origin, robot direction, slice sets) of the default planar slicer along x."""
    ap = APPROACH.build("closest_to_v").compute(rugby, CTX)
    axis = ap.axes[0]
    assert abs(axis[0]) > 0.99
    sets = SLICER.build("planar").compute(rugby, axis, ap.origin, CTX)
    return axis, ap.origin, CTX.robot_direction(ap.origin, axis), sets


# ---------------------------------------------------------------- approach


@pytest.mark.parametrize("name", APPROACH.names())
def test_approach_output_contract(name):
    cloud = ellipsoid(400, semi=(0.15, 0.10, 0.07))
    ap = APPROACH.build(name).compute(cloud, CTX)
    assert isinstance(ap, Approach)
    k = ap.axes.shape[0]
    assert ap.axes.shape == (k, 3) and k >= 1
    np.testing.assert_allclose(np.linalg.norm(ap.axes, axis=1), 1.0, atol=1e-9)
    assert (ap.axes @ CTX.v >= -1e-12).all()  # +axis end is the right hand's
    np.testing.assert_allclose(ap.origin, cloud.points.mean(axis=0), atol=1e-12)
    assert ap.spread_m.shape == (k,) and np.isfinite(ap.spread_m).all() and (ap.spread_m >= 0).all()


@pytest.mark.parametrize("name", APPROACH.names())
def test_approach_same_input_same_output(name):
    cloud = ellipsoid(400, semi=(0.15, 0.10, 0.07))
    a = APPROACH.build(name).compute(cloud, CTX)
    b = APPROACH.build(name).compute(Cloud(cloud.points.copy(), cloud.normals.copy()), CTX)
    np.testing.assert_array_equal(a.axes, b.axes)
    np.testing.assert_array_equal(a.origin, b.origin)
    np.testing.assert_array_equal(a.spread_m, b.spread_m)


@pytest.mark.parametrize("name", APPROACH.names())
@pytest.mark.parametrize("k", range(3))
def test_approach_rotates_with_the_scene(name, k):
    if name not in APPROACH_EQUIVARIANCE:
        pytest.skip(f"no equivariance declared for approach {name!r}")
    group, tol = APPROACH_EQUIVARIANCE[name]
    rng = np.random.default_rng(100 + k)
    if group == "any":
        R = Rotation.random(random_state=rng).as_matrix()
    else:
        R = Rotation.from_rotvec([0.0, 0.0, rng.uniform(-np.pi, np.pi)]).as_matrix()
    cloud = ellipsoid(400, semi=(0.15, 0.10, 0.07), seed=k)  # three distinct principal axes
    strat = APPROACH.build(name)
    a = strat.compute(cloud, CTX)
    b = strat.compute(*rotated(cloud, CTX, R))
    want = a.axes @ R.T
    # an axis orthogonal to v satisfies a.v >= 0 both ways round: its sign is not part of the
    # contract (it is decided by the sign of rounding noise in a.v), so compare it up to sign
    free = np.abs(a.axes @ CTX.v) < 1e-9
    want[free] *= np.sign(np.sum(want[free] * b.axes[free], axis=1))[:, None]
    np.testing.assert_allclose(b.axes, want, atol=tol)
    np.testing.assert_allclose(b.origin, R @ a.origin, atol=1e-12)
    np.testing.assert_allclose(b.spread_m, a.spread_m, atol=1e-6)


def test_longest_axis_rotates_with_the_cloud_alone():
    """Rotating only the cloud (robot fixed): the PCA axes rotate, up to the sign set by v."""
    cloud = ellipsoid(400, semi=(0.15, 0.10, 0.07))
    R = Rotation.from_euler("xyz", [0.4, -0.3, 0.7]).as_matrix()
    a = APPROACH.build("longest_axis").compute(cloud, CTX)
    b = APPROACH.build("longest_axis").compute(Cloud(cloud.points @ R.T, cloud.normals @ R.T), CTX)
    np.testing.assert_allclose(np.abs(np.sum(b.axes * (a.axes @ R.T), axis=1)), 1.0, atol=1e-9)


@pytest.mark.parametrize("name", APPROACH.names())
def test_approach_x_elongated_cloud_gives_x_first(name):
    ap = APPROACH.build(name).compute(ellipsoid(400), CTX)
    assert ap.axes[0] @ np.array([1.0, 0.0, 0.0]) > 0.99


@pytest.mark.parametrize("name", APPROACH.names())
def test_approach_y_elongated_cloud(name):
    if name not in FIRST_AXIS_FOR_Y_ELONGATED:
        pytest.skip(f"no expectation declared for approach {name!r}")
    ap = APPROACH.build(name).compute(ellipsoid(400, semi=(0.10, 0.16, 0.07)), CTX)
    want = {"x": [1.0, 0.0, 0.0], "y": [0.0, 1.0, 0.0]}[FIRST_AXIS_FOR_Y_ELONGATED[name]]
    assert abs(ap.axes[0] @ np.array(want)) > 0.99


# ---------------------------------------------------------------- slicer


def _plane_s(ss: SliceSet, sl: Slice, s: np.ndarray) -> float:
    """Signed position along the axis (from O) of a slice's plane."""
    return float(s.max() - sl.offset_m) if ss.side == "right" else float(s.min() + sl.offset_m)


def _check_slices(cloud: Cloud, sets, axis, origin, slicer, n_max: int | None):
    assert set(sets) == {"right", "left"}
    s = (cloud.points - origin) @ axis
    half = slicer.config.thickness_m / 2 if hasattr(slicer.config, "thickness_m") else None
    for side, ss in sets.items():
        assert isinstance(ss, SliceSet) and ss.side == side
        np.testing.assert_array_equal(ss.axis, axis)
        if n_max is not None:
            assert len(ss.slices) <= n_max
        offsets = [sl.offset_m for sl in ss.slices]
        assert [sl.level for sl in ss.slices] == list(range(len(ss.slices)))
        assert offsets == sorted(offsets) and (not offsets or offsets[0] == 0.0)
        for sl in ss.slices:
            ix = sl.indices
            assert ix.dtype == np.int64 and ix.ndim == 1
            assert len(np.unique(ix)) == len(ix) and ((0 <= ix) & (ix < len(cloud))).all()
            plane = _plane_s(ss, sl, s)
            assert (plane > 0) if side == "right" else (plane < 0)  # planes never past O
            if half is not None:
                assert (np.abs(s[ix] - plane) <= half + 1e-12).all()
            if len(ix):
                assert (s[ix] > 0).all() if side == "right" else (s[ix] < 0).all()
    return s


@pytest.mark.parametrize("name", SLICER.names())
@pytest.mark.parametrize("k", range(3))
def test_slicer_on_rugby_ball_every_axis(name, rugby, k):
    ap = APPROACH.build("closest_to_v").compute(rugby, CTX)
    slicer = SLICER.build(name)
    sets = slicer.compute(rugby, ap.axes[k], ap.origin, CTX)
    n_max = slicer.max_slices(CTX) if hasattr(slicer, "max_slices") else None
    _check_slices(rugby, sets, ap.axes[k], ap.origin, slicer, n_max)
    assert all(len(sets[side].slices) >= 1 for side in sets)
    assert sum(len(sl.indices) for sl in sets["right"].slices) > 100


def test_planar_slicer_counts_and_thickness(rugby):
    """Along the 0.30 m axis the default 14 slices (finger 0.136 m / 0.01 m + 1) all fit;
    along a 0.19 m axis the planes stop before O (9 or 10 of them)."""
    slicer = SLICER.build({"name": "planar", "step_m": 0.01, "thickness_m": 0.004})
    assert slicer.max_slices(CTX) == 14
    o = rugby.barycenter
    long = slicer.compute(rugby, np.array([1.0, 0, 0]), o, CTX)
    assert len(long["right"].slices) == len(long["left"].slices) == 14
    short = slicer.compute(rugby, np.array([0.0, 1.0, 0]), o, CTX)
    assert 9 <= len(short["right"].slices) <= 10
    custom = SLICER.build({"name": "planar", "max_slices": 3})
    assert len(custom.compute(rugby, np.array([1.0, 0, 0]), o, CTX)["left"].slices) == 3


def _symmetric_cloud_with_extreme(extreme: float) -> Cloud:
    """A cloud symmetric about the origin (so O = 0 to rounding) whose extremes along x are
    at +-extreme, with many points near the plane x = 0."""
    rng = np.random.default_rng(5)
    p = rng.uniform(-1, 1, size=(3000, 3)) * [extreme * 0.99, 0.05, 0.05]
    p = np.vstack([p, [[extreme, 0, 0]]])
    p = np.vstack([p, -p])
    n = np.tile([0.0, 0.0, 1.0], (len(p), 1))
    return Cloud(p, n)


def test_planar_slabs_stay_on_their_side_of_the_barycenter():
    # half-length 0.0905 m along x, default step 0.01: the deepest planes are at +-0.0005 m from
    # O, and their 4 mm slabs reach 1.5 mm past it (an object 0.181 m long on this axis)
    cloud = _symmetric_cloud_with_extreme(0.0905)
    axis, o = np.array([1.0, 0.0, 0.0]), cloud.barycenter
    sets = SLICER.build("planar").compute(cloud, axis, o, CTX)
    s = (cloud.points - o) @ axis
    right = np.concatenate([sl.indices for sl in sets["right"].slices])
    left = np.concatenate([sl.indices for sl in sets["left"].slices])
    assert len(np.intersect1d(right, left)) == 0
    assert (s[right] > 0).all() and (s[left] < 0).all()


@pytest.mark.parametrize("name", SLICER.names())
def test_slicer_cloud_at_one_point_gives_empty_sets(name):
    cloud = Cloud(np.zeros((60, 3)), np.tile([0.0, 0.0, 1.0], (60, 1)))
    sets = SLICER.build(name).compute(cloud, np.array([1.0, 0, 0]), np.zeros(3), CTX)
    assert set(sets) == {"right", "left"}
    assert all(sets[k].n_points == 0 for k in sets)


@pytest.mark.parametrize("name", SLICER.names())
def test_slicer_empty_cloud_is_clean(name):
    """Contract chosen: an empty cloud gives two empty SliceSets or a ToolkitError (the pipeline
    never gets here: check_points rejects empty clouds with CloudError first)."""
    cloud = Cloud(np.zeros((0, 3)), np.zeros((0, 3)))
    try:
        sets = SLICER.build(name).compute(cloud, np.array([1.0, 0, 0]), np.zeros(3), CTX)
    except ToolkitError:
        return
    assert set(sets) == {"right", "left"} and all(sets[k].n_points == 0 for k in sets)


# ---------------------------------------------------------------- sampler


def _finger_pool_levels(sampler, level: int, n_levels: int) -> range:
    k = getattr(sampler.config, "neighbours", 0)
    return range(max(0, level - k), min(n_levels, level + k + 1))


def _check_triplets(cloud: Cloud, sets, side: str, level: int, tr: Triplets, r_dir, sampler):
    cfg, hand = sampler.config, CTX.hand
    ss = sets[side]
    assert isinstance(tr, Triplets) and tr.side == side and tr.level == level
    assert tr.idx.dtype == np.int64 and tr.idx.ndim == 2 and tr.idx.shape[1] == 3
    assert len(tr) <= cfg.nmax and tr.score.shape == (len(tr),)
    if len(tr) == 0:
        return
    t, i, m = tr.idx.T
    assert np.isin(t, ss.slices[level].indices).all()  # thumb from the slice itself
    pool = np.concatenate([ss.slices[j].indices for j in _finger_pool_levels(sampler, level, len(ss.slices))])
    assert np.isin(i, pool).all() and np.isin(m, pool).all()
    P, N = cloud.points, cloud.normals
    margin = cfg.normal_margin
    r_thumb = r_dir if cfg.thumb_normals == "away" else -r_dir  # thumb normals against r_thumb
    flat = np.zeros(tr.idx.shape, dtype=bool)
    if getattr(cfg, "split", "robot") == "robot" and cfg.min_axial_normal > 0:
        # a flat end face's points (normals straight out of the end) are told apart by position
        flat = (N[tr.idx] @ outward_axis(ss) >= FLAT_CAP_AXIAL) & (np.abs(N[tr.idx] @ r_thumb) <= margin)
        both = flat.all(axis=1)
        assert (P[t[both]] @ r_thumb < np.minimum(P[i[both]] @ r_thumb, P[m[both]] @ r_thumb)).all()
    assert (N[t[~flat[:, 0]]] @ r_thumb < -margin).all()
    assert (N[i[~flat[:, 1]]] @ r_thumb > margin).all() and (N[m[~flat[:, 2]]] @ r_thumb > margin).all()
    d_ti = np.linalg.norm(P[t] - P[i], axis=1)
    d_tm = np.linalg.norm(P[t] - P[m], axis=1)
    d_im = np.linalg.norm(P[i] - P[m], axis=1)
    for d, lo in zip((d_ti, d_tm, d_im), hand.d_min):  # eq. (3)
        assert (d >= lo).all()
    assert (d_im >= hand.d_min_index_middle_m).all()
    assert (d_ti <= hand.d_max_thumb_index_m).all()
    assert (d_tm <= hand.d_max_thumb_middle_m).all()
    assert (d_im <= hand.d_max_index_middle_m).all()
    assert (d_ti <= d_tm).all()  # the index is the finger nearer the thumb
    area = 0.5 * np.linalg.norm(np.cross(P[i] - P[t], P[m] - P[t]), axis=1)
    assert (area <= hand.area_max_m2).all()  # eq. (2)
    a, b, c = d_ti, d_tm, d_im
    q = (b + c - a) * (c + a - b) * (a + b - c) / (a * b * c)
    assert (q >= cfg.min_quality - 1e-12).all()  # eqs. (4)-(5)
    keys = {(int(x), min(int(y), int(z)), max(int(y), int(z))) for x, y, z in tr.idx}
    assert len(keys) == len(tr)  # no triplet twice, as unordered finger pairs
    assert (i != m).all()


@pytest.mark.parametrize("name", SAMPLER.names())
@pytest.mark.parametrize("side", SIDES)
def test_sampler_triplets_satisfy_eqs_2_to_5(name, side, rugby, rugby_slices):
    axis, o, r_dir, sets = rugby_slices
    sampler = SAMPLER.build(name)
    out = sampler.sample(rugby, sets[side], r_dir, CTX, np.random.default_rng(0))
    assert len(out) == len(sets[side].slices)
    for level, tr in enumerate(out):
        _check_triplets(rugby, sets, side, level, tr, r_dir, sampler)
    assert sum(len(t) for t in out) > 0


def test_length_checks_agree_with_the_point_formulas():
    """The sampler's checks from looked-up side lengths (Heron's area) decide as the
    cross-product area and the point distances do, on 20k random hand-sized triangles."""
    from toolkit.contacts.sampling import length_checks

    rng = np.random.default_rng(3)
    pt, pa, pb = (rng.uniform(-0.08, 0.08, size=(20_000, 3)) for _ in range(3))
    a, b, c = np.linalg.norm(pt - pa, axis=1), np.linalg.norm(pt - pb, axis=1), np.linalg.norm(pa - pb, axis=1)
    ok, area, q = length_checks(a, b, c, CTX, 0.5)
    cross = 0.5 * np.linalg.norm(np.cross(pa - pt, pb - pt), axis=1)
    assert np.allclose(area, cross, rtol=1e-9, atol=1e-12)
    h = CTX.hand
    ref = (
        (a >= h.d_min[0]) & (b >= h.d_min[1]) & (c >= h.d_min[2]) & (c <= h.d_max[2])
        & (np.minimum(a, b) <= h.d_max[0]) & (np.maximum(a, b) <= h.d_max[1])
        & (cross <= h.area_max_m2) & ((b + c - a) * (c + a - b) * (a + b - c) / (a * b * c) >= 0.5)
    )
    assert 100 < ok.sum() < len(ok) - 100
    assert (ok == ref).mean() > 0.9999  # at most a boundary case or two from rounding


@pytest.mark.parametrize("name", SAMPLER.names())
def test_sampler_respects_small_nmax_and_strict_quality(name, rugby, rugby_slices):
    axis, o, r_dir, sets = rugby_slices
    sampler = SAMPLER.build({"name": name, "nmax": 7, "min_quality": 0.8, "normal_margin": 0.4})
    for level in (1, 6, 12):
        tr = sampler.sample_slice(rugby, sets["left"], level, r_dir, CTX, np.random.default_rng(level))
        _check_triplets(rugby, sets, "left", level, tr, r_dir, sampler)
        assert len(tr) <= 7


@pytest.mark.parametrize("name", SAMPLER.names())
def test_sampler_same_seed_same_triplets(name, rugby, rugby_slices):
    axis, o, r_dir, sets = rugby_slices
    sampler = SAMPLER.build(name)
    for level in (1, 3):  # near the extreme: the end cap, where every sampler finds triplets
        a = sampler.sample_slice(rugby, sets["right"], level, r_dir, CTX, np.random.default_rng(42))
        b = SAMPLER.build(name).sample_slice(rugby, sets["right"], level, r_dir, CTX, np.random.default_rng(42))
        np.testing.assert_array_equal(a.idx, b.idx)
        np.testing.assert_array_equal(a.score, b.score)
        assert len(a) > 0


@pytest.mark.parametrize("name", SAMPLER.names())
def test_sampler_different_seed_different_triplets(name, rugby, rugby_slices):
    if name in DETERMINISTIC_SAMPLERS:
        pytest.skip(f"{name} ignores the rng")
    axis, o, r_dir, sets = rugby_slices
    sampler = SAMPLER.build({"name": name, "min_axial_normal": -1.0})  # deep slice: every normal
    level = 8
    ix = sets["right"].slices[level].indices
    d = rugby.normals[ix] @ r_dir
    assert (d < -0.2).sum() * comb(int((d > 0.2).sum()), 2) > 100 * sampler.config.nmax  # many combinations
    a = sampler.sample_slice(rugby, sets["right"], level, r_dir, CTX, np.random.default_rng(1))
    b = sampler.sample_slice(rugby, sets["right"], level, r_dir, CTX, np.random.default_rng(2))
    assert len(a) > 0 and len(b) > 0
    assert not (a.idx.shape == b.idx.shape and np.array_equal(a.idx, b.idx))


def _one_slice(indices) -> SliceSet:
    return SliceSet("right", np.array([1.0, 0.0, 0.0]), (Slice(0, 0.0, np.asarray(indices, dtype=np.int64)),))


@pytest.mark.parametrize("name", SAMPLER.names())
@pytest.mark.parametrize("case", ["empty slice", "no thumb points", "one finger point", "no finger points"])
def test_sampler_short_pools_give_empty_triplets(name, case, rugby, rugby_slices):
    axis, o, r_dir, sets = rugby_slices
    sampler = SAMPLER.build(name)
    d = rugby.normals @ (r_dir if sampler.config.thumb_normals == "away" else -r_dir)
    thumbs, fingers = np.flatnonzero(d < -0.5), np.flatnonzero(d > 0.5)
    ix = {
        "empty slice": [],
        "no thumb points": fingers[:50],
        "one finger point": np.concatenate([thumbs[:50], fingers[:1]]),
        "no finger points": thumbs[:50],
    }[case]
    tr = sampler.sample_slice(rugby, _one_slice(ix), 0, r_dir, CTX, np.random.default_rng(0))
    assert isinstance(tr, Triplets) and len(tr) == 0 and tr.idx.shape == (0, 3)
    assert (tr.side, tr.level) == ("right", 0)
    assert [len(t) for t in sampler.sample(rugby, _one_slice(ix), r_dir, CTX, np.random.default_rng(0))] == [0]


# ---------------------------------------------------------------- pairing


SIZES = [(0, 0), (0, 4), (3, 0), (1, 1), (3, 5), (5, 2), (14, 14)]


@pytest.mark.parametrize("name", PAIRING.names())
@pytest.mark.parametrize("nr, nl", SIZES)
def test_pairing_is_a_repeat_free_subset_of_level_pairs(name, nr, nl):
    order = PAIRING.build(name).order(nr, nl)
    assert isinstance(order, list)
    assert all(isinstance(i, int) and isinstance(j, int) for i, j in order)
    assert all(0 <= i < nr and 0 <= j < nl for i, j in order)
    assert len(set(order)) == len(order)
    assert order == PAIRING.build(name).order(nr, nl)  # deterministic
    if nr and nl:
        assert len(order) >= 1


@pytest.mark.parametrize("nr, nl", SIZES)
def test_level_by_level_order(nr, nl):
    order = PAIRING.build("level_by_level").order(nr, nl)
    assert sorted(order) == [(i, j) for i in range(nr) for j in range(nl)]  # all of them
    if nr and nl:
        assert order[0] == (0, 0)
    levels = [max(p) for p in order]
    assert levels == sorted(levels)  # outward-in, level by level
    if nr >= 2 and nl >= 2:  # Fig. 5: both hands at levels 0-1 before anything deeper
        assert order[0] == (0, 0) and set(order[:4]) == {(0, 0), (0, 1), (1, 0), (1, 1)}


def test_level_by_level_max_gap():
    order = PAIRING.build({"name": "level_by_level", "max_level_gap": 1}).order(6, 6)
    assert sorted(order) == [(i, j) for i in range(6) for j in range(6) if abs(i - j) <= 1]


def test_same_level_is_the_diagonal():
    assert PAIRING.build("same_level").order(3, 5) == [(0, 0), (1, 1), (2, 2)]


# ---------------------------------------------------------------- metric


def _sphere_grasps():
    P = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], dtype=float)
    fc = (CENTRE + 0.15 * P, P.copy())  # squeezed along three axes: force closure
    not_fc = (CENTRE + 0.15 * P, np.tile([0.0, 0.0, 1.0], (6, 1)))  # all normals one way
    return fc, not_fc


@pytest.mark.parametrize("name", METRIC.names())
def test_metric_zero_without_force_closure_nonnegative_with(name):
    (pf, nf), (pn, nn) = _sphere_grasps()
    m = METRIC.build(name)
    bad = m.evaluate(pn, nn, CENTRE, 0.15)
    assert isinstance(bad, Quality)
    assert bad.value == 0.0 and bad.force_closure is False and not bad.accepted
    good = m.evaluate(pf, nf, CENTRE, 0.15)
    assert good.force_closure is True and np.isfinite(good.value) and good.value >= 0.0
    rng = np.random.default_rng(0)
    for _ in range(20):
        c = ellipsoid(6, seed=int(rng.integers(1 << 30)))
        q = m.evaluate(c.points, c.normals, CENTRE, 0.15)
        assert np.isfinite(q.value) and q.value >= 0.0
        assert q.force_closure or q.value == 0.0


@pytest.mark.parametrize("name", METRIC.names())
def test_metric_same_input_same_output(name):
    c = ellipsoid(6, seed=3)
    a = METRIC.build(name).evaluate(c.points, c.normals, CENTRE, 0.15)
    b = METRIC.build(name).evaluate(c.points.copy(), c.normals.copy(), CENTRE.copy(), 0.15)
    assert (a.value, a.force_closure) == (b.value, b.force_closure)


# ---------------------------------------------------------------- registries


@pytest.mark.parametrize("family", FAMILIES)
def test_unknown_name_lists_known_names(family):
    reg = FAMILIES[family]
    with pytest.raises(ConfigError) as e:
        reg.build({"name": "no_such_strategy"})
    msg = str(e.value)
    assert family in msg and "no_such_strategy" in msg
    for known in reg.names():
        assert known in msg


ALL = [(fam, name) for fam, reg in FAMILIES.items() for name in reg.names()]


@pytest.mark.parametrize("family, name", ALL)
def test_every_strategy_builds_with_defaults(family, name):
    reg = FAMILIES[family]
    s = reg.build(name)
    assert type(s) is reg.get(name) and s.config.name == name
    assert reg.build({"name": name}).config == s.config
    assert name in repr(s)  # __repr__ shows the parameters
    with pytest.raises(pydantic.ValidationError):  # configs are frozen
        s.config.name = "other"


@pytest.mark.parametrize("family, name", ALL)
def test_unknown_parameter_key_is_named(family, name):
    with pytest.raises(ConfigError, match="no_such_param"):
        FAMILIES[family].build({"name": name, "no_such_param": 1})


PARAMS = [
    (fam, name, key)
    for fam, name in ALL
    for key in FAMILIES[fam].get(name).Config.model_fields
    if key != "name"
]


@pytest.mark.parametrize("family, name, key", PARAMS)
def test_wrong_type_is_a_config_error_naming_the_key(family, name, key):
    with pytest.raises(ConfigError, match=key):  # a nested list is no number, bool or literal
        FAMILIES[family].build({"name": name, key: [[1]]})


def test_wrong_value_examples():
    for spec, key in [
        ({"name": "random", "nmax": "lots"}, "nmax"),
        ({"name": "random", "nmax": 2.5}, "nmax"),
        ({"name": "random", "nmax": 0}, "nmax"),
        ({"name": "planar", "step_m": -0.01}, "step_m"),
        ({"name": "ferrari_canny", "torque_origin": "elsewhere"}, "torque_origin"),
        ({"name": "ferrari_canny", "cone_edges": 2}, "cone_edges"),
    ]:
        reg = SAMPLER if spec["name"] == "random" else SLICER if spec["name"] == "planar" else METRIC
        with pytest.raises(ConfigError, match=key):
            reg.build(spec)


@pytest.mark.parametrize("value", [True, "5"])
def test_bool_or_string_for_an_int_is_rejected(value):
    with pytest.raises(ConfigError, match="nmax"):
        SAMPLER.build({"name": "random", "nmax": value})


@pytest.mark.parametrize("spec", [{"nmax": 3}, {"name": 3}, ["random"], 7])
def test_malformed_specs_are_config_errors(spec):
    with pytest.raises(ConfigError):
        SAMPLER.build(spec)


def test_duplicate_registration_raises():
    reg = Registry("test_family")

    @reg.register("a")
    class A(Strategy):
        class Config(StrategyConfig):
            name: str = "a"

    assert repr(A(A.Config())) == "A(Config(name='a'))"
    with pytest.raises(ValueError, match="twice"):
        reg.register("a")(A)
    # a built-in name cannot be taken over either, and the original stays
    original = SAMPLER.get("random")
    with pytest.raises(ValueError):
        SAMPLER.register("random")(A)
    assert SAMPLER.get("random") is original

    class NoConfig:
        pass

    with pytest.raises(TypeError):
        reg.register("b")(NoConfig)

    class NotAStrategy:  # a Config, but not the one base class
        Config = A.Config

    with pytest.raises(TypeError, match="Strategy"):
        reg.register("c")(NotAStrategy)
    assert reg.names() == ["a"]


@pytest.mark.parametrize("family", sorted(FAMILIES_ALL))
def test_a_class_without_the_familys_methods_cannot_register(family):
    """Each family's protocol: a Strategy that lacks its methods is refused, naming them."""
    reg = FAMILIES_ALL[family]

    class Empty(Strategy):
        class Config(StrategyConfig):
            name: str = "empty"

    with pytest.raises(TypeError, match="lacks"):
        reg.register("empty_for_test")(Empty)
    assert "empty_for_test" not in reg.names()


@pytest.mark.parametrize("family", sorted(FAMILIES_ALL))
def test_every_registered_strategy_has_the_one_base_and_its_familys_protocol(family):
    reg = FAMILIES_ALL[family]
    assert reg.names(), f"no {family} strategy registered"
    for name in reg.names():
        cls = reg.get(name)
        assert issubclass(cls, Strategy) and issubclass(cls, reg.protocol), name
        s = reg.build(name)
        assert s.strategy_name == name and s.family == family and repr(s).startswith(type(s).__name__ + "(")


def test_pipeline_config_errors_name_the_block():
    with pytest.raises(ConfigError, match=r"sampler.*'nope'.*known: cross_slice, opposed, random"):
        resolve_pipeline({"sampler": {"name": "nope"}})
    with pytest.raises(ConfigError, match=r"pipeline\.sampler\.nmaxx"):
        resolve_pipeline({"sampler": {"name": "random", "nmaxx": 3}})
    with pytest.raises(ConfigError, match=r"pipeline\.metric\.mu"):
        resolve_pipeline({"metric": {"mu": "slippery"}})


def test_unknown_name_error_names_the_location():
    with pytest.raises(ConfigError, match=r"variants\[2\]\.sampler"):
        SAMPLER.config({"name": "nope"}, where="variants[2].sampler")


def test_resolve_pipeline_where_reaches_strategy_blocks():
    with pytest.raises(ConfigError, match=r"exp\.yaml:pipeline\.sampler\.nmaxx"):
        resolve_pipeline({"sampler": {"name": "random", "nmaxx": 3}}, where="exp.yaml:pipeline")


# ---------------------------------------------------------------- end to end


@pytest.fixture(scope="module")
def rugby_file(tmp_path_factory):
    m = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
    m.apply_scale(SEMI)
    path = tmp_path_factory.mktemp("objects") / "rugby.stl"
    m.export(path)
    return str(path)


def _surface_distance(points: np.ndarray) -> np.ndarray:
    """First-order distance to the ellipsoid |F| / |grad F|, F = sum (x_i / a_i)^2 - 1."""
    x = points - CENTRE  # the bbox centre goes to the workspace point
    F = ((x / SEMI) ** 2).sum(axis=1) - 1.0
    g = np.linalg.norm(2 * x / SEMI**2, axis=1)
    return np.abs(F) / g


@pytest.mark.parametrize("name", SAMPLER.names())
@pytest.mark.parametrize("seed", [0, 1])
def test_pipeline_end_to_end_per_sampler(name, seed, rugby_file):
    pipe = resolve_pipeline({"sampler": {"name": name}})
    r1 = run_query(rugby_file, pipe, seed=seed, stages="contacts")
    r2 = run_query(rugby_file, pipe, seed=seed, stages="contacts")
    assert r1.success and r1.failed_stage is None
    g = r1.grasp
    np.testing.assert_array_equal(g.points, r2.grasp.points)  # same seed, same contacts
    np.testing.assert_array_equal(g.normals, r2.grasp.normals)
    assert g.points.shape == (6, 3) and g.normals.shape == (6, 3)
    assert (_surface_distance(g.points) < 0.002).all()
    np.testing.assert_allclose(np.linalg.norm(g.normals, axis=1), 1.0, atol=1e-9)
    q = g.quality
    assert q.force_closure and q.accepted and q.value >= q.threshold
    # the reported value is the metric of the reported contacts
    W = primitive_wrenches(g.points, g.normals, q.mu, q.cone_edges, q.torque_origin, q.torque_scale_m)
    assert q.value == pytest.approx(hull_epsilon(W), rel=1e-9)
    # right hand at the +axis extreme, left at the other
    s = (g.points - CENTRE) @ r1.approach_axis
    assert (s[:3] > 0).all() and (s[3:] < 0).all()

    js = r1.to_json()
    json.dumps(js)  # plain JSON types only
    assert js["schema"] == "toolkit.grasp/1" and js["success"] is True and js["stages"] == ["contacts"]
    contacts = js["grasp"]["contacts"]
    assert len(contacts) == 6
    assert [(c["hand"], c["finger"]) for c in contacts] == [(s_, f) for s_ in SIDES for f in FINGERS]
    assert set(SIDES) == {"right", "left"} and set(FINGERS) == {"thumb", "index", "middle"}
    for c, p, n in zip(contacts, g.points, g.normals):
        assert set(c) == {"hand", "finger", "point", "normal"}
        np.testing.assert_allclose(c["point"], p)
        np.testing.assert_allclose(c["normal"], n)
    qj = js["grasp"]["quality"]
    assert qj["metric"] == "ferrari_canny" and qj["force_closure"] is True and qj["value"] >= qj["threshold"]
    assert js["ik"] is None and js["plan"] is None and js["execution"] is None


def _cloud_file(tmp_path, kind: str) -> str:
    rng = np.random.default_rng(0)
    if kind == "empty":
        a = np.zeros((0, 3))
    elif kind == "nan":
        a = ellipsoid(2000).points
        a[17, 1] = np.nan
    elif kind == "flat":
        a = np.c_[rng.uniform(-0.2, 0.2, size=(2000, 2)), np.full(2000, 0.3)]
    elif kind == "collinear":
        t = rng.uniform(-0.2, 0.2, size=2000)
        a = np.c_[t, 2 * t + 0.1, -t + 0.3]
    elif kind == "tiny":
        a = ellipsoid(2000, semi=(0.025, 0.02, 0.015)).points  # 0.05 m across
    elif kind == "bad shape":
        a = rng.normal(size=(100, 4))
    else:  # pragma: no cover
        raise ValueError(kind)
    path = tmp_path / f"{kind.replace(' ', '_')}.npy"
    np.save(path, a)
    return str(path)


@pytest.mark.parametrize(
    "kind, error, words",
    [
        ("empty", CloudError, "empty"),
        ("nan", CloudError, "NaN"),
        ("flat", CloudError, "flat"),
        ("collinear", CloudError, "collinear"),
        ("tiny", CloudError, "0.050 m across"),
        ("bad shape", InputError, "shape"),
    ],
)
def test_degenerate_clouds_through_the_pipeline(kind, error, words, tmp_path):
    path = _cloud_file(tmp_path, kind)
    with pytest.raises(error) as e:
        run_query(path, resolve_pipeline(), seed=0, stages="contacts")
    assert isinstance(e.value, InputError)
    msg = str(e.value)
    assert words in msg and path in msg


def test_min_axial_normal_keeps_contacts_on_the_end_cap(rugby, rugby_slices):
    axis, o, r_dir, sets = rugby_slices
    loose = SAMPLER.build({"name": "cross_slice", "min_axial_normal": -1.0})
    strict = SAMPLER.build({"name": "cross_slice", "min_axial_normal": 0.4})
    for side, sign in (("right", 1.0), ("left", -1.0)):
        kept = 0
        for level in (1, 7):
            b = strict.sample_slice(rugby, sets[side], level, r_dir, CTX, np.random.default_rng(0))
            kept += len(b)
            if len(b):
                assert (rugby.normals[b.idx.ravel()] @ (sign * axis)).min() >= 0.4
        assert kept > 0
        a = loose.sample_slice(rugby, sets[side], 7, r_dir, CTX, np.random.default_rng(0))
        assert (rugby.normals[a.idx.ravel()] @ (sign * axis)).min() < 0.4  # the test does filter


def test_min_axial_normal_falls_back_when_a_hand_sees_no_end_cap(rugby, rugby_slices):
    """A partial scan may show one end's side but not its cap: with no point of that hand's
    slices passing min_axial_normal, that hand samples as without the test (the paper's way),
    while the other hand, whose cap is seen, is still filtered."""
    axis, o, r_dir, _ = rugby_slices
    n = rugby.normals.copy()
    right = rugby.points @ axis > o @ axis
    n[right] -= np.outer(n[right] @ axis, axis) * 1.05  # the right half's normals turned off the axis
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    cloud = Cloud(rugby.points, n)
    sets = SLICER.build("planar").compute(cloud, axis, o, CTX)
    assert (cloud.normals[np.concatenate([s.indices for s in sets["right"].slices])] @ axis).max() < 0.4
    strict = SAMPLER.build({"name": "cross_slice", "min_axial_normal": 0.4})
    loose = SAMPLER.build({"name": "cross_slice", "min_axial_normal": -1.0})
    a = strict.sample_slice(cloud, sets["right"], 1, r_dir, CTX, np.random.default_rng(0))
    b = loose.sample_slice(cloud, sets["right"], 1, r_dir, CTX, np.random.default_rng(0))
    assert len(a) > 0 and np.array_equal(a.idx, b.idx)
    c = strict.sample_slice(cloud, sets["left"], 1, r_dir, CTX, np.random.default_rng(0))
    assert len(c) > 0 and (cloud.normals[c.idx.ravel()] @ -axis).min() >= 0.4


def _mesh_cloud(mesh, n: int = 20_000) -> Cloud:
    import trimesh

    pts, face = trimesh.sample.sample_surface_even(mesh, n, seed=0)
    return Cloud(np.asarray(pts), np.asarray(mesh.face_normals)[face])


def test_a_flat_end_face_gets_thumb_and_fingers_by_position():
    """A box's end face, with exact face normals, faces neither towards the robot nor away:
    the end-cap pass still draws its triplets there, every normal the face's, the thumb on the
    side of the face its normals would face (the robot's, with thumb_normals toward), both
    fingers on the other; the looser passes keep the normal rule alone (no such triplets)."""
    import trimesh

    half = np.array([0.25, 0.12, 0.1])
    cloud = _mesh_cloud(trimesh.creation.box(2 * half))
    axis, origin = np.array([1.0, 0.0, 0.0]), np.zeros(3)
    sets = SLICER.build("planar").compute(cloud, axis, origin, CTX)
    r_dir = CTX.robot_direction(origin, axis)
    strict = SAMPLER.build({"name": "cross_slice"})
    relaxed = strict.relaxed()
    for side, sign in (("right", 1.0), ("left", -1.0)):
        t = strict.sample_slice(cloud, sets[side], 0, r_dir, CTX, np.random.default_rng(0))
        assert len(t) > 0
        assert np.allclose(cloud.normals[t.idx] @ (sign * axis), 1.0)
        P = cloud.points[t.idx]
        assert (P[:, 0] @ r_dir).min() > (P[:, 1:] @ r_dir).max()  # thumbs on the robot's side of the face
        assert (P[:, 0] @ r_dir).min() > -0.01 and (P[:, 1:] @ r_dir).max() < 0.01  # split about its centre
        r = relaxed.sample_slice(cloud, sets[side], 0, r_dir, CTX, np.random.default_rng(0))
        assert not (np.abs(cloud.normals[r.idx.ravel()] @ axis) > 0.99).any()


def test_axis_split_pinches_a_thin_wall_thumb_outside():
    """split: axis (the pinch pass) on an open tube of 4 mm wall lying across the approach
    axis: at each end the thumb takes the outer face (normal out of the end), both fingers
    the inner face (normal back into the object), and such triplets exist; the robot split
    keeps its own rule."""
    import trimesh

    wall = trimesh.creation.annulus(r_min=0.146, r_max=0.15, height=0.05, sections=96)
    cloud = _mesh_cloud(wall)
    axis, origin = np.array([1.0, 0.0, 0.0]), np.zeros(3)
    sets = SLICER.build("planar").compute(cloud, axis, origin, CTX)
    r_dir = CTX.robot_direction(origin, axis)
    pinch = SAMPLER.build({"name": "cross_slice", "split": "axis", "min_axial_normal": -1.0})
    m = pinch.config.normal_margin
    for side, sign in (("right", 1.0), ("left", -1.0)):
        out = [pinch.sample_slice(cloud, sets[side], k, r_dir, CTX, np.random.default_rng(0)) for k in range(3)]
        assert sum(len(t) for t in out) > 0
        for t in out:
            if len(t):
                N = cloud.normals[t.idx]
                assert (N[:, 0] @ (sign * axis) > m).all()
                assert (N[:, 1:] @ (sign * axis) < -m).all()


def test_the_end_cap_pass_leaves_thin_walls_to_the_pinch(rugby, rugby_slices):
    """With robot stages cross_slice's first (end-cap) pass offers no triplets at a thin wall's
    end, where the pinch pass goes next; without a pinch pass, or without robot stages (the
    sampler alone), it samples there; a solid end is unaffected."""
    import trimesh

    cloud = _mesh_cloud(trimesh.creation.annulus(r_min=0.146, r_max=0.15, height=0.05, sections=96))
    axis, origin = np.array([1.0, 0.0, 0.0]), np.zeros(3)
    sets = SLICER.build("planar").compute(cloud, axis, origin, CTX)
    r_dir = CTX.robot_direction(origin, axis)
    alone = SAMPLER.build({"name": "cross_slice"})
    with_pinch = alone.passes()[0]
    no_pinch = SAMPLER.build({"name": "cross_slice", "pinch_pass": False}).passes()[0]
    for side in ("right", "left"):
        assert sum(len(t) for t in with_pinch.sample(cloud, sets[side], r_dir, CTX, np.random.default_rng(0))) == 0
        assert sum(len(t) for t in no_pinch.sample(cloud, sets[side], r_dir, CTX, np.random.default_rng(0))) > 0
        assert sum(len(t) for t in alone.sample(cloud, sets[side], r_dir, CTX, np.random.default_rng(0))) > 0
    axis, o, r_dir, sets = rugby_slices
    for side in ("right", "left"):
        a = with_pinch.sample(rugby, sets[side], r_dir, CTX, np.random.default_rng(0))
        b = no_pinch.sample(rugby, sets[side], r_dir, CTX, np.random.default_rng(0))
        assert sum(len(t) for t in a) > 0 and all(np.array_equal(x.idx, y.idx) for x, y in zip(a, b))


def test_axis_split_finds_nothing_on_a_convex_solid():
    """On a solid convex body every normal near an end faces out of it: the pinch pass has no
    finger points and no triplets (it costs nothing on such objects)."""
    import trimesh

    cloud = _mesh_cloud(trimesh.creation.cylinder(radius=0.15, height=0.05, sections=96))
    axis, origin = np.array([1.0, 0.0, 0.0]), np.zeros(3)
    sets = SLICER.build("planar").compute(cloud, axis, origin, CTX)
    r_dir = CTX.robot_direction(origin, axis)
    pinch = SAMPLER.build({"name": "cross_slice", "split": "axis", "min_axial_normal": -1.0})
    for side in ("right", "left"):
        assert sum(len(t) for t in pinch.sample(cloud, sets[side], r_dir, CTX, np.random.default_rng(0))) == 0


def test_cross_slice_fallback_passes():
    """With robot stages the search runs cross_slice's passes in order: its own, the pinch,
    then the relaxed end-cap test; the later ones have no passes of their own."""
    strict = SAMPLER.build({"name": "cross_slice"})
    passes = strict.fallbacks()
    assert [(p.config.min_axial_normal, p.config.split) for p in passes] == [(-1.0, "axis"), (0.0, "robot")]
    assert all(p.fallbacks() == [] for p in passes)
    everything = strict.passes()
    assert everything[0].config == strict.config and everything[0].skips_thin_walls and not strict.skips_thin_walls
    assert [p.config for p in everything[1:]] == [p.config for p in passes]
    assert not SAMPLER.build({"name": "cross_slice", "pinch_pass": False}).passes()[0].skips_thin_walls
    # without robot stages the first pass is the sampler itself (thin walls sampled), then the same later passes
    contacts_only = strict.passes(robot=False)
    assert contacts_only[0] is strict and not strict.skips_thin_walls
    assert [p.config for p in contacts_only[1:]] == [p.config for p in passes]
    assert passes[0].config.nmax == strict.config.nmax
    assert [p.config.split for p in SAMPLER.build({"name": "cross_slice", "pinch_pass": False}).fallbacks()] == ["robot"]
    assert [p.config.split for p in SAMPLER.build({"name": "cross_slice", "relaxed_min_axial_normal": None}).fallbacks()] == ["axis"]
    assert SAMPLER.build({"name": "cross_slice", "split": "axis", "relaxed_min_axial_normal": None}).fallbacks() == []
    # the later passes draw finger points from fallback_neighbours levels around the thumb's
    assert [p.config.neighbours for p in everything] == [1, 2, 2]
    assert [p.config.neighbours for p in SAMPLER.build({"name": "cross_slice", "fallback_neighbours": None}).passes()] == [1, 1, 1]
    assert [p.config.neighbours for p in SAMPLER.build({"name": "cross_slice", "neighbours": 3, "fallback_neighbours": 0}).passes()] == [3, 0, 0]
