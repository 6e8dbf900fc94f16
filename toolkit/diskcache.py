"""The toolkit's cache on disk: what takes seconds to build and depends only on its inputs (an
object's convex decomposition and distance grid, the hand's fingertip database).

Entries live under ``$XDG_CACHE_HOME/bimanual-grasp-toolkit/<kind>/`` (default ``~/.cache``),
one ``.npz`` per key, or a folder of ``.npy`` files read memory-mapped (:func:`write_mapped`,
:func:`read_mapped`: for large entries of which a query reads a few rows).  A key is a hash
of everything the entry depends on, including :data:`FORMAT` and the builder's own
parameters, so a changed input or builder is a new key, never a stale hit.  Writes go to a
temporary file renamed into place (two processes that build the same entry both write a
whole file).  The cache is an optimisation: a directory
that cannot be written, or an entry that cannot be read, means the entry is built again.
"""

from __future__ import annotations

import hashlib
import os
import shutil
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


def read_mapped(kind: str, name: str, keys: tuple[str, ...]) -> dict[str, np.ndarray] | None:
    """The arrays ``keys`` of the folder entry ``name``, memory-mapped read-only (pages are
    read when touched), or None when one is absent or unreadable."""
    folder = cache_dir(kind) / name
    try:
        return {k: np.load(folder / f"{k}.npy", mmap_mode="r", allow_pickle=False) for k in keys}
    except (OSError, ValueError):
        return None


def write_mapped(kind: str, name: str, **arrays: np.ndarray) -> None:
    """Store ``arrays`` as the folder entry ``name`` (written aside, then renamed into place;
    silently not when the cache cannot be written or another process was first)."""
    folder = cache_dir(kind) / name
    tmp = folder.with_name(f"{name}.{os.getpid()}.tmp")
    try:
        tmp.mkdir(parents=True, exist_ok=True)
        for k, a in arrays.items():
            np.save(tmp / f"{k}.npy", np.asarray(a), allow_pickle=False)
        if folder.exists():  # one read_mapped could not read, or another process's equal one
            shutil.rmtree(folder)
        os.replace(tmp, folder)
    except OSError:
        shutil.rmtree(tmp, ignore_errors=True)


def file_hash(path: str | Path) -> str:
    """Content hash of a file (a URDF, say)."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:20]


__all__ = ["cache_dir", "file_hash", "key", "read", "read_mapped", "write", "write_mapped"]
