"""Imports every built-in strategy module so their decorators register them."""

from .contacts import approach, metric, pairing, sampling, slicing  # noqa: F401
from .robot import ik  # noqa: F401
from .planning import planners  # noqa: F401
