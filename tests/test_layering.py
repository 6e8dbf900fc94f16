"""The house's layers: no import circles, the geometry and the planners never import the
simulator, the planners never import the robot's internals, and validating a pipeline (its
controller included: the controllers import the physics only to execute) or loading a cloud
does not start PyBullet."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "toolkit"
#: modules (and packages) that are pure geometry or planning: no simulator in them
NO_SIMULATOR = ("toolkit.contacts", "toolkit.planning", "toolkit.cloud", "toolkit.mesh", "toolkit.objects",
                "toolkit.pipeline", "toolkit.registry", "toolkit.strategies", "toolkit.tolerances", "toolkit.stages.contacts",
                "toolkit.robot.grip", "toolkit.robot.pregrasp", "toolkit.robot.kinematics")


def _module_name(path: Path) -> str:
    rel = path.relative_to(PKG.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imports(path: Path) -> set[str]:
    """Every toolkit module ``path`` imports, at any depth of its code (lazy imports included)."""
    mod = _module_name(path)
    package = mod if path.name == "__init__.py" else mod.rsplit(".", 1)[0]
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            out.add(target)
            for a in node.names:  # `from . import x` may name a module
                out.add(f"{target}.{a.name}")
    return out


def _graph() -> dict[str, set[str]]:
    files = {_module_name(p): p for p in PKG.rglob("*.py")}
    graph = {}
    for name, path in files.items():
        deps = set()
        for target in _imports(path):
            while target and target not in files:  # `toolkit.robot.world.World` -> toolkit.robot.world
                target = target.rsplit(".", 1)[0] if "." in target else ""
            if target and target != name:
                deps.add(target)
        graph[name] = deps
    return graph


def test_no_import_circles():
    graph = _graph()
    # a package's __init__ imports its modules; a module importing a sibling through the package
    # would be a circle of the package, so those edges are followed like any other
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(n: str) -> None:
        state[n] = 1
        stack.append(n)
        for m in sorted(graph.get(n, ())):
            if state.get(m) == 1:
                cycle = stack[stack.index(m):] + [m]
                pytest.fail("import circle: " + " -> ".join(cycle))
            if m not in state:
                visit(m)
        stack.pop()
        state[n] = 2

    for n in sorted(graph):
        if n not in state:
            visit(n)


def test_geometry_and_planning_never_import_the_simulator():
    graph = _graph()
    files = {_module_name(p): p for p in PKG.rglob("*.py")}
    for name, path in files.items():
        if any(name == m or name.startswith(m + ".") for m in NO_SIMULATOR):
            assert not any(t.split(".")[0] == "pybullet" for t in _imports(path)), f"{name} imports pybullet"
            assert "toolkit.robot.world" not in graph[name] and "toolkit.robot.physics" not in graph[name], name


def test_planning_never_imports_the_robot_or_the_stages():
    graph = _graph()
    for name, deps in graph.items():
        if name.startswith("toolkit.planning"):
            bad = {d for d in deps if d.startswith(("toolkit.robot", "toolkit.stages", "toolkit.query"))}
            assert not bad, f"{name} imports {sorted(bad)}"


def test_validating_a_pipeline_and_loading_a_cloud_do_not_start_the_simulator(tmp_path):
    import numpy as np

    pts = np.random.default_rng(0).normal(size=(3000, 3)) * [0.15, 0.1, 0.1]
    np.save(tmp_path / "cloud.npy", pts)
    code = f"""
import sys
import numpy as np
from toolkit.objects import CloudConfig, load_object, make_cloud
from toolkit.pipeline import resolve_pipeline
from toolkit.experiment import build_experiment
from pathlib import Path
resolve_pipeline({{"controller": {{"name": "equal_grip"}}, "ik": "dls", "planner": "prm"}}, validate_robot=True)
build_experiment({{"name": "x", "objects": ["rugbyball"], "trials": 1, "stages": "execute"}}, Path("{tmp_path}/e.yaml"))
obj = load_object("{tmp_path}/cloud.npy")
make_cloud(obj, CloudConfig(), np.random.default_rng(0))
assert "pybullet" not in sys.modules, "pybullet was imported"
"""
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr[-2000:]
