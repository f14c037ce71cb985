"""Quaternion algebra and attitude angles (components/physics/transform.py)."""
import math

import numpy as np
import pytest

from ginscal.components.physics import transform as tf


def _axis_angle(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    return np.array([math.cos(angle / 2), *(math.sin(angle / 2) * axis)])


def _rotation(axis, angle):
    """Rodrigues' formula, independent of the quaternion code."""
    k = np.asarray(axis, float) / np.linalg.norm(axis)
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * kx + (1 - math.cos(angle)) * kx @ kx


def test_dcm_matches_rodrigues_and_is_orthonormal():
    rng = np.random.default_rng(3)
    for _ in range(20):
        axis, angle = rng.normal(size=3), rng.uniform(-3, 3)
        c = tf.dcm_from_quat(_axis_angle(axis, angle))
        np.testing.assert_allclose(c, _rotation(axis, angle), atol=1e-14)
        np.testing.assert_allclose(c @ c.T, np.eye(3), atol=1e-14)


def test_product_composes_rotations():
    rng = np.random.default_rng(4)
    p = tf.normalize(rng.normal(size=4))
    q = tf.normalize(rng.normal(size=4))
    np.testing.assert_allclose(tf.dcm_from_quat(tf.quat_product(p, q)),
                               tf.dcm_from_quat(p) @ tf.dcm_from_quat(q), atol=1e-14)


def test_rate_matrix_is_the_product_with_a_pure_quaternion():
    rng = np.random.default_rng(5)
    q, w = rng.normal(size=4), rng.normal(size=3)
    np.testing.assert_allclose(tf.quat_rate_matrix(q) @ w,
                               tf.quat_product(q, np.array([0.0, *w])), atol=1e-15)


def test_quat_rate_equals_derivative_of_a_rotation():
    """q(t) = q_n(t)* ⊗ q0 ⊗ q_b(t) for constant rates: compare q̇ with a difference."""
    rng = np.random.default_rng(6)
    q0 = tf.normalize(rng.normal(size=4))
    wb, wn = rng.normal(size=3) * 1e-2, rng.normal(size=3) * 1e-2

    def q_at(t):
        qb = _axis_angle(wb, np.linalg.norm(wb) * t)
        qn = _axis_angle(wn, np.linalg.norm(wn) * t)
        return tf.quat_product(tf.quat_product(qn * [1, -1, -1, -1], q0), qb)

    d = 1e-4
    numeric = (q_at(d) - q_at(-d)) / (2 * d)
    np.testing.assert_allclose(tf.quat_rate(q0, wb, wn), numeric, atol=1e-10)


def test_tilt_and_azimuth_of_known_rotations():
    assert tf.tilt_angle(_axis_angle([1, 0, 0], 0.05)) == pytest.approx(0.05, abs=1e-15)
    assert tf.tilt_angle(_axis_angle([0, 1, 0], -0.03)) == pytest.approx(0.03, abs=1e-15)
    assert tf.azimuth_angle(_axis_angle([0, 0, 1], 0.2)) == pytest.approx(0.2, abs=1e-15)
    assert tf.tilt_angle(_axis_angle([0, 0, 1], 0.2)) == 0.0
    assert tf.tilt_angle(_axis_angle([1, 1, 0], 1e-9)) == pytest.approx(1e-9, rel=1e-12)


def test_small_angle_vector_from_dcm():
    eps = np.array([1e-4, -2e-4, 3e-4])
    skew = np.array([[0, -eps[2], eps[1]], [eps[2], 0, -eps[0]], [-eps[1], eps[0], 0]])
    np.testing.assert_allclose(tf.euler_from_small_dcm(np.eye(3) + skew), eps, atol=1e-18)
