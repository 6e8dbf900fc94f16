"""The pipeline's robot-stage blocks (ik, planner, controller) and the object's physical model:
every bad block is one ConfigError naming the key at fault and what is allowed (exit 2 from the
CLI), and the friction the planner assumes is the object's unless metric.mu says otherwise."""

from __future__ import annotations

import pytest

from toolkit.errors import ConfigError, InputError
from toolkit.pipeline import ROBOT_FAMILIES, resolve_pipeline
from toolkit.strategies import FAMILIES


@pytest.mark.parametrize("family", ROBOT_FAMILIES)
def test_unknown_robot_strategy_lists_the_known_ones(family):
    known = FAMILIES[family].names()
    with pytest.raises(ConfigError) as e:
        resolve_pipeline({family: {"name": "nosuch"}}, validate_robot=True)
    msg = str(e.value)
    assert msg.startswith(f"pipeline.{family}") and "'nosuch'" in msg
    assert all(n in msg for n in known) and "\n" not in msg


@pytest.mark.parametrize("family", ROBOT_FAMILIES)
def test_unknown_robot_parameter_names_the_key_and_the_allowed_ones(family):
    name = FAMILIES[family].names()[0]
    with pytest.raises(ConfigError) as e:
        resolve_pipeline({family: {"name": name, "no_such_key": 1}}, validate_robot=True)
    msg = str(e.value)
    assert f"pipeline.{family}.no_such_key: unknown key" in msg and "allowed keys: name, " in msg and "\n" not in msg


@pytest.mark.parametrize("family, key, value", [("ik", "max_restarts", 0), ("planner", "time_limit_s", "long"),
                                                ("controller", "lift_m", -0.1), ("controller", "arm_torque_nm", [1.0, 2.0])])
def test_robot_parameter_of_the_wrong_value_names_the_key(family, key, value):
    with pytest.raises(ConfigError, match=rf"pipeline\.{family}\.{key}"):
        resolve_pipeline({family: {key: value}}, validate_robot=True)


def test_planner_and_controller_blocks_are_validated_for_robot_stages():
    p = resolve_pipeline({"planner": {"name": "bit_star", "time_limit_s": 2.0}, "controller": {"hold_s": 1.0}},
                         validate_robot=True)
    assert p.config("planner").time_limit_s == 2.0
    c = p.config("controller")
    assert c.name == "squeeze_offset" and c.hold_s == 1.0  # parameters alone update the default controller
    assert p.as_dict()["controller"]["hold_s"] == 1.0
    assert resolve_pipeline({"controller": "equal_grip"}).config("controller").name == "equal_grip"
    with pytest.raises(ConfigError, match=r"pipeline\.planner.*'rrt'.*rrt_connect"):
        resolve_pipeline({"planner": {"name": "rrt"}}, validate_robot=True)


def test_the_execution_block_of_earlier_versions_says_where_its_keys_went():
    with pytest.raises(ConfigError) as e:
        resolve_pipeline({"execution": {"lift_m": 0.05}})
    msg = str(e.value)
    assert msg.startswith("pipeline.execution:") and "controller:" in msg and "search.screen_holding" in msg
    assert "--friction" in msg and "\n" not in msg


def test_holding_screen_is_a_search_policy():
    s = resolve_pipeline({"search": {"screen_holding": False, "screen_max_skips": 3}}).search
    assert s.screen_holding is False and s.screen_max_skips == 3
    with pytest.raises(ConfigError, match=r"pipeline\.search\.screen_max_skips"):
        resolve_pipeline({"search": {"screen_max_skips": -1}})


def test_the_metric_assumes_the_objects_friction_unless_told():
    p = resolve_pipeline()
    assert p.config("metric").mu is None
    assert p.build_metric(0.7).mu == 0.7 and p.build_metric(0.25).config.mu == 0.25
    fixed = resolve_pipeline({"metric": {"mu": 0.3}})
    assert fixed.build_metric(0.7).mu == 0.3  # set: the friction the planner assumes, whatever the object's


def test_object_mass_and_friction_reach_the_result():
    from toolkit.objects import load_object
    from toolkit.query import run_query

    obj = load_object("rugbyball", mass_kg=2.5, friction=0.6)
    assert obj.mass_kg == 2.5 and obj.friction == 0.6
    assert load_object("rugbyball").mass_kg == 0.44  # the catalog's
    r = run_query(obj, seed=0, stages="contacts")
    d = r.to_json()
    assert d["object"]["mass_kg"] == 2.5 and d["object"]["friction"] == 0.6 and d["object"]["model"] == "mesh"
    assert d["grasp"]["quality"]["mu"] == 0.6 and d["grasp"]["type"] == "precision"
    fixed = run_query(obj, resolve_pipeline({"metric": {"mu": 0.4}}), seed=0, stages="contacts")
    assert fixed.to_json()["grasp"]["quality"]["mu"] == 0.4
    for kw, needle in (({"mass_kg": 0.0}, "--mass"), ({"mass_kg": float("nan")}, "--mass"), ({"friction": -1.0}, "--friction"),
                       ({"friction": 3.0}, "--friction")):
        with pytest.raises(InputError, match=needle):
            load_object("rugbyball", **kw)


@pytest.mark.parametrize("args, needle", [
    (["--planner", "rrt", "--stages", "plan"], "rrt_connect"),
    (["--controller", "pid", "--stages", "execute"], "balanced_grip"),
    (["--ik", "newton", "--stages", "ik"], "analytic"),
    (["--mass", "-2", "--stages", "contacts"], "--mass"),
    (["--friction", "0", "--stages", "contacts"], "--friction"),
])
def test_cli_rejects_bad_robot_options_with_exit_2(args, needle):
    from typer.testing import CliRunner

    from toolkit.cli import app

    res = CliRunner().invoke(app, ["grasp", "rugbyball", *args])
    assert res.exit_code == 2, res.output
    assert needle in res.output and "Traceback" not in res.output
    assert len([ln for ln in res.output.splitlines() if ln.startswith("error:")]) == 1
