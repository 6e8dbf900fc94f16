"""The disk cache (toolkit.diskcache): entries read back equal to what was built, keys that
change with their inputs, and a cache that cannot be written costs only the rebuild."""

import numpy as np
import pytest
import trimesh

from toolkit import diskcache, mesh as meshmod
from toolkit.robot import handdb


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    meshmod._SDF_MEMO.clear()
    handdb.hand_database.cache_clear()
    yield tmp_path
    meshmod._SDF_MEMO.clear()
    handdb.hand_database.cache_clear()


def test_distance_grid_comes_back_from_disk_equal(cache):
    m = trimesh.creation.capsule(height=0.2, radius=0.06)
    built = meshmod.SignedDistance.from_mesh(m)
    files = list((cache / "bimanual-grasp-toolkit" / "sdf").glob("*.npz"))
    assert len(files) == 1
    meshmod._SDF_MEMO.clear()
    again = meshmod.SignedDistance.from_mesh(m)
    assert again is not built
    for f in ("lo", "values", "outer"):
        assert np.array_equal(getattr(again, f), getattr(built, f))
    assert (again.pitch, again.pad) == (built.pitch, built.pad)
    # another pitch or another mesh is another entry
    meshmod.SignedDistance.from_mesh(m, pitch=0.01)
    meshmod.SignedDistance.from_mesh(trimesh.creation.box([0.1, 0.2, 0.3]))
    assert len(list((cache / "bimanual-grasp-toolkit" / "sdf").glob("*.npz"))) == 3


def test_hand_database_comes_back_from_disk_equal(cache):
    from toolkit.robot.urdf import ROBOT_URDF

    built = handdb.hand_database(str(ROBOT_URDF), "left")
    handdb.hand_database.cache_clear()
    again = handdb.hand_database(str(ROBOT_URDF), "left")
    assert again is not built
    for f in ("fingers", "points", "pads"):
        assert np.array_equal(getattr(again, f), getattr(built, f))
    # the tree is built on the features stored with the entry: the same as computed anew
    assert np.array_equal(again.tree.data, handdb.triangle_features(built.points, built.pads))
    d0, i0 = built.nearest(built.points[5], built.pads[5], 4)
    d1, i1 = again.nearest(built.points[5], built.pads[5], 4)
    assert np.array_equal(i0, i1) and i0[0] == 5


def test_an_unwritable_or_corrupt_cache_costs_only_the_rebuild(cache):
    root = cache / "bimanual-grasp-toolkit"
    root.mkdir(parents=True)
    (root / "sdf").write_text("not a directory")  # the kind's directory cannot be made
    m = trimesh.creation.icosphere(radius=0.05)
    sdf = meshmod.SignedDistance.from_mesh(m)
    assert sdf.query(np.zeros((1, 3)))[0][0] < 0
    (root / "sdf").unlink()
    (root / "sdf").mkdir()
    name = diskcache.key("x")
    (root / "sdf" / f"{name}.npz").write_bytes(b"garbage")
    assert diskcache.read("sdf", name) is None


def test_keys_change_with_every_part():
    assert diskcache.key("a", 1) != diskcache.key("a", 2) != diskcache.key("b", 2)
    assert diskcache.key("a", 1) == diskcache.key("a", 1)
