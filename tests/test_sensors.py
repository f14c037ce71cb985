"""Sensor error model, sensor white noise and output quantization (components/physics/sensors.py)."""
import numpy as np
import pytest

from ginscal.components.physics import earth, sensors
from ginscal.components.models.platform import GinsPlatformModel
from ginscal.components.units import DEG, DEG_PER_HOUR, FOOT, STANDARD_GRAVITY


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


def _uniform_within(u, quantum, n_sigma=5.0):
    """u (n,) is U[-q/2, q/2]: inside the bounds, mean 0 and variance q²/12 within n_sigma standard errors."""
    n = len(u)
    assert np.all(np.abs(u) <= 0.5 * quantum)
    # mean: σ/√n with σ = q/√12; variance: standard error of a variance estimate of a uniform ≈ σ²·sqrt(0.8/n)
    assert abs(u.mean()) < n_sigma * quantum / np.sqrt(12 * n)
    assert abs(u.var() / (quantum ** 2 / 12) - 1) < n_sigma * np.sqrt(0.8 / n)
    # uniform, not just the right variance: a quarter of the samples in each quarter of the interval
    counts = np.histogram(u, bins=4, range=(-0.5 * quantum, 0.5 * quantum))[0]
    assert np.all(np.abs(counts / n - 0.25) < n_sigma * np.sqrt(0.25 * 0.75 / n))


def test_quantization_noise_is_uniform_over_one_quantum_and_independent_per_output():
    qv, qp = sensors.VELOCITY_QUANTUM, 1e-6
    q = sensors.OutputQuantizer((qv, qv, qp, qp), sensors.noise_generator(11))
    u = np.array([q.sample() for _ in range(20000)])
    assert u.shape == (20000, 4)
    assert np.all(np.abs(u[:, :2]) <= 0.075 * FOOT)
    for i, quantum in enumerate((qv, qv, qp, qp)):
        _uniform_within(u[:, i], quantum)
    # independent outputs: latitude and longitude noise uncorrelated with each other and with the velocity noise
    corr = np.corrcoef(u.T)
    assert np.all(np.abs(corr[np.triu_indices(4, 1)]) < 5 / np.sqrt(len(u)))
    # and with the next sample's (independent per sample)
    assert np.all(np.abs([np.corrcoef(u[:-1, i], u[1:, i])[0, 1] for i in range(4)]) < 5 / np.sqrt(len(u)))


def test_default_position_quantum_is_a_32_bit_binary_angle():
    assert sensors.POSITION_QUANTUM == 2 * np.pi / 2**32
    assert GinsPlatformModel.default_parameters()["position_quantum"] == 2 * np.pi / 2**32
    # ≈ 9 mm north-south on the WGS-84 ellipsoid at the paper's site
    north = sensors.POSITION_QUANTUM * earth.meridian_radius(36.4 * DEG)
    assert 9e-3 < north < 9.5e-3


def test_a_zero_quantum_draws_nothing_and_keeps_the_velocity_sequence():
    qv = sensors.VELOCITY_QUANTUM
    old = sensors.noise_generator(5)  # the former velocity quantizer: one uniform(-q/2, q/2, 2) per sample
    q = sensors.OutputQuantizer((qv, qv, 0.0, 0.0), sensors.noise_generator(5))
    for _ in range(1000):
        u = q.sample()
        assert np.array_equal(u[:2], old.uniform(-0.5 * qv, 0.5 * qv, 2))
        assert np.all(u[2:] == 0.0)
    rng = sensors.noise_generator(5)
    before = rng.bit_generator.state
    assert np.all(sensors.OutputQuantizer((0.0, 0.0), rng).sample() == 0.0)
    assert rng.bit_generator.state == before


def test_quantization_is_seeded():
    a = sensors.OutputQuantizer((0.1, 0.1, 1e-9), sensors.noise_generator(5))
    b = sensors.OutputQuantizer((0.1, 0.1, 1e-9), sensors.noise_generator(5))
    assert all(np.array_equal(a.sample(), b.sample()) for _ in range(3))
    c = sensors.OutputQuantizer((0.1, 0.1, 1e-9), sensors.noise_generator(6))
    assert not np.array_equal(c.sample(), b.sample())


def test_white_noise_is_a_held_rate_added_to_the_biases():
    e = sensors.SensorErrors(gyro_bias_x=1.0, gyro_bias_y=2.0, gyro_bias_z=3.0, mass_unbalance_ix=7.0,
                             accel_bias_x=0.5, accel_bias_y=-0.5, accel_scale_x=0.1)
    h, ng, na = 0.25, 1e-3, 2e-2
    n, nu = np.array([0.3, -1.2, 2.0]), np.array([-0.7, 0.9])
    noisy = sensors.with_white_noise(e, n, nu, ng, na, h)
    # the increments over the step, rate × h, are N √h n: σ = N √h for standard normal n
    assert (np.array([noisy.gyro_bias_x, noisy.gyro_bias_y, noisy.gyro_bias_z]) - [1.0, 2.0, 3.0]) * h \
        == pytest.approx(ng * np.sqrt(h) * n, rel=1e-14)
    assert (np.array([noisy.accel_bias_x, noisy.accel_bias_y]) - [0.5, -0.5]) * h \
        == pytest.approx(na * np.sqrt(h) * nu, rel=1e-14)
    # everything else untouched
    same = ("mass_unbalance_ix", "mass_unbalance_sx", "mass_unbalance_iy", "mass_unbalance_sy",
            "accel_scale_x", "accel_scale_y")
    assert all(getattr(noisy, k) == getattr(e, k) for k in same)
    assert sensors.with_white_noise(e, n, nu, 0.0, 0.0, h) == e


def test_quantizer_draws_are_numpys_uniform_draw_for_draw():
    """The quantizer's −q/2 + q r is ``Generator.uniform(−q/2, q/2)`` bit for bit (the draws of earlier runs)."""
    from ginscal.components.physics.sensors import OutputQuantizer

    quanta = np.array([0.15 * 0.3048, 0.0, 2 * np.pi / 2**32, 0.01])
    quantizer = OutputQuantizer(quanta, np.random.Generator(np.random.PCG64(11)))
    rng = np.random.Generator(np.random.PCG64(11))
    active = quanta > 0
    for _ in range(2000):
        expected = np.zeros(4)
        expected[active] = rng.uniform(-0.5 * quanta[active], 0.5 * quanta[active])
        np.testing.assert_array_equal(quantizer.sample(), expected)


def test_noise_parameters_are_the_noise_record():
    """Each noise parameter of the GINS is a field of the NoiseModel record the estimators take, and the reverse."""
    from ginscal.components.physics.parameters import NOISE_NAMES
    from ginscal.components.physics.sensors import NoiseModel
    assert sorted(NOISE_NAMES) == sorted(NoiseModel._fields)
