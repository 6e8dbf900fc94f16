"""Small linear-algebra helpers for the hot loops (IK residuals, link poses, hand features).

numpy's general routines pay a fixed overhead that dominates on the tiny arrays of these
loops: ``np.cross`` costs 17-22 us on a (3, 18, 3) or (1, 3) array, the helpers here 5-11 us.
"""

from __future__ import annotations

import numpy as np


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product over the last axis of (..., 3) arrays, broadcasting like ``np.cross``."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def skew(v: np.ndarray) -> np.ndarray:
    """(m, 3, 3) matrices [v]x with [v]x @ u = v x u, for the rows of ``v`` (m, 3)."""
    S = np.zeros((len(v), 3, 3))
    S[:, 0, 1], S[:, 0, 2], S[:, 1, 2] = -v[:, 2], v[:, 1], -v[:, 0]
    S[:, 1, 0], S[:, 2, 0], S[:, 2, 1] = v[:, 2], -v[:, 1], v[:, 0]
    return S
