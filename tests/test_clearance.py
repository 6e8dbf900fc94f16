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


def test_clearance_jacobian_matches_finite_differences(kin):
    dofs = kin.side_dofs["right"]
    rng = np.random.default_rng(3)
    # push the hand into the object until some rows are active
    from toolkit.robot.urdf import load_robot_model

    model = load_robot_model()
    q0 = np.zeros(kin.nq)
    names = list(kin.joint_names)
    for i, n in enumerate(model.joint_names):
        q0[names.index(n)] = model.home[i]
    kin.update(q0)
    palm = kin.frame_pose(kin.palm_frames["right"])[0]
    cl = _clearance(kin, palm + [0.0, 0.0, -0.09])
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
    P, R = cl.link_poses()
    rows = cl.near_spheres(P, R)
    r0, J0 = cl.residual(dofs)
    # finite differences on the same set of active rows: evaluate penetration of those spheres
    L = cl.sphere_link[rows]
    C0 = np.einsum("mij,mj->mi", R[L], cl.centres[rows]) + P[L]
    pen0, _ = cl.penetration(C0, rows)
    act = np.flatnonzero(pen0 > 0)
    h = 1e-6
    num = np.empty((len(act), len(dofs)))
    for j, dof in enumerate(dofs):
        q = best.copy()
        q[dof] += h
        kin.update(q)
        P1, R1 = cl.link_poses()
        C1 = np.einsum("mij,mj->mi", R1[L], cl.centres[rows]) + P1[L]
        pen1, _ = cl.penetration(C1, rows)
        num[:, j] = (pen1[act] - pen0[act]) / h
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
