"""The INS run against the textbook closed forms of docs/design.md §8."""
import math

import numpy as np
import pytest

from ginscal.components.physics import earth, ins, transform
from ginscal.components.models.platform import GinsPlatformModel, TrueModelModel
from ginscal.components.physics.sensors import SENSOR_ERROR_NAMES, SensorErrors
from ginscal.components.units import DEG, DEG_PER_HOUR, FOOT, STANDARD_GRAVITY

SITE = ins.Site.at(36.4 * DEG, 127.4 * DEG, 0.0)
RADIUS = math.sqrt(earth.meridian_radius(SITE.latitude) * earth.prime_vertical_radius(SITE.latitude))
OMEGA_S = math.sqrt(SITE.gravity / RADIUS)
STEPS = 5000


def _run(model, steps=STEPS, h=1.0):
    """Outputs of a model at t = 0, h, …, steps·h as a dict of arrays."""
    rows = [model.outputs()]
    for k in range(steps):
        model.do_step(k * h, h)
        rows.append(model.outputs())
    return {key: np.array([r[key] for r in rows]) for key in rows[0]}


@pytest.fixture(scope="module")
def paper_truth():
    return _run(TrueModelModel())


@pytest.fixture(scope="module")
def resting_truth():
    return _run(TrueModelModel({"v0_east": 0.0}))


def _zero_crossings(t, y):
    i = np.nonzero(np.sign(y[:-1]) * np.sign(y[1:]) < 0)[0]
    return t[i] - y[i] * (t[i + 1] - t[i]) / (y[i + 1] - y[i])


def test_tilt_amplitude_of_the_injected_velocity_error(paper_truth):
    expected = 1500 * FOOT / math.sqrt(SITE.gravity * RADIUS)   # ≈ 3.31 deg
    assert math.degrees(expected) == pytest.approx(3.31, abs=0.01)
    assert paper_truth["tilt"].max() == pytest.approx(expected, rel=5e-3)


def test_schuler_period(paper_truth):
    t = np.arange(STEPS + 1.0)
    crossings = _zero_crossings(t, paper_truth["v_east"])   # at T/4 and 3T/4
    assert len(crossings) == 2
    period = 2.0 * (crossings[1] - crossings[0])
    assert period == pytest.approx(2 * math.pi * math.sqrt(RADIUS / SITE.gravity), rel=5e-3)
    assert period / 60 == pytest.approx(84.4, rel=5e-3)


def test_quaternion_stays_unit_and_specific_force_is_g(paper_truth):
    q = np.stack([paper_truth[f"q{i}"] for i in range(4)], axis=1)
    assert np.abs(np.linalg.norm(q, axis=1) - 1.0).max() < 1e-12
    f = np.stack([paper_truth[k] for k in ("f_x", "f_y", "f_z")], axis=1)
    np.testing.assert_allclose(np.linalg.norm(f, axis=1), SITE.gravity, rtol=1e-13)


def test_resting_true_model_stays_at_rest(resting_truth):
    assert np.abs(resting_truth["v_east"]).max() < 1e-9
    assert np.abs(resting_truth["tilt"]).max() < 1e-12


@pytest.mark.parametrize("name", ["accel_bias_x", "accel_bias_y"])
def test_accelerometer_bias_velocity_error_amplitude(name, resting_truth):
    bias = 100e-6 * STANDARD_GRAVITY
    gins = _run(GinsPlatformModel({"v0_east": 0.0, "velocity_quantum": 0.0, name: bias}))
    dv = np.hypot(gins["v_north"] - resting_truth["v_north"], gins["v_east"] - resting_truth["v_east"])
    assert bias / OMEGA_S == pytest.approx(0.79, abs=0.005)
    assert dv.max() == pytest.approx(bias / OMEGA_S, rel=1e-2)


def test_accelerometer_bias_tilt(resting_truth):
    """Tilt (B/g)(1 − cos ω_s t) over the first quarter period, before Coriolis matters."""
    bias = 100e-6 * STANDARD_GRAVITY
    gins = _run(GinsPlatformModel({"v0_east": 0.0, "velocity_quantum": 0.0, "accel_bias_y": bias}),
                steps=1200)
    t = np.arange(1201.0)
    expected = bias / SITE.gravity * (1 - np.cos(OMEGA_S * t))
    assert np.abs(gins["tilt"] - expected).max() < 0.02 * expected.max()


def test_north_gyro_bias_east_velocity_error(resting_truth):
    eps = 0.01 * DEG_PER_HOUR
    gins = _run(GinsPlatformModel({"v0_east": 0.0, "velocity_quantum": 0.0, "gyro_bias_x": eps}))
    t = np.arange(STEPS + 1.0)
    expected = -RADIUS * eps * (1 - np.cos(OMEGA_S * t))
    error = gins["v_east"] - resting_truth["v_east"]
    assert np.abs(error - expected).max() < 0.02 * np.abs(expected).max()


def test_rk4_is_converged_at_one_second():
    """Halving the step changes the 5000 s state by far less than the 0.15 ft/s quantum."""
    errors = SensorErrors(**{n: 1e-6 for n in SENSOR_ERROR_NAMES})
    x0 = ins.initial_state(SITE, 0.0, -1500 * FOOT)
    coarse = ins.integrate(x0, 1.0, STEPS, SITE, errors)
    fine = ins.integrate(x0, 1.0, STEPS, SITE, errors, substeps=2)
    assert np.abs(coarse[-1, 2:4] - fine[-1, 2:4]).max() < 1e-3 * 0.15 * FOOT
    assert np.abs(coarse[-1, :2] - fine[-1, :2]).max() * RADIUS < 1e-3


def test_gins_model_substeps_long_communication_steps():
    a = GinsPlatformModel({"velocity_quantum": 0.0, "position_quantum": 0.0, "max_step": 1.0})
    b = GinsPlatformModel({"velocity_quantum": 0.0, "position_quantum": 0.0, "max_step": 1.0})
    for k in range(10):
        a.do_step(k * 1.0, 1.0)
    b.do_step(0.0, 10.0)
    assert a.outputs() == b.outputs()


def test_model_state_round_trip():
    m = GinsPlatformModel({"gyro_bias_z": 1e-6, "seed": 3})
    for k in range(50):
        m.do_step(float(k), 1.0)
    state = m.get_state()
    ahead = [m.do_step(50.0 + k, 1.0) or m.outputs() for k in range(20)]
    m.set_state(state)
    again = [m.do_step(50.0 + k, 1.0) or m.outputs() for k in range(20)]
    assert ahead == again


def test_invalid_parameters_are_refused():
    with pytest.raises(KeyError, match="no parameter 'v0_up'"):
        TrueModelModel({"v0_up": 1.0})
    with pytest.raises(ValueError, match="velocity_quantum"):
        GinsPlatformModel({"velocity_quantum": -1.0})
    with pytest.raises(ValueError, match="max_step"):
        TrueModelModel({"max_step": 0.0})


def _tilts_about_north_and_east(out):
    """Rotation of the platform z axis about true north and about true east [rad], from q, each (n,)."""
    q = np.stack([out[f"q{i}"] for i in range(4)], axis=1)
    c = np.array([transform.dcm_from_quat(qi) for qi in q])   # third column: platform z in n
    return np.arctan2(-c[:, 1, 2], c[:, 2, 2]), np.arctan2(c[:, 0, 2], c[:, 2, 2])


def test_a_north_injection_after_the_east_one_adds_a_schuler_tilt_about_east(paper_truth):
    """East −1500 ft/s at t = 0, then north +Δ at T: the east-axis tilt gains −Δ/√(gR) sin ω_s(t − T).

    The north velocity error torques the platform about east (ω_cmd,y = −V_N/R_M), docs/design.md §8;
    it adds to the east injection's response (subtracted here: the same run without the
    second injection). Until T the two runs are the same bit for bit.
    """
    big_t, delta = 2500, 500 * FOOT
    both = _run(TrueModelModel({"injection1_time": float(big_t), "injection1_v_north": delta}))
    for key in paper_truth:
        assert np.array_equal(both[key][:big_t], paper_truth[key][:big_t]), key
    assert both["v_north"][big_t] == paper_truth["v_north"][big_t] + delta
    t = np.arange(STEPS + 1.0)
    about_east = _tilts_about_north_and_east(both)[1] - _tilts_about_north_and_east(paper_truth)[1]
    amplitude = delta / math.sqrt(SITE.gravity * RADIUS)
    expected = np.where(t >= big_t, -amplitude * np.sin(OMEGA_S * (t - big_t)), 0.0)
    # the peak, a quarter period after T (Foucault turns the plane by Ω sin L · T_s/4 ≈ 0.05 rad by then)
    assert -about_east.min() == pytest.approx(amplitude, rel=5e-3)
    assert np.abs(about_east - expected).max() < 0.02 * amplitude
