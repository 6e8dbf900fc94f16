"""Tests of the object catalog (objects/catalog.yaml, objects/meshes, toolkit/catalog.py)."""

from __future__ import annotations

import importlib.util
import textwrap
from pathlib import Path

import numpy as np
import pytest
import trimesh

from toolkit.catalog import CATALOG_DIR, CatalogEntry, catalog_names, get_entry, load_catalog
from toolkit.errors import InputError

PAPER_OBJECTS = [
    "angrybird", "bunny", "detergent", "detergent2", "football", "ironmanmask",
    "package", "pan", "rugbyball", "wheel", "wood",
]

# (x, y, z) extents in metres of each object as placed (z up), within 5 mm
EXPECTED_EXTENTS = {
    "rugbyball": (0.30, 0.19, 0.19),
    "wheel": (0.45, 0.15, 0.45),
    "detergent": (0.22, 0.12, 0.32),
    "detergent2": (0.15, 0.15, 0.34),
    "football": (0.30, 0.30, 0.30),
    "pan": (0.55, 0.30, 0.09),
    "wood": (0.55, 0.148, 0.146),
    "package": (0.45, 0.22, 0.25),
    "ironmanmask": (0.25, 0.30, 0.125),
    "angrybird": (0.35, 0.244, 0.326),
    "bunny": (0.164, 0.35, 0.256),
}

GOOD_ENTRY = {
    "mesh": "meshes/plank.obj",
    "source": "test",
    "description": "test plank",
    "scale": 1.0,
    "rotation_rpy": [0.0, 0.0, 0.0],
    "mass_kg": 2.4,
    "friction": 0.4,
}


def _load_build_module():
    spec = importlib.util.spec_from_file_location("build_catalog", CATALOG_DIR / "build_catalog.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _write_catalog(tmp_path: Path, entries: dict, text: str | None = None) -> Path:
    import yaml

    path = tmp_path / "catalog.yaml"
    path.write_text(text if text is not None else yaml.safe_dump({"objects": entries}))
    return path


# ---------------------------------------------------------------------------
# the catalog as shipped
# ---------------------------------------------------------------------------
def test_catalog_has_the_paper_objects():
    names = catalog_names()
    assert len(names) >= 11
    assert set(PAPER_OBJECTS) <= set(names)
    assert names == sorted(names)
    assert all(n == n.lower() for n in names)


@pytest.mark.parametrize("name", sorted(EXPECTED_EXTENTS))
def test_entry_loads_at_real_size(name):
    entry = get_entry(name)
    assert isinstance(entry, CatalogEntry) and entry.name == name
    assert entry.mesh_path().is_file()
    mesh = entry.load_mesh()
    assert isinstance(mesh, trimesh.Trimesh)
    assert len(mesh.faces) > 0 and np.isfinite(mesh.vertices).all()
    assert 0.25 <= mesh.extents.max() <= 0.75
    np.testing.assert_allclose(mesh.bounds.mean(axis=0), 0.0, atol=1e-9)
    np.testing.assert_allclose(mesh.extents, EXPECTED_EXTENTS[name], atol=0.005)
    assert entry.mass_kg > 0
    assert 0 < entry.friction <= 1.5
    assert entry.description and entry.source
    # a mesh that is not watertight must say so in its description
    if not mesh.is_watertight:
        assert "not watertight" in entry.description.lower()


def test_every_catalog_entry_is_checked_here():
    assert set(catalog_names()) == set(EXPECTED_EXTENTS)


def test_friction_is_the_papers():
    assert {e.friction for e in load_catalog().values()} == {0.4}


def test_generated_meshes_are_small():
    for name, entry in load_catalog().items():
        if entry.mesh.startswith("pybullet_data://"):
            continue
        path = entry.mesh_path()
        assert path.parent == CATALOG_DIR / "meshes"
        assert path.stat().st_size < 1_000_000
        assert len(entry.load_mesh().faces) <= 8000, name


def test_all_meshes_are_closed_as_loaded():
    # outward normals matter downstream (thumb/finger points are told apart by normal direction)
    for name, entry in load_catalog().items():
        mesh = entry.load_mesh()
        assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0, name


def test_pybullet_meshes_are_referenced_not_copied():
    entries = load_catalog()
    for name in ("football", "angrybird", "bunny"):
        assert entries[name].mesh.startswith("pybullet_data://")
        assert "pybullet_data" in entries[name].mesh_path().parts
    assert not list((CATALOG_DIR / "meshes").glob("soccerball*"))


def test_load_mesh_returns_a_copy():
    entry = get_entry("rugbyball")
    mesh = entry.load_mesh()
    mesh.vertices *= 10.0
    assert entry.load_mesh().extents.max() == pytest.approx(0.30, abs=1e-6)


def test_rotation_and_scale_are_applied(tmp_path):
    raw = dict(GOOD_ENTRY, mesh=str(CATALOG_DIR / "meshes" / "plank.obj"), scale=0.5,
               rotation_rpy=[0.0, 0.0, float(np.pi / 2)])
    entry = load_catalog(_write_catalog(tmp_path, {"plank_turned": raw}))["plank_turned"]
    np.testing.assert_allclose(entry.load_mesh().extents, [0.10, 0.30, 0.02], atol=1e-6)


def test_relative_mesh_resolves_against_the_catalog_folder(tmp_path):
    (tmp_path / "m").mkdir()
    trimesh.creation.box(extents=[0.3, 0.2, 0.1]).export(tmp_path / "m" / "b.obj")
    entry = load_catalog(_write_catalog(tmp_path, {"b": dict(GOOD_ENTRY, mesh="m/b.obj")}))["b"]
    assert entry.mesh_path() == tmp_path / "m" / "b.obj"
    np.testing.assert_allclose(entry.load_mesh().extents, [0.3, 0.2, 0.1], atol=1e-6)


def test_load_catalog_is_cached_and_copies():
    first = load_catalog()
    first.pop("wheel")
    assert "wheel" in load_catalog()
    assert load_catalog()["wheel"] is load_catalog()["wheel"]


# ---------------------------------------------------------------------------
# errors
# ---------------------------------------------------------------------------
def test_unknown_name_lists_the_known_ones():
    with pytest.raises(InputError) as err:
        get_entry("teapot")
    msg = str(err.value)
    assert "unknown object 'teapot'" in msg
    assert "known: " in msg and "rugbyball" in msg and "wheel" in msg


@pytest.mark.parametrize(
    "change, words",
    [
        ({"colour": "red"}, ["'plank'", "'colour'"]),
        ({"mass_kg": None}, ["'plank'", "'mass_kg'"]),
        ({"mass_kg": -1.0}, ["'plank'", "'mass_kg'"]),
        ({"friction": 2.0}, ["'plank'", "'friction'"]),
        ({"friction": 0}, ["'plank'", "'friction'"]),
        ({"scale": "big"}, ["'plank'", "'scale'"]),
        ({"rotation_rpy": [0, 0]}, ["'plank'", "'rotation_rpy'"]),
        ({"description": ""}, ["'plank'", "'description'"]),
    ],
)
def test_malformed_entry_names_entry_and_key(tmp_path, change, words):
    raw = dict(GOOD_ENTRY, **change)
    with pytest.raises(InputError) as err:
        load_catalog(_write_catalog(tmp_path, {"plank": raw}))
    for word in words:
        assert word in str(err.value)


@pytest.mark.parametrize("key", sorted(GOOD_ENTRY))
def test_missing_key_is_named(tmp_path, key):
    raw = {k: v for k, v in GOOD_ENTRY.items() if k != key}
    with pytest.raises(InputError, match=f"'plank'.*missing key '{key}'"):
        load_catalog(_write_catalog(tmp_path, {"plank": raw}))


@pytest.mark.parametrize(
    "text, words",
    [
        ("things: {}\n", ["'objects'"]),
        ("objects:\n  a: [1, 2\n", ["not valid YAML"]),
        ("objects: {}\n", ["'objects'"]),
        ("objects:\n  Plank: {}\n", ["'Plank'"]),
        ("objects: {}\nextra: 1\n", ["'extra'"]),
    ],
)
def test_malformed_file_raises_input_error(tmp_path, text, words):
    path = _write_catalog(tmp_path, {}, text=text)
    with pytest.raises(InputError) as err:
        load_catalog(path)
    for word in words:
        assert word in str(err.value)


def test_missing_catalog_file(tmp_path):
    with pytest.raises(InputError, match="nowhere.yaml"):
        load_catalog(tmp_path / "nowhere.yaml")


def test_missing_mesh_file_is_named(tmp_path):
    entries = load_catalog(_write_catalog(tmp_path, {
        "ghost": dict(GOOD_ENTRY, mesh="meshes/ghost.obj"),
        "gone": dict(GOOD_ENTRY, mesh="pybullet_data://no_such_mesh.obj"),
    }))
    with pytest.raises(InputError, match="ghost.obj"):
        entries["ghost"].mesh_path()
    with pytest.raises(InputError, match="no_such_mesh.obj"):
        entries["gone"].load_mesh()


# ---------------------------------------------------------------------------
# the build script
# ---------------------------------------------------------------------------
def test_build_is_deterministic_and_matches_committed_meshes(tmp_path):
    build = _load_build_module()
    first = build.build(tmp_path / "a")
    second = build.build(tmp_path / "b")
    assert sorted(first) == sorted(second)
    for name, path in first.items():
        assert path.read_bytes() == second[name].read_bytes(), name
        committed_path = CATALOG_DIR / "meshes" / f"{name}.obj"
        assert committed_path.is_file(), f"run objects/build_catalog.py: {committed_path} missing"
        fresh = trimesh.load(path, force="mesh", process=False)
        committed = trimesh.load(committed_path, force="mesh", process=False)
        assert len(fresh.vertices) == len(committed.vertices), name
        np.testing.assert_array_equal(fresh.faces, committed.faces)
        np.testing.assert_allclose(fresh.vertices, committed.vertices, atol=1e-5)
        np.testing.assert_allclose(fresh.bounds, committed.bounds, atol=1e-5)


OUT_OF_CATALOG = {"plank"}  # built as a hard case (a flat board), kept out on purpose (catalog.yaml)


def test_every_generated_mesh_is_in_the_catalog():
    build = _load_build_module()
    meshes = {e.mesh for e in load_catalog().values()}
    for name in build.BUILDERS:
        assert (f"meshes/{name}.obj" in meshes) != (name in OUT_OF_CATALOG), name


def test_documented_schema_example_is_accepted(tmp_path):
    text = textwrap.dedent(
        """
        objects:
          rugbyball:
            mesh: meshes/rugbyball.obj          # relative to the catalog's folder
            source: "trimesh icosphere scaled to a prolate ellipsoid"
            description: "..."
            scale: 1.0
            rotation_rpy: [0, 0, 0]
            mass_kg: 0.45
            friction: 0.4
        """
    )
    entry = load_catalog(_write_catalog(tmp_path, {}, text=text))["rugbyball"]
    assert entry.rotation_rpy == (0.0, 0.0, 0.0) and entry.mass_kg == 0.45 and entry.scale == 1.0
    assert entry.mesh_path  # resolution is lazy: the file need not exist to read the catalog
