"""The report's side-by-side of the paper's Tables I-III, from a trials.csv made up here: every
cell ours / the paper's (difference), the overall rows both the paper's way and pooled, the paper's
Table II and III columns in summary.csv, and no such section for a run on objects the paper
did not use."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from toolkit.report import PAPER_TABLES, read_paper_reference, write_report

COLUMNS = ["object", "variant", "trial", "seed", "success", "failed_stage", "quality", "ik_solver", "ik_success",
           "path_length", "lifted", "t_cloud_ms", "t_normals_ms", "t_approach_ms", "t_slicing_ms", "t_triplets_ms",
           "t_grasp_search_ms", "t_ik_ms", "t_planning_ms", "t_execution_ms", "t_total_ms", "ik_calls", "n_points"]


def _trial(obj: str, k: int, ik: bool, path: bool) -> dict:
    return {"object": obj, "variant": "v", "trial": k, "seed": k, "success": str(path).lower(),
            "failed_stage": "" if path else "ik" if not ik else "planning", "quality": 0.05, "ik_solver": "analytic",
            "ik_success": str(ik).lower(), "path_length": 1.5 if path else "", "lifted": "", "t_cloud_ms": 10,
            "t_normals_ms": 40, "t_approach_ms": 2, "t_slicing_ms": 3, "t_triplets_ms": 5, "t_grasp_search_ms": 15,
            "t_ik_ms": 100 * (k + 1), "t_planning_ms": 50, "t_execution_ms": 0, "t_total_ms": 400, "ik_calls": 3,
            "n_points": 20000}


def _run(folder: Path, objects: list[str]) -> Path:
    folder.mkdir()
    with open(folder / "trials.csv", "w", newline="") as f:
        w = csv.DictWriter(f, COLUMNS)
        w.writeheader()
        for obj in objects:  # 4 trials: IK for 3, a path for 2
            for k in range(4):
                w.writerow(_trial(obj, k, ik=k < 3, path=k < 2))
    return write_report(folder, objects=objects)


def test_the_paper_tables_beside_ours(tmp_path):
    md = _run(tmp_path / "run", ["rugbyball", "wheel"]).read_text()
    ref = read_paper_reference()
    assert "## Beside the paper: Tables I-III" in md
    # Table I, the rugby ball: FC 100 of 4, IK 75 of the FC trials, a path for 66.7 of those
    r = ref["rugbyball"]
    assert (f"| rugbyball | 100.0 / {r['fc_pct']:.1f} ({100 - r['fc_pct']:+.1f}) | 75.0 / {r['ik_pct']:.1f} "
            f"({75 - r['ik_pct']:+.1f}) | 66.7 / {r['path_pct']:.1f} ({66.666667 - r['path_pct']:+.1f}) |") in md
    # Table III: Grasp = triplets + search (20 ms), IK mean 250, MP 50, Total their sum
    w = ref["wheel"]
    assert f"| wheel | 20.0 / {w['grasp_ms']:.1f} ({20 - w['grasp_ms']:+.1f}) | 250.0 / {w['ik_ms']:.1f}" in md
    assert f"| 320.0 / {w['total_ms']:.1f} ({320 - w['total_ms']:+.1f}) |" in md
    # the paper's overall figure is the mean of the objects' values
    fc_mean = (r["fc_pct"] + w["fc_pct"]) / 2
    assert f"| **mean of objects** | 100.0 / {fc_mean:.1f} ({100 - fc_mean:+.1f}) |" in md
    assert "| **pooled** |" in md
    summary = list(csv.DictReader(open(tmp_path / "run" / "summary.csv")))
    row = next(x for x in summary if x["object"] == "wheel")
    assert (float(row["n_points_mean"]), float(row["t_grasp_ms_mean"]), float(row["t_paper_total_ms_mean"])) == (20000, 20, 320)
    tex = (tmp_path / "run" / "tables.tex").read_text()
    assert tex.count("Table I") >= 1 and tex.count("\\begin{table}") == 2 + len(PAPER_TABLES)


def test_no_paper_tables_for_objects_the_paper_did_not_use(tmp_path):
    md = _run(tmp_path / "run", ["rugbyball", "bunny"]).read_text()
    assert "Beside the paper" not in md


@pytest.mark.parametrize("table", PAPER_TABLES)
def test_every_paper_column_is_a_reference_column_and_a_summary_key(table):
    from toolkit.report import SUMMARY_COLUMNS

    ref = read_paper_reference()
    for key, col, _, _ in table[1]:
        assert key in SUMMARY_COLUMNS and all(col in r for r in ref.values())
