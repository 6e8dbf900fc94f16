"""Small linear-algebra helpers for the hot loops (IK residuals, link poses, hand features)
and the damped least-squares step that the IK solvers and the palm-pose moves share.

numpy's general routines pay a fixed overhead that dominates on the tiny arrays of these
loops (``np.cross`` on a (3, 18, 3) or (1, 3) array, say); the helpers here avoid most of it.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg.lapack import dposv as _dposv

MAX_STEP_RAD = 0.4  # largest joint change of one damped step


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


def pose(p: np.ndarray, R: np.ndarray) -> np.ndarray:
    """(4, 4) homogeneous transform of position ``p`` (3,) and rotation ``R`` (3, 3)."""
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, p
    return T


def pose_error(current: tuple[np.ndarray, np.ndarray], goal: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """(6,) [position error; small-angle rotation error] of a frame (position, rotation)
    against its goal, world frame."""
    (pos, R), (p0, R0) = current, goal
    Re = R @ R0.T
    return np.concatenate([pos - p0, 0.5 * np.array([Re[2, 1] - Re[1, 2], Re[0, 2] - Re[2, 0], Re[1, 0] - Re[0, 1]])])


def _spd_solve(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """A^-1 b for a symmetric positive definite A (a damped normal matrix): LAPACK's Cholesky
    solver (half the work of the LU of np.linalg.solve); LU when A is not positive definite."""
    _, x, info = _dposv(A, b)
    return x if info == 0 else np.linalg.solve(A, b)


def damped_step(J: np.ndarray, e: np.ndarray, lam: float) -> np.ndarray:
    """J^T (J J^T + lambda^2 I)^-1 e, scaled down so no joint moves more than MAX_STEP_RAD.
    (With more rows than joints the same step is (J^T J + lambda^2 I)^-1 J^T e, the smaller solve.)"""
    if J.shape[0] > J.shape[1]:
        A = J.T @ J
        A.flat[:: A.shape[0] + 1] += lam**2
        step = _spd_solve(A, J.T @ e)
    else:
        A = J @ J.T
        A.flat[:: A.shape[0] + 1] += lam**2
        step = J.T @ _spd_solve(A, e)
    n = np.abs(step).max()
    return step * (MAX_STEP_RAD / n) if n > MAX_STEP_RAD else step
