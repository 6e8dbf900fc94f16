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


def test_mapped_entries_come_back_equal_and_a_broken_one_is_rebuilt(cache):
    """write_mapped / read_mapped: the arrays back equal and read-only (memory-mapped); a
    missing key or a file that is not an array gives None; writing again replaces a broken
    entry.  The hand database is stored this way."""
    from toolkit.robot.urdf import ROBOT_URDF

    a = np.arange(24.0).reshape(2, 3, 4)
    diskcache.write_mapped("t", "e", a=a, b=np.ones(3, dtype=np.int64))
    got = diskcache.read_mapped("t", "e", ("a", "b"))
    assert np.array_equal(got["a"], a) and got["b"].dtype == np.int64 and not got["a"].flags.writeable
    assert diskcache.read_mapped("t", "e", ("a", "c")) is None
    (diskcache.cache_dir("t") / "e" / "a.npy").write_bytes(b"garbage")
    assert diskcache.read_mapped("t", "e", ("a",)) is None
    diskcache.write_mapped("t", "e", a=2 * a)
    assert np.array_equal(diskcache.read_mapped("t", "e", ("a",))["a"], 2 * a)
    assert sorted(p.name for p in diskcache.cache_dir("t").iterdir()) == ["e"]  # no temporary left
    handdb.hand_database(str(ROBOT_URDF), "left")
    (entry,) = [p for p in diskcache.cache_dir("handdb").iterdir()]
    assert entry.is_dir() and {p.name for p in entry.iterdir()} == {"fingers.npy", "points.npy", "pads.npy", "features.npy"}


def test_keys_change_with_every_part():
    assert diskcache.key("a", 1) != diskcache.key("a", 2) != diskcache.key("b", 2)
    assert diskcache.key("a", 1) == diskcache.key("a", 1)
