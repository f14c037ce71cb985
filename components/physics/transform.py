"""Quaternions and attitude: Hamilton product, direction cosines, tilt, azimuth.

docs/design.md §2: quaternions are scalar first, q = [q0 q1 q2 q3] = q_p^n, so that
v^n = C(q) v^p. Functions take and return numpy arrays of shape (4,) or
(3, 3); the hot paths use scalar arithmetic, which for these sizes is faster
than vectorised numpy.
"""
from __future__ import annotations

import math
from typing import cast

import numpy as np

from .. import compiled
from ..compiled import Array
from ..linalg import matmul


def quat_product(p: Array, q: Array) -> Array:
    """Hamilton product p ⊗ q, both shape (4,), scalar first."""
    p0, p1, p2, p3 = p
    q0, q1, q2, q3 = q
    return np.array([
        p0 * q0 - p1 * q1 - p2 * q2 - p3 * q3,
        p0 * q1 + p1 * q0 + p2 * q3 - p3 * q2,
        p0 * q2 - p1 * q3 + p2 * q0 + p3 * q1,
        p0 * q3 + p1 * q2 - p2 * q1 + p3 * q0,
    ])


def quat_rate(q: Array, omega_body: Array, omega_frame: Array) -> Array:
    """Kinematics q̇ = ½ q ⊗ [0, ω_body] − ½ [0, ω_frame] ⊗ q (docs/design.md §3).

    Parameters
    ----------
    q : (4,) attitude q_p^n.
    omega_body : (3,) inertial rate of p in p axes, ω_ip^p [rad/s].
    omega_frame : (3,) inertial rate of n in n axes, ω_in^n [rad/s].
    """
    return 0.5 * (quat_product(q, np.array([0.0, *omega_body]))
                  - quat_product(np.array([0.0, *omega_frame]), q))


@compiled.jitable
def dcm_from_quat(q: Array | tuple[float, float, float, float]) -> Array:
    """Direction cosine matrix C(q), shape (3, 3), v^n = C v^p (docs/design.md §2)."""
    q0, q1, q2, q3 = q
    return np.array((  # rows as tuples: compiled, a nested list is built as lists first (15× slower)
        (q0 * q0 + q1 * q1 - q2 * q2 - q3 * q3, 2 * (q1 * q2 - q0 * q3), 2 * (q1 * q3 + q0 * q2)),
        (2 * (q1 * q2 + q0 * q3), q0 * q0 - q1 * q1 + q2 * q2 - q3 * q3, 2 * (q2 * q3 - q0 * q1)),
        (2 * (q1 * q3 - q0 * q2), 2 * (q2 * q3 + q0 * q1), q0 * q0 - q1 * q1 - q2 * q2 + q3 * q3),
    ))


@compiled.jitable
def quat_rate_matrix(q: Array | tuple[float, float, float, float]) -> Array:
    """U(q), shape (4, 3): ½ U(q) δω is the change of q̇ for a body-rate change δω.

    U(q) = [[-q1,-q2,-q3],[q0,-q3,q2],[q3,q0,-q1],[-q2,q1,q0]] (docs/design.md §4),
    so that q ⊗ [0, ω] = U(q) ω.
    """
    q0, q1, q2, q3 = q
    return np.array(((-q1, -q2, -q3), (q0, -q3, q2), (q3, q0, -q1), (-q2, q1, q0)))  # tuples: see dcm_from_quat


@compiled.jitable
def half_quat_rate_matrix(q: Array | tuple[float, float, float, float]) -> Array:
    """½ U(q) = U(q/2), shape (4, 3) (:func:`quat_rate_matrix` is linear): q̇ = ½ U(q) ω."""
    return quat_rate_matrix((0.5 * q[0], 0.5 * q[1], 0.5 * q[2], 0.5 * q[3]))


def normalize(q: Array) -> Array:
    """q / |q|."""
    return q / math.sqrt(float(matmul(q, q)))


@compiled.jitable
def tilt_angle(q: Array) -> float:
    """Angle between the platform z axis and the true down direction [rad].

    The platform z axis in n is the third column of C(q), so
    tilt = atan2(sqrt(C13² + C23²), C33) (accurate at small and large angles,
    unlike arccos C33).
    """
    q0, q1, q2, q3 = q
    c13, c23 = 2 * (q1 * q3 + q0 * q2), 2 * (q2 * q3 - q0 * q1)
    return math.atan2(math.hypot(c13, c23), q0 * q0 - q1 * q1 - q2 * q2 + q3 * q3)


@compiled.jitable
def azimuth_angle(q: Array) -> float:
    """Heading of the platform x axis from true north about down [rad], atan2(C21, C11)."""
    q0, q1, q2, q3 = q
    return math.atan2(2 * (q1 * q2 + q0 * q3), q0 * q0 + q1 * q1 - q2 * q2 - q3 * q3)


def euler_from_small_dcm(dc: Array) -> Array:
    """Small-angle vector ε = [δφ, δθ, δψ] from C_G C_Tᵀ = I + [ε×] (docs/design.md §4, case 1).

    Uses the antisymmetric part of ``dc`` (3, 3).
    """
    return cast(Array, 0.5 * np.array([dc[2, 1] - dc[1, 2], dc[0, 2] - dc[2, 0], dc[1, 0] - dc[0, 1]]))


@compiled.jitable
def wrapped_difference(d: float) -> float:
    """An angle difference d [rad] wrapped to [−π, π]: d − 2π round(d / 2π) (d itself for |d| < π).

    The longitude difference of GINS − true (docs/design.md §4), in the filters and the batch estimator.
    """
    return d - math.tau * round(d / math.tau)
