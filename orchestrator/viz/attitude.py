"""Attitude quantities shown in the 3-D view and the filter plots: tilt exaggeration, attitude errors.

Quaternions are scalar first, q_p^n (docs/design.md §2).
"""
from __future__ import annotations

import numpy as np

from ...components.physics.transform import dcm_from_quat, euler_from_small_dcm, quat_product
from .display import EULER_ERRORS


def exaggerate_tilt(q: np.ndarray, factor: float) -> np.ndarray:
    """Multiply the tilt of platform attitudes by ``factor``, keeping their azimuth twist.

    Swing-twist decomposition about the platform z axis: q = s ⊗ w with the
    twist w = [q0, 0, 0, q3]/|·| (a rotation about platform z) and the swing
    s = q ⊗ w* (a rotation about a horizontal axis of n by exactly the tilt
    angle, since w leaves z fixed). The swing angle is scaled by ``factor``.

    Parameters
    ----------
    q : (n, 4) attitudes q_p^n, scalar first (docs/design.md §2).
    factor : tilt multiplier (1 returns q).

    Returns
    -------
    (n, 4) attitudes, scalar first, whose tilt is ``factor`` times that of q.
    """
    q = np.atleast_2d(np.asarray(q, dtype=float))
    w, z = q[:, 0], q[:, 3]
    norm = np.hypot(w, z)
    safe = norm > 0.0  # a 180-degree tilt has no defined twist: use none
    tw = np.where(safe, w / np.where(safe, norm, 1.0), 1.0)
    tz = np.where(safe, z / np.where(safe, norm, 1.0), 0.0)
    zero = np.zeros_like(tw)
    s0, s1, s2, _ = quat_product(q.T, np.array([tw, zero, zero, -tz]))
    sin_half = np.hypot(s1, s2)
    half = np.arctan2(sin_half, s0) * factor
    has_axis = sin_half > 0.0
    ax = np.where(has_axis, s1 / np.where(has_axis, sin_half, 1.0), 1.0)
    ay = np.where(has_axis, s2 / np.where(has_axis, sin_half, 1.0), 0.0)
    swing = np.array([np.cos(half), np.sin(half) * ax, np.sin(half) * ay, zero])
    return np.asarray(quat_product(swing, np.array([tw, zero, zero, tz]))).T


def xyzw(q: np.ndarray) -> np.ndarray:
    """Scalar-first (n, 4) quaternions in Rerun's x, y, z, w order."""
    return np.asarray(q)[:, [1, 2, 3, 0]]


def actual_attitude_error(qg: np.ndarray, qt: np.ndarray, names: tuple[str, ...]) -> np.ndarray:
    """The true attitude error GINS vs true model, (n, len(names)) SI.

    ``d_phi/d_theta/d_psi``: ε from C(q_G) C(q_T)ᵀ = I + [ε×] (docs/design.md §4,
    case 1); ``d_q0..3``: δq = q_G − q_T (cases 2 and 3).

    Parameters
    ----------
    qg, qt : (n, 4) quaternions q_p^n of the GINS and of the true model.
    """
    if names == EULER_ERRORS:
        cg, ct = dcm_from_quat(qg.T), dcm_from_quat(qt.T)  # (3, 3, n)
        # C_G C_Tᵀ, summed element by element so that every row is computed alike
        dc = np.array([[sum(cg[i, j] * ct[k, j] for j in range(3)) for k in range(3)] for i in range(3)])
        return np.asarray(euler_from_small_dcm(dc)).T
    return qg - qt
