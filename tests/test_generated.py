"""The generated benchmark set (toolkit.generated) and the end-to-end benchmark (bench e2e)."""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from toolkit.cli import app
from toolkit.errors import InputError
from toolkit.generated import KINDS, MAX_EXTENT_M, MIN_EXTENT_M, MIN_HEIGHT_M, generated_set, generated_shape, parse_name


@pytest.fixture(scope="module")
def shapes():
    return generated_set(30, seed=3)


def test_the_set_has_every_kind_watertight_and_in_the_size_range(shapes):
    assert len(shapes) == 30
    assert {s.kind for s in shapes} == set(KINDS)
    for s in shapes:
        m = s.mesh
        assert m.is_watertight and m.volume > 0, s.name
        ext = m.bounds[1] - m.bounds[0]
        assert MIN_EXTENT_M - 1e-9 <= ext[0] <= MAX_EXTENT_M + 1e-9, (s.name, ext)
        assert ext.max() <= MAX_EXTENT_M + 1e-9 and ext[2] >= MIN_HEIGHT_M - 1e-9, (s.name, ext)
        assert np.allclose(m.bounds.mean(axis=0), 0.0, atol=1e-9), s.name


def test_shapes_differ_and_the_same_seed_gives_the_same_set(shapes):
    again = generated_set(30, seed=3)
    for a, b in zip(shapes, again):
        assert a.name == b.name and np.array_equal(a.mesh.vertices, b.mesh.vertices)
    # a shape does not depend on the size of the set it was asked in
    assert np.array_equal(generated_shape(3, 7).mesh.vertices, shapes[7].mesh.vertices)
    other = generated_set(6, seed=4)
    assert not any(np.allclose(a.mesh.extents, b.mesh.extents) for a, b in zip(shapes[:6], other))
    vols = sorted(round(float(s.mesh.volume), 6) for s in shapes)
    assert len(set(vols)) == len(vols)


def test_names_parse_back_and_load_as_objects(shapes):
    from toolkit.objects import load_object

    s = shapes[4]
    assert parse_name(s.name) == (3, 4)
    assert parse_name("gen3-04-box") is None  # shape 4 is not a box
    assert parse_name("rugbyball") is None
    obj = load_object(s.name)
    assert np.allclose(obj.mesh.extents, s.mesh.extents)
    assert obj.mass_kg == 1.0 and obj.friction > 0
    with pytest.raises(InputError, match="not a generated shape"):
        load_object("gen3-04-box")


def test_bench_e2e_counts_every_query_and_reports_the_sets_apart():
    res = CliRunner().invoke(app, ["bench", "e2e", "--objects", "package", "--generated", "2", "--gen-seed", "5",
                                   "--seeds", "1", "--stages", "contacts", "--cold", "0", "--per", "query", "--json"])
    assert res.exit_code == 0, res.output
    rows = json.loads(res.stdout)
    assert [(r["set"], r["object"]) for r in rows] == [("catalog", "package"), ("generated", "gen5-00-superquadric"),
                                                       ("generated", "gen5-01-box")]
    for r in rows:
        assert r["total_ms"] >= r["search_ms"] > 0 and r["ik_ms"] == 0 and r["ik_calls"] == 0
    res = CliRunner().invoke(app, ["bench", "e2e", "--objects", "package", "--generated", "2", "--gen-seed", "5",
                                   "--seeds", "1", "--stages", "contacts", "--cold", "0", "--json"])
    summary = {r["set"]: r for r in json.loads(res.stdout)}
    assert set(summary) == {"catalog", "generated", "all"}
    assert summary["all"]["queries"] == 3 and summary["generated"]["queries"] == 2
    bad = CliRunner().invoke(app, ["bench", "e2e", "--per", "shape"])
    assert bad.exit_code == 2 and "--per" in bad.output


def test_bench_e2e_times_a_cold_process_apart_from_its_query():
    res = CliRunner().invoke(app, ["bench", "e2e", "--objects", "package", "--generated", "0", "--seeds", "1",
                                   "--stages", "contacts", "--cold", "1", "--json"])
    assert res.exit_code == 0, res.output
    (row,) = json.loads(res.stdout)
    assert row["set"] == "catalog" and row["queries"] == 1 and row["fc"] == 1
    # a fresh interpreter imports the toolkit and its libraries: that is start-up, not the query
    assert 100.0 < row["cold_startup_ms"] < 60_000.0
    # the cold process also pays the first calls inside its stages (compiled kernels, caches)
    assert 100.0 < row["cold_over_warm_ms"] < 60_000.0
