"""Sensor error model and velocity quantization (components/sensors.py)."""
import numpy as np
import pytest

from ginscal.components import sensors
from ginscal.components.units import DEG_PER_HOUR, FOOT, STANDARD_GRAVITY


def test_table1_in_si():
    s = sensors.TABLE1_SIGMA
    assert s.gyro_bias_z == pytest.approx(0.1 * np.pi / 180 / 3600, rel=1e-15)
    assert s.accel_bias_x == pytest.approx(9.80665e-4, rel=1e-15)
    assert s.mass_unbalance_sy == pytest.approx(0.2 * DEG_PER_HOUR / STANDARD_GRAVITY, rel=1e-15)
    assert s.accel_scale_y == 3e-4
    assert sensors.SensorErrors.from_array(s.as_array()) == s
    assert len(sensors.SENSOR_ERROR_NAMES) == 11


def test_gyro_drift_and_accelerometer_terms():
    e = sensors.SensorErrors(gyro_bias_x=1.0, gyro_bias_y=2.0, gyro_bias_z=3.0,
                             mass_unbalance_ix=10.0, mass_unbalance_sx=20.0,
                             mass_unbalance_iy=30.0, mass_unbalance_sy=40.0,
                             accel_bias_x=0.5, accel_bias_y=-0.5,
                             accel_scale_x=0.1, accel_scale_y=0.2)
    fx, fy = 0.3, -0.7
    assert sensors.gyro_drift(e, fx, fy) == pytest.approx(
        (1 + 10 * fx + 20 * fy, 2 + 30 * fy + 40 * fx, 3.0), rel=1e-15)
    assert sensors.accelerometer_output(e, fx, fy) == pytest.approx(
        (fx + 0.5 + 0.1 * fx, fy - 0.5 + 0.2 * fy), rel=1e-15)


def test_quantization_noise_is_uniform_over_one_quantum():
    q = sensors.VelocityQuantizer(sensors.VELOCITY_QUANTUM, seed=11)
    u = np.array([q.sample() for _ in range(20000)])
    half = 0.075 * FOOT
    assert np.all(np.abs(u) <= half)
    # uniform: σ = quantum/√12; standard error of a variance estimate ≈ σ²·sqrt(0.8/n)
    var = u.var(axis=0)
    expected = sensors.VELOCITY_QUANTUM ** 2 / 12
    assert np.all(np.abs(var / expected - 1) < 5 * np.sqrt(0.8 / len(u)))
    assert abs(np.corrcoef(u[:, 0], u[:, 1])[0, 1]) < 5 / np.sqrt(len(u))


def test_quantization_is_seeded_and_restorable():
    a, b = sensors.VelocityQuantizer(0.1, 5), sensors.VelocityQuantizer(0.1, 5)
    assert [a.sample() for _ in range(3)] == [b.sample() for _ in range(3)]
    state = a.get_state()
    first = [a.sample() for _ in range(3)]
    a.set_state(state)
    assert [a.sample() for _ in range(3)] == first
    assert sensors.VelocityQuantizer(0.0, 5).sample() == (0.0, 0.0)
    assert sensors.VelocityQuantizer(0.1, 6).sample() != b.sample()
