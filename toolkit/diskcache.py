"""The toolkit's cache on disk: what takes seconds to build and depends only on its inputs (an
object's convex decomposition and distance grid, the hand's fingertip database).

Entries live under ``$XDG_CACHE_HOME/bimanual-grasp-toolkit/<kind>/`` (default ``~/.cache``),
one ``.npz`` per key.  A key is a hash of everything the entry depends on, including
:data:`FORMAT` and the builder's own parameters, so a changed input or builder is a new key,
never a stale hit.  Writes go to a temporary file renamed into place (two processes that
build the same entry both write a whole file).  The cache is an optimisation: a directory
that cannot be written, or an entry that cannot be read, means the entry is built again.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numpy as np

FORMAT = 1  # bump when an entry's layout changes


def cache_dir(kind: str) -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "bimanual-grasp-toolkit" / kind


def key(*parts) -> str:
    """A short hash of ``parts`` (their ``repr``s) and :data:`FORMAT`."""
    h = hashlib.sha256(repr((FORMAT, *parts)).encode())
    return h.hexdigest()[:24]


def read(kind: str, name: str) -> dict[str, np.ndarray] | None:
    """The arrays stored under ``name``, or None (absent or unreadable)."""
    path = cache_dir(kind) / f"{name}.npz"
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError, KeyError):
        return None


def write(kind: str, name: str, **arrays: np.ndarray) -> None:
    """Store ``arrays`` under ``name`` (atomically; silently not when the cache cannot be written)."""
    path = cache_dir(kind) / f"{name}.npz"
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f"{path.stem}.{os.getpid()}.tmp.npz")
        np.savez(tmp, **arrays)
        os.replace(tmp, path)
    except OSError:
        pass


def file_hash(path: str | Path) -> str:
    """Content hash of a file (a URDF, say)."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:20]


__all__ = ["cache_dir", "file_hash", "key", "read", "write"]
