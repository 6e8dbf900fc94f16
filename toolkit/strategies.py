"""The filled registries: every family, every built-in strategy, and those of other packages.

Importing this module imports the built-in strategy modules (their decorators register them)
and then every ``toolkit.strategies`` entry point (a module imported for its decorators; one
that fails to import is reported as a warning and skipped).  Read the families from here::

    from toolkit.strategies import FAMILIES, IK
    IK.names()  # ['analytic', 'dls', 'lm', 'pybullet', 'transpose']

Each family's protocol and registry live with its code: :mod:`toolkit.contacts.families`,
:mod:`toolkit.planning.family`, :mod:`toolkit.robot.families`.
"""

from __future__ import annotations

import warnings
from importlib.metadata import entry_points

from .contacts import approach, metric, pairing, sampling, slicing  # noqa: F401  (registers them)
from .contacts.families import APPROACH, METRIC, PAIRING, SAMPLER, SLICER
from .planning import planners  # noqa: F401
from .planning.family import PLANNER
from .reconstruction import RECONSTRUCTION
from .registry import Registry
from .robot import controllers, ik  # noqa: F401
from .robot.families import CONTROLLER, IK

FAMILIES: dict[str, Registry] = {
    r.family: r for r in (APPROACH, SLICER, SAMPLER, PAIRING, METRIC, IK, PLANNER, CONTROLLER, RECONSTRUCTION)
}


def _load_plugins() -> None:
    for ep in entry_points(group="toolkit.strategies"):
        try:
            ep.load()
        except Exception as exc:  # a broken plugin must not take the toolkit down
            warnings.warn(f"toolkit plugin {ep.name!r} failed to load: {exc}", stacklevel=2)


_load_plugins()

__all__ = ["APPROACH", "CONTROLLER", "FAMILIES", "IK", "METRIC", "PAIRING", "PLANNER", "RECONSTRUCTION", "SAMPLER", "SLICER"]
