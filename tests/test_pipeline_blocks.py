"""The pipeline's robot-stage blocks: execution parameters and planner names are validated
with the key at fault named (exit 2 from the CLI)."""

from __future__ import annotations

import pytest

from toolkit.errors import ConfigError
from toolkit.pipeline import resolve_pipeline


def test_execution_block_is_validated():
    p = resolve_pipeline({"execution": {"lift_m": 0.05, "hold_s": 1.0}})
    assert p.execution == {"lift_m": 0.05, "hold_s": 1.0}
    assert p.as_dict()["execution"]["lift_m"] == 0.05
    with pytest.raises(ConfigError, match=r"pipeline\.execution\.lift_m"):
        resolve_pipeline({"execution": {"lift_m": "high"}})
    with pytest.raises(ConfigError, match=r"pipeline\.execution\.lfit_m.*unknown key"):
        resolve_pipeline({"execution": {"lfit_m": 0.1}})


def test_planner_block_is_validated_for_robot_stages():
    p = resolve_pipeline({"planner": {"name": "bit_star", "time_limit_s": 2.0}}, validate_robot=True)
    assert p.config("planner").time_limit_s == 2.0
    with pytest.raises(ConfigError, match=r"pipeline\.planner.*'rrt'.*rrt_connect"):
        resolve_pipeline({"planner": {"name": "rrt"}}, validate_robot=True)


def test_cli_rejects_unknown_planner_with_exit_2():
    from typer.testing import CliRunner

    from toolkit.cli import app

    res = CliRunner().invoke(app, ["grasp", "rugbyball", "--planner", "rrt", "--stages", "plan"])
    assert res.exit_code == 2
    assert "rrt_connect" in res.output
