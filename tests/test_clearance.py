"""The clearance terms of the collision-aware IK: signed distance grid, link spheres, the
residual's Jacobian, and the hand-shape database."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from toolkit.mesh import SignedDistance
from toolkit.robot.clearance import Clearance, _box_spheres, link_spheres
from toolkit.robot.handdb import hand_database, triangle_features
from toolkit.robot.kinematics import load_kinematics


@pytest.fixture(scope="module")
def kin():
    return load_kinematics()


def test_signed_distance_matches_exact_distance():
    mesh = trimesh.creation.icosphere(subdivisions=4, radius=0.12)
    mesh.apply_translation([0.0, 0.55, 0.3])
    sdf = SignedDistance.from_mesh(mesh)
    rng = np.random.default_rng(0)
    pts = mesh.bounds[0] - 0.03 + rng.random((3000, 3)) * (mesh.extents + 0.06)
    d, g = sdf.query(pts)
    exact = np.linalg.norm(pts - [0.0, 0.55, 0.3], axis=1) - 0.12
    assert np.abs(d - exact).max() < sdf.pitch  # within a pitch everywhere
    assert np.median(np.abs(d - exact)) < 0.4 * sdf.pitch
    inside = exact < -0.01
    assert np.all(d[inside] < 0) and np.all(d[exact > 0.01] > 0)
    # the gradient points outward, along the radius
    radial = (pts - [0.0, 0.55, 0.3]) / np.linalg.norm(pts - [0.0, 0.55, 0.3], axis=1, keepdims=True)
    far = np.abs(exact) > 0.01
    cos = (g[far] * radial[far]).sum(axis=1) / np.linalg.norm(g[far], axis=1)
    assert np.median(cos) > 0.98


@pytest.mark.parametrize("name", ["bunny", "ironmanmask", "pan"])
def test_signed_distance_lower_bound_is_below_the_exact_distance(name):
    """The bound the World's collision certificate trusts: never above trimesh's exact signed
    distance, on and near the surface (where the grid errs most), inside, and off the grid;
    and not far below it (a useless bound would certify nothing)."""
    from toolkit.objects import load_object

    mesh = load_object(name).mesh
    sdf = SignedDistance.from_mesh(mesh)
    rng = np.random.default_rng(3)
    pts = np.vstack([
        mesh.sample(3000) + rng.normal(0.0, 0.004, (3000, 3)),  # the surface, both sides
        mesh.bounds[0] - 0.2 + rng.random((2000, 3)) * (mesh.extents + 0.4),  # the box, the grid and beyond
    ])
    exact = -trimesh.proximity.signed_distance(mesh, pts)  # trimesh: positive inside
    lb = sdf.lower_bound(pts)
    assert np.all(lb <= exact + 1e-9), float((lb - exact).max())
    near = np.abs(exact) < 0.05
    assert np.median(exact[near] - lb[near]) < 3 * sdf.pitch


def _lower_bound_numpy(sdf: SignedDistance, pts: np.ndarray) -> np.ndarray:
    """SignedDistance.lower_bound in numpy (its compiled kernel is the same arithmetic)."""
    from toolkit.tolerances import SDF_ERROR_PITCHES

    g = np.rint((pts - sdf.lo) * (1.0 / sdf.pitch))
    hi = np.array(sdf.values.shape) - 1
    gc = np.clip(g, 0, hi)
    dv = pts - (sdf.lo + gc * sdf.pitch)
    node = tuple(gc.astype(int).T)
    d = sdf.values[node]
    if sdf.outer is not None:
        o = sdf.outer[node]
        d = np.where(o > 0, o, np.minimum(d, 0.0))
    lb = d - np.sqrt(np.einsum("ij,ij->i", dv, dv)) - SDF_ERROR_PITCHES * sdf.pitch
    off = (g != gc).any(axis=1)
    out = np.maximum(np.maximum(sdf.lo - pts[off], pts[off] - (sdf.lo + hi * sdf.pitch)), 0.0)
    lb[off] = np.linalg.norm(out, axis=1) + sdf.pad
    return lb


@pytest.mark.parametrize("name", ["bunny", "pan"])
def test_signed_distance_lower_bound_kernel_is_the_numpy_formula(name):
    """The compiled lower bound gives the numpy formulation's numbers, on the surface, inside,
    and off the grid (and without the outer grid)."""
    import dataclasses

    from toolkit.objects import load_object

    mesh = load_object(name).mesh
    sdf = SignedDistance.from_mesh(mesh)
    rng = np.random.default_rng(4)
    pts = np.vstack([mesh.sample(2000) + rng.normal(0.0, 0.004, (2000, 3)),
                     mesh.bounds[0] - 0.3 + rng.random((2000, 3)) * (mesh.extents + 0.6)])
    for s in (sdf, dataclasses.replace(sdf, outer=None)):
        want = _lower_bound_numpy(s, pts)
        assert np.allclose(s.lower_bound(pts), want, rtol=0.0, atol=1e-12)
        assert (want < 0).any() and (want > s.pad).any()  # inside and off the grid were both met


def test_signed_distance_outside_the_grid_grows():
    mesh = trimesh.creation.box([0.2, 0.2, 0.2])
    sdf = SignedDistance.from_mesh(mesh)
    d, g = sdf.query(np.array([[1.0, 0.0, 0.0], [2.0, 0.0, 0.0]]))
    assert d[1] > d[0] > 0.8
    assert g[0] @ [1.0, 0.0, 0.0] > 0.99


def test_box_cover_reaches_every_surface_point():
    size = np.array([0.0196, 0.0275, 0.054])
    C, r = _box_spheres(size, np.zeros(3), np.eye(3))
    rng = np.random.default_rng(1)
    # random points on the box surface
    p = (rng.random((4000, 3)) - 0.5) * size
    ax = rng.integers(3, size=4000)
    p[np.arange(4000), ax] = np.sign(rng.random(4000) - 0.5) * size[ax] / 2
    gap = (np.linalg.norm(p[:, None] - C[None], axis=2) - r[None]).min(axis=1)
    assert gap.max() < 0.006  # no surface point farther than 6 mm from the cover
    # and the cover stays inside the box
    assert np.all(np.abs(C) <= size / 2 + 1e-12)


def test_link_spheres_cover_hand_and_wrist(kin):
    sp = link_spheres(kin.urdf, "right")
    names = set(sp.links)
    assert "right_palm_link" in names and "right_wrist_3_link" in names
    assert {f"right_link_{k}.0" for k in range(16)} <= names
    assert np.all(sp.radii >= 0) and sp.radii.max() < 0.06


def _clearance(kin, centre, side="right"):
    mesh = trimesh.creation.icosphere(subdivisions=3, radius=0.08)
    mesh.apply_translation(centre)
    from toolkit.robot.urdf import load_robot_model

    return Clearance(kin, side, SignedDistance.from_mesh(mesh), centre[2] - 0.2, load_robot_model().touch_links[side])


def _home_and_clearance(kin):
    """The robot's home (kinematics order) and the right side's clearance of a ball 9 cm
    below its palm there."""
    from toolkit.robot.kinematics import RobotJoints
    from toolkit.robot.urdf import load_robot_model

    model = load_robot_model()
    q0 = RobotJoints.create(model, kin).to_kin(model.home)
    kin.update(q0)
    palm = kin.frame_pose(kin.palm_frames["right"])[0]
    return q0, _clearance(kin, palm + [0.0, 0.0, -0.09])


def test_clearance_jacobian_matches_finite_differences(kin):
    dofs = kin.side_dofs["right"]
    rng = np.random.default_rng(3)
    # push the hand into the object until some rows are active
    q0, cl = _home_and_clearance(kin)
    best = None
    for _ in range(200):
        q = q0.copy()
        q[dofs] += rng.normal(scale=0.1, size=len(dofs))
        q = kin.clip(q)
        kin.update(q, jacobians=True)
        r, J = cl.residual(dofs)
        if 5 <= len(r) <= 200:
            best = q
            break
    assert best is not None, "no configuration with active clearance rows"
    kin.update(best, jacobians=True)
    M0 = cl.link_poses()
    rows, pen0, _ = cl.violations(M0)
    r0, J0 = cl.residual(dofs)
    assert np.array_equal(r0, cl.weight * pen0)
    L = cl.sphere_link[rows]

    def centres(M):
        return np.einsum("mij,mj->mi", M[L, :3, :3], cl.centres[rows]) + M[L, :3, 3]

    # the compiled kernel agrees with the sphere-by-sphere numpy reading of the same spheres
    assert np.allclose(cl.penetration(centres(M0), rows)[0], pen0, atol=1e-12)
    # finite differences on the same set of active rows
    h = 1e-6
    num = np.empty((len(rows), len(dofs)))
    for j, dof in enumerate(dofs):
        q = best.copy()
        q[dof] += h
        kin.update(q)
        num[:, j] = (cl.penetration(centres(cl.link_poses()), rows)[0] - pen0) / h
    ok = np.abs(num - J0).max(axis=1) < 0.05 + 0.05 * np.abs(num).max(axis=1)
    assert ok.mean() > 0.9  # rows at a grid-cell or table-object switch may differ


def test_hand_database_reproduces_its_own_shapes(kin):
    db = hand_database(kin.urdf, "right")
    assert len(db.fingers) > 50_000
    rng = np.random.default_rng(0)
    j = rng.integers(len(db.fingers), size=20)
    from scipy.spatial.transform import Rotation

    R = Rotation.random(random_state=2).as_matrix()
    for k in j:
        # a rigid motion of a stored shape must find that shape (distance ~0)
        P = db.points[k] @ R.T + [0.1, 0.5, 0.3]
        Z = db.pads[k] @ R.T
        d, ix = db.nearest(P, Z, 1)
        assert d[0] < 1e-9
    f = triangle_features(db.points[:5], db.pads[:5])
    assert f.shape == (5, 12) and np.all(np.isfinite(f))


def test_compiled_distance_reading_is_trilinear_with_its_own_gradient():
    """The kernel against scipy's trilinear interpolation of the same grid and against central
    differences of itself (away from cell faces, where the gradient jumps)."""
    from scipy import ndimage

    mesh = trimesh.creation.torus(major_radius=0.15, minor_radius=0.05)
    sdf = SignedDistance.from_mesh(mesh)
    rng = np.random.default_rng(5)
    hi = sdf.lo + (np.array(sdf.values.shape) - 1) * sdf.pitch
    pts = sdf.lo + rng.random((4000, 3)) * (hi - sdf.lo)
    d, g = sdf.query(pts)
    ref = ndimage.map_coordinates(sdf.values, ((pts - sdf.lo) / sdf.pitch).T, order=1)
    assert np.abs(d - ref).max() < 1e-12
    frac = ((pts - sdf.lo) / sdf.pitch) % 1.0
    interior = np.all((frac > 0.05) & (frac < 0.95), axis=1)
    h = 1e-3 * sdf.pitch
    num = np.stack([(sdf.query(pts + h * e)[0] - sdf.query(pts - h * e)[0]) / (2 * h) for e in np.eye(3)], axis=1)
    assert interior.sum() > 1000
    assert np.abs(num[interior] - g[interior]).max() < 1e-6
    # beyond the grid: the distance to the grid's box is added, the gradient points away from it
    out = np.array([hi + [0.3, 0.0, 0.0]])
    d_out, g_out = sdf.query(out)
    d_edge = sdf.query(np.array([hi - [1e-9, 0.0, 0.0]]))[0]
    assert np.isclose(d_out[0] - d_edge[0], 0.3, atol=1e-6) and np.allclose(g_out[0], [1.0, 0.0, 0.0])


def test_clearance_prefilter_keeps_every_violation(kin):
    """The kernel skips the spheres of links whose bounding sphere is clear: over random
    configurations near the object it reports exactly the spheres a reading of every sphere finds."""
    dofs = kin.side_dofs["right"]
    q0, cl = _home_and_clearance(kin)
    rng = np.random.default_rng(11)
    found = 0
    for _ in range(60):
        q = kin.clip(q0 + rng.normal(scale=0.15, size=kin.nq) * np.isin(np.arange(kin.nq), dofs))
        kin.update(q)
        M = cl.link_poses()
        rows, pen, _ = cl.violations(M)
        C = np.einsum("mij,mj->mi", M[cl.sphere_link, :3, :3], cl.centres) + M[cl.sphere_link, :3, 3]
        every, _ = cl.penetration(C)
        assert np.array_equal(rows, np.flatnonzero(every > 0))
        assert np.allclose(pen, every[rows], atol=1e-12)
        found += len(rows) > 0
    assert found >= 10


def test_batched_palm_penetration_agrees_with_the_pose_by_pose_reading(kin):
    """The kernel that scores palm goals (rigid_penetration_batch) against rigid_penetration,
    which reads the same spheres through the numpy path, on poses in and around the object."""
    from scipy.spatial.transform import Rotation

    kin.update(kin.clip(np.zeros(kin.nq)))
    centre = np.array([0.0, 0.55, 0.3])
    cl = _clearance(kin, centre)
    rng = np.random.default_rng(2)
    R = Rotation.random(200, random_state=3).as_matrix()
    t = centre + rng.normal(scale=0.08, size=(200, 3))
    batch = cl.rigid_penetration_batch(R, t)
    one = np.array([cl.rigid_penetration(np.block([[R[i], t[i][:, None]], [np.zeros((1, 3)), np.ones((1, 1))]])) for i in range(200)])
    assert np.allclose(batch, one, atol=1e-12)
    assert (batch > 0).sum() > 50 and (batch == 0).sum() > 5
