"""The package installs like any other: a built wheel carries the catalog, the robot
description and URDF and the experiment files, and a toolkit imported from that wheel (not the
checkout) answers from any folder."""

from __future__ import annotations

import json
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _declared_packages() -> list[str]:
    import tomllib

    return tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]


def test_every_source_package_is_declared():
    """pyproject lists its packages (the data folders map to packages outside toolkit/): a new
    subpackage of toolkit/ that is not listed would be missing from every wheel."""
    found = sorted(
        ".".join(p.parent.relative_to(REPO).parts) for p in (REPO / "toolkit").rglob("__init__.py") if "__pycache__" not in p.parts
    )
    declared = _declared_packages()
    assert sorted(x for x in declared if not x.startswith("toolkit._data")) == found
    assert {"toolkit._data.objects", "toolkit._data.urdf", "toolkit._data.experiments"} <= set(declared)


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    res = subprocess.run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "-w", str(out), str(REPO)],
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stderr[-3000:]
    (whl,) = out.glob("*.whl")
    return whl


@pytest.mark.ci
def test_the_wheel_ships_the_data_folders(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    catalog = (REPO / "objects" / "catalog.yaml").read_text()
    for rel in ("objects/catalog.yaml", "urdf/adars.urdf", "urdf/adars.yaml", "experiments/ablation.yaml"):
        assert f"toolkit/_data/{rel}" in names, rel
    for mesh in (REPO / "objects" / "meshes").iterdir():
        assert f"toolkit/_data/objects/meshes/{mesh.name}" in names
        assert mesh.name in catalog
    for mesh in (REPO / "urdf" / "meshes").iterdir():
        assert f"toolkit/_data/urdf/meshes/{mesh.name}" in names
    assert not any(n.startswith(("tests/", "results/")) for n in names)
    meta = next(n for n in names if n.endswith(".dist-info/METADATA"))
    requires = zipfile.ZipFile(wheel).read(meta).decode()
    assert "Requires-Dist: vhacdx" in requires  # the execute stage's convex decomposition
    assert "Requires-Dist: trimesh[easy]" in requires  # rtree for closest points, which yourdfpy brought before
    assert "Requires-Dist: viser" in requires and "Requires-Dist: yourdfpy" in requires  # toolkit view
    assert 'playwright>=1.40; extra == "test"' in requires  # only the viewer's browser tests drive a browser


# Imports toolkit from the unpacked wheel, never from the checkout: the editable install's
# finder is taken off sys.meta_path and the checkout off sys.path first.
_RUN_FROM_WHEEL = """
import sys
from pathlib import Path
site, repo = sys.argv[1], Path(sys.argv[2]).resolve()
sys.meta_path[:] = [f for f in sys.meta_path if "editable" not in type(f).__module__ + repr(f)]
sys.path[:] = [site] + [p for p in sys.path if p and Path(p).resolve() != repo]
import toolkit
assert toolkit.__file__.startswith(site), toolkit.__file__
sys.argv = ["toolkit", *sys.argv[3:]]
from toolkit.cli import main
main()
"""


@pytest.mark.ci
def test_a_toolkit_from_the_wheel_answers_from_any_folder(wheel, tmp_path):
    """From an empty folder: the catalog's rugby ball through IK (the URDF, its description and
    the hand databases from the package), its JSON naming the packaged URDF by absolute path,
    and an experiment given by its name."""
    site = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(site)
    work = tmp_path / "work"
    work.mkdir()

    def run(*args):
        return subprocess.run([sys.executable, "-c", _RUN_FROM_WHEEL, str(site), str(REPO), *args],
                              cwd=work, capture_output=True, text=True, timeout=600)

    res = run("grasp", "rugbyball", "--stages", "ik", "--json")
    assert res.returncode in (0, 1), res.stderr[-3000:]
    doc = json.loads(res.stdout)
    assert doc["grasp"] is not None and doc["ik"] is not None
    assert Path(doc["ik"]["urdf"]).is_absolute() and doc["ik"]["urdf"].startswith(str(site))
    res = run("validate", "quick")
    assert res.returncode == 0, res.stderr[-3000:]
    assert "results/quick" in res.stdout + res.stderr


def test_the_toolkits_experiments_are_found_by_name_from_any_folder(tmp_path, monkeypatch):
    """`toolkit run ablation` (or the README's experiments/ablation.yaml) from a folder without
    it runs the toolkit's own file; a file that exists, or any other path, is taken as given."""
    from toolkit.experiment import shipped_experiment, shipped_experiments
    from toolkit.paths import data_dir

    monkeypatch.chdir(tmp_path)
    own = data_dir("experiments") / "quick.yaml"
    assert {"ablation", "quick", "paper"} <= set(shipped_experiments())
    for given in ("quick", "quick.yaml", "experiments/quick.yaml"):
        assert shipped_experiment(Path(given)) == own
    for given in ("nosuch", "other/quick.yaml"):
        assert shipped_experiment(Path(given)) == Path(given)
    (tmp_path / "quick.yaml").write_text("name: mine\n")
    assert shipped_experiment(Path("quick.yaml")) == Path("quick.yaml")
