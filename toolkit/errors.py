"""One exception hierarchy for the whole toolkit.

Library code raises these; only the CLI turns them into exit codes:
``InputError`` (and its subclasses) -> exit 2 with one line on stderr.
A valid query that finds no grasp is *not* an exception: it is a result with
``failed_stage`` set (see :mod:`toolkit.result`).
"""

from __future__ import annotations


class ToolkitError(Exception):
    """Base of every error the toolkit raises on purpose."""


class InputError(ToolkitError):
    """Bad input or usage: a missing file, an empty or NaN cloud, an unknown
    strategy, a YAML typo.  The message names the file, key or value at fault."""


class ConfigError(InputError):
    """An invalid configuration (unknown key, unknown strategy name, wrong type)."""


class CloudError(InputError):
    """A point cloud that cannot be searched (empty, non-finite, flat, too small)."""
