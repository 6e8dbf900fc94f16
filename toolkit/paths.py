"""Where the project's data lives: the catalog (``objects/``), the robot description and URDF
(``urdf/``) and the experiment files (``experiments/``).

In a checkout (and an editable install) they are the repository's own folders; a built wheel or
a plain ``pip install .`` ships copies inside the package (``toolkit/_data/<name>``, see
``pyproject.toml``), found with :mod:`importlib.resources`, so an installed ``toolkit`` answers
from any folder.
"""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path

CHECKOUT = Path(__file__).resolve().parents[1]
DATA_FOLDERS = ("objects", "urdf", "experiments")


def data_dir(name: str) -> Path:
    """The folder ``name`` (one of :data:`DATA_FOLDERS`): the copy inside the installed package
    when there is one, else the checkout's."""
    assert name in DATA_FOLDERS, name
    shipped = Path(str(files("toolkit"))) / "_data" / name
    return shipped if shipped.is_dir() else CHECKOUT / name


def record_path(path: Path) -> str:
    """``path`` as a record names it: relative to the repository root in a checkout, absolute
    for an installed package."""
    try:
        return path.resolve().relative_to(CHECKOUT).as_posix() if (CHECKOUT / "pyproject.toml").is_file() else str(path)
    except ValueError:
        return str(path)
