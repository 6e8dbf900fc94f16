"""The paper's Tables I-III as shipped (experiments/paper_reference.csv): every cell of the ten
objects, checked against the figures the paper's text gives for them, and against paper.yaml."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]
COLUMNS = ["object", "fc_pct", "ik_pct", "path_pct", "n_points", "normals_ms", "approach_ms", "slices_ms",
           "grasp_ms", "ik_ms", "mp_ms", "total_ms"]


@pytest.fixture(scope="module")
def rows() -> list[dict]:
    with open(REPO / "experiments" / "paper_reference.csv", newline="") as f:
        reader = csv.DictReader(f)
        assert reader.fieldnames == COLUMNS
        return [{k: (v if k == "object" else float(v)) for k, v in r.items()} for r in reader]


def _mean(rows, key):
    return sum(r[key] for r in rows) / len(rows)


def test_the_tables_reproduce_the_papers_own_overall_figures(rows):
    """Section VI: force closure in 86.66% of the 300 trials, IK for 90.49% of those, a path for
    90.33% of these (the paper averages the ten objects' percentages: the Path column gives
    90.36), and IK 1994 ms on average (Table III)."""
    assert len(rows) == 10
    assert _mean(rows, "fc_pct") == pytest.approx(86.66, abs=0.005)
    assert _mean(rows, "ik_pct") == pytest.approx(90.49, abs=0.01)
    assert _mean(rows, "path_pct") == pytest.approx(90.33, abs=0.05)
    assert _mean(rows, "ik_ms") == pytest.approx(1994, abs=1)


def test_the_reference_objects_are_paper_yaml_s_and_the_catalog_s():
    from toolkit.catalog import catalog_names

    with open(REPO / "experiments" / "paper_reference.csv", newline="") as f:
        names = [r["object"] for r in csv.DictReader(f)]
    exp = yaml.safe_load((REPO / "experiments" / "paper.yaml").read_text())
    assert sorted(exp["objects"]) == sorted(names)
    assert set(names) <= set(catalog_names())
