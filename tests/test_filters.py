"""The calibration filter model driven by the GINS and the true model in Jacobi order (docs/design.md §4, §5).

Direct path, no FMUs: at each communication point t the filters get the
GinsPlatform and TrueModel outputs at t, then every model steps t → t + h.
"""
import json
import math

import numpy as np
import pytest
from scipy.stats import chi2

from ginscal.components import MODELS
from ginscal.components.physics import error_model as em
from ginscal.components.models.calibration_filter import CalibrationFilterModel
from ginscal.components.physics.sensors import POSITION_QUANTUM
from ginscal.components.estimation.kalman import FilterHealthError
from ginscal.components.models.platform import GinsPlatformModel, TrueModelModel
from ginscal.components.physics.sensors import SENSOR_ERROR_NAMES, TABLE1_SIGMA, VELOCITY_QUANTUM
from ginscal.components.units import DISPLAY_UNITS, SI_UNITS

MEASURED = ("latitude", "longitude", "v_north", "v_east")
REFERENCE = MEASURED + ("q0", "q1", "q2", "q3", "f_x", "f_y", "f_z")
NAV_ALL = em.NAV_NAMES_EULER + em.NAV_NAMES_QUATERNION[4:]


def drive(gins_parameters, filters, steps, h=1.0):
    """Run the filters on a GINS/true-model pair in Jacobi order.

    Returns
    -------
    history : per filter, its outputs at construction and after each step.
    measurements : z(t_k) = GINS − true at each communication point.
    """
    gins, truth = GinsPlatformModel(gins_parameters), TrueModelModel()
    history = [[f.outputs()] for f in filters]
    measurements = []
    for k in range(steps):
        t = k * h
        g, r = gins.outputs(), truth.outputs()
        inputs = {**{f"gins_{n}": g[n] for n in MEASURED}, **{f"ref_{n}": r[n] for n in REFERENCE}}
        measurements.append([g[n] - r[n] for n in MEASURED])
        for f, outputs in zip(filters, history):
            f.set_inputs(inputs)
            f.do_step(t, h)
            outputs.append(f.outputs())
        gins.do_step(t, h)
        truth.do_step(t, h)
    return history, measurements


def drawn_errors(seed=1, scale=1.0):
    rng = np.random.default_rng(seed)
    return {n: float(scale * rng.normal() * getattr(TABLE1_SIGMA, n)) for n in SENSOR_ERROR_NAMES}


def hex_outputs(outputs):
    return {k: float(v).hex() for k, v in outputs.items()}


# --- declarations -------------------------------------------------------

def test_declared_variables():
    variables = {v.name: v for v in CalibrationFilterModel.variables}
    assert MODELS["CalibrationFilter"] is CalibrationFilterModel
    assert len(variables) == len(CalibrationFilterModel.variables)
    for n in SENSOR_ERROR_NAMES:
        assert variables[f"prior_{n}"].start == getattr(TABLE1_SIGMA, n)
        assert {variables[f"est_{n}"].causality, variables[f"sigma_{n}"].causality} == {"output"}
    for n in NAV_ALL:
        assert variables[f"est_{n}"].causality == variables[f"sigma_{n}"].causality == "output"
    for n in MEASURED:
        assert variables[f"gins_{n}"].causality == "input" and variables[f"innovation_{n}"].causality == "output"
    for n in REFERENCE:
        assert variables[f"ref_{n}"].causality == "input"
    assert variables["ref_q0"].start == 1.0 and variables["nis"].causality == "output"
    assert variables["case"].type == "Integer" and variables["case"].start == 3
    assert variables["velocity_quantum"].start == VELOCITY_QUANTUM
    assert variables["position_quantum"].start == 2.0 * math.pi / 2 ** 32 == POSITION_QUANTUM
    assert variables["gyro_random_walk"].start == variables["accel_random_walk"].start == 0.0
    for name in ("gyro_random_walk", "accel_random_walk"):
        assert variables[name].min == 0.0, name
    for name in ("velocity_quantum", "position_quantum"):  # R must be positive definite
        assert variables[name].min == math.ulp(0.0), name
    assert not {"sigma_velocity", "sigma_position", "q_velocity", "q_attitude", "second_order",
                "linearization"} & set(variables)
    # one scenario value sets GINS and filter: the same names declare the same unit and default
    gins = {v.name: v for v in GinsPlatformModel.variables if v.causality == "parameter"}
    shared = [n for n in ("velocity_quantum", "position_quantum", "gyro_random_walk", "accel_random_walk",
                          "max_step") if n in gins]
    assert "velocity_quantum" in shared and "max_step" in shared
    for n in shared:
        assert (variables[n].unit, variables[n].start) == (gins[n].unit, gins[n].start), n
    for v in variables.values():
        assert v.unit in SI_UNITS and v.description
        assert v.display_unit is None or DISPLAY_UNITS[v.display_unit].si == v.unit, v.name


def test_initial_outputs_are_the_prior():
    for case in (1, 2, 3):
        out = CalibrationFilterModel({"case": case, "prior_accel_bias_y": 2e-3}).outputs()
        for n in SENSOR_ERROR_NAMES:
            assert out[f"est_{n}"] == 0.0
            expected = 2e-3 if n == "accel_bias_y" else getattr(TABLE1_SIGMA, n)
            assert out[f"sigma_{n}"] == pytest.approx(expected, rel=1e-15)
        assert all(out[f"{k}_{n}"] == 0.0 for k in ("est", "sigma") for n in NAV_ALL)
        assert out["nis"] == 0.0 and out["innovation_v_east"] == 0.0


@pytest.mark.parametrize("parameters, message", [
    ({"case": 4}, "case must be one of 1, 2, 3"),
    ({"case": 2.5}, "case must be one of 1, 2, 3"),
    ({"velocity_quantum": -1e-9}, "velocity_quantum must be > 0 m/s"),
    ({"prior_gyro_bias_x": -1.0}, "prior_gyro_bias_x must be >= 0 rad/s"),
    ({"accel_random_walk": float("nan")}, "accel_random_walk must be >= 0"),
    ({"max_step": 0.0}, "max_step must be > 0 s"),
    ({"velocity_quantum": 0.0}, "velocity_quantum must be > 0 m/s, got 0.0"),
    ({"position_quantum": 0.0}, "position_quantum must be > 0 rad, got 0.0"),
])
def test_invalid_parameters(parameters, message):
    with pytest.raises(ValueError, match=message):
        CalibrationFilterModel(parameters)
    with pytest.raises(KeyError, match="no parameter"):
        CalibrationFilterModel({"sigma_position": 1.0})


def test_the_constructor_refuses_exactly_what_the_declaration_excludes():
    """Every declared bound is accepted and the nearest value beyond it refused (one check reads both)."""
    checked = 0
    for v in CalibrationFilterModel.of_causality("parameter"):
        for bound, outside in ((v.min, -1), (v.max, +1)):
            if bound is None:
                continue
            CalibrationFilterModel({v.name: bound})
            beyond = bound + outside if v.type == "Integer" else bound + outside * (abs(bound) * 1e-12 + 1e-300)
            with pytest.raises(ValueError, match=rf"^{v.name} must be"):
                CalibrationFilterModel({v.name: beyond})
            checked += 1
    assert checked >= 4 + 11 + 4


@pytest.mark.parametrize("case", [1, 2, 3])
def test_measurement_noise_is_the_quantization_variance(case):
    """R = diag(q_p², q_p², q_v², q_v²)/12: at t = 0 (navigation P = 0) S = R, so NIS = Σ 12 z²/q²."""
    qv, qp = 0.3 * 0.3048, 3e-9
    z = np.array([2e-9, -1e-9, 0.02, -0.05])
    f = CalibrationFilterModel({"case": case, "velocity_quantum": qv, "position_quantum": qp})
    truth = TrueModelModel().outputs()
    f.set_inputs({**{f"ref_{n}": truth[n] for n in REFERENCE},
                  **{f"gins_{n}": truth[n] + dz for n, dz in zip(MEASURED, z)}})
    f.do_step(0.0, 1.0)
    expected = 12.0 * float(np.sum(z ** 2 / np.array([qp, qp, qv, qv]) ** 2))
    assert f.outputs()["nis"] == pytest.approx(expected, rel=1e-6)


# --- behaviour -----------------------------------------------------------

def test_error_free_gins_leaves_every_estimate_zero():
    """No sensor errors, no quantization: GINS and true model are the same computation.

    z is then exactly 0 at every step. Cases 1 and 2 are linear in it, and
    case 3's prediction Ψ(x_T + 0, 0) − Ψ(x_T, 0) takes both steps through
    the INS's own derivative, so every innovation and estimate is exactly 0.
    """
    filters = [CalibrationFilterModel({"case": c}) for c in (1, 2, 3)]
    history, measurements = drive({"velocity_quantum": 0.0, "position_quantum": 0.0}, filters, 600)
    assert not np.any(measurements)
    for case, outputs in zip((1, 2, 3), history):
        for out in outputs:
            assert all(out[k] == 0.0 for k in out if k.startswith(("est_", "innovation_")) or k == "nis")
        assert outputs[-1]["sigma_accel_bias_y"] < 0.1 * TABLE1_SIGMA.accel_bias_y  # it did learn


def test_single_accelerometer_bias_is_recovered():
    """accel_bias_y = 100 µg alone, velocity quantization, 5000 s.

    Cases 2 and 3 recover it to far better than 5 %, and the other ten
    estimates stay near 0 (within 1 % of their prior σ).
    """
    bias = TABLE1_SIGMA.accel_bias_y
    filters = [CalibrationFilterModel({"case": 2}), CalibrationFilterModel({"case": 3})]
    history, _ = drive({"accel_bias_y": bias, "seed": 7}, filters, 5000)
    others = [n for n in SENSOR_ERROR_NAMES if n != "accel_bias_y"]
    for out in (history[0][-1], history[1][-1]):
        assert abs(out["est_accel_bias_y"] / bias - 1.0) < 0.05
        assert all(abs(out[f"est_{n}"]) < 0.01 * getattr(TABLE1_SIGMA, n) for n in others)


def test_case3_prediction_from_an_exact_start_is_the_gins_minus_true_difference():
    """True sensor errors, δx̂ = GINS − true exactly, no quantization: the case-3 prediction is
    GINS − true after the step, to the resolution of the states (docs/design.md §4).

    The update sees a zero innovation, so it leaves x̂ as it is; the state is
    reset to the exact values before every step.
    """
    errors = drawn_errors(8)
    gins_parameters = {**errors, "velocity_quantum": 0.0}
    if "position_quantum" in GinsPlatformModel.default_parameters():
        gins_parameters["position_quantum"] = 0.0
    gins, truth = GinsPlatformModel(gins_parameters), TrueModelModel()
    theta = np.array([errors[n] for n in SENSOR_ERROR_NAMES])
    for max_step in (1.0, 0.4):
        f = CalibrationFilterModel({"case": 3, "max_step": max_step})
        gins.max_step = truth.max_step = max_step
        worst = 0.0
        for k in range(400):
            g, r = gins.outputs(), truth.outputs()
            f.set_inputs({**{f"gins_{n}": g[n] for n in MEASURED}, **{f"ref_{n}": r[n] for n in REFERENCE}})
            f.x[:8] = gins.x - truth.x
            f.x[8:] = theta
            f.do_step(float(k), 1.0)
            gins.do_step(float(k), 1.0)
            truth.do_step(float(k), 1.0)
            resolution = 4.0 * np.finfo(float).eps * np.abs(np.concatenate([truth.x[:4], [1.0] * 4]))
            miss = np.abs(f.x[:8] - (gins.x - truth.x)) / resolution
            worst = max(worst, float(miss.max()))
        assert worst <= 1.0, worst
        assert np.abs(gins.x - truth.x)[2:4].max() > 1e-3  # not vacuous: the errors are there


@pytest.mark.parametrize("case", [1, 2, 3])
def test_sigma_outputs_are_sqrt_diag_and_never_grow_for_the_sensor_errors(case):
    """σ = sqrt(diag P); sensor σ are non-increasing (constants, no Q; 1e-13 allows one step's round-off)."""
    f = CalibrationFilterModel({"case": case})
    history, _ = drive({**drawn_errors(), "seed": 2}, [f], 400)
    out = history[0][-1]
    sigma = np.sqrt(np.diag(f.P))
    for name, s in zip(em.state_names(case), sigma):
        assert out[f"sigma_{name}"] == s
    for n in SENSOR_ERROR_NAMES:
        series = np.array([o[f"sigma_{n}"] for o in history[0]])
        assert np.all(series[1:] <= series[:-1] * (1.0 + 1e-13)), n
        assert series[-1] < series[0]


def test_innovation_is_the_measurement_minus_the_previous_prediction():
    """Jacobi timing: the outputs after do_step(t) predict t + h, the next update uses z(t + h)."""
    for case, states in ((1, em.NAV_NAMES_EULER[:4]), (3, em.NAV_NAMES_QUATERNION[:4])):
        history, measurements = drive(drawn_errors(), [CalibrationFilterModel({"case": case})], 200)
        outputs = history[0]
        for k in range(1, 200):
            predicted = [outputs[k][f"est_{s}"] for s in states]
            innovation = [outputs[k + 1][f"innovation_{m}"] for m in MEASURED]
            assert innovation == [z - p for z, p in zip(measurements[k], predicted)]
        assert any(abs(outputs[-1][f"innovation_{m}"]) > 0.0 for m in MEASURED)


@pytest.mark.parametrize("parameters", [{"case": 1}, {"case": 2}, {"case": 3},
                                        {"case": 2, "accel_random_walk": 1e-4, "gyro_random_walk": 1e-8},
                                        {"case": 3, "accel_random_walk": 1e-4, "gyro_random_walk": 1e-8}])
def test_restored_state_continues_bit_identically(parameters):
    errors = {**drawn_errors(3), "seed": 4}
    first = CalibrationFilterModel(parameters)
    drive(errors, [first], 150)
    snapshot = json.loads(json.dumps(first.get_state()))
    second = CalibrationFilterModel(parameters)
    second.set_state(snapshot)
    for a, b in zip(first.outputs().items(), second.outputs().items()):
        assert float(a[1]).hex() == float(b[1]).hex()
    # continue both on the same inputs
    gins, truth = GinsPlatformModel(errors), TrueModelModel()
    for k in range(60):
        gins.do_step(k, 1.0)
        truth.do_step(k, 1.0)
    for k in range(60, 120):
        g, r = gins.outputs(), truth.outputs()
        inputs = {**{f"gins_{n}": g[n] for n in MEASURED}, **{f"ref_{n}": r[n] for n in REFERENCE}}
        for f in (first, second):
            f.set_inputs(inputs)
            f.do_step(float(k), 1.0)
        assert hex_outputs(first.outputs()) == hex_outputs(second.outputs())
        gins.do_step(k, 1.0)
        truth.do_step(k, 1.0)


def test_health_errors_name_the_case_the_time_and_the_quantity():
    f = CalibrationFilterModel({"case": 2})
    drive({}, [f], 20)
    f.set_inputs({"gins_v_east": float("nan")})
    with pytest.raises(FilterHealthError, match=r"CalibrationFilter case 2 at t = 20 s: measurement .* not finite"):
        f.do_step(20.0, 1.0)
    g = CalibrationFilterModel({"case": 1})
    drive({}, [g], 5)
    state = g.get_state()
    state["P"][16][16] = -1e-12  # accel_scale_x
    g.set_state(state)
    with pytest.raises(FilterHealthError, match=r"case 1 at t = 5 s: covariance P has a negative variance "
                                                r".* of accel_scale_x"):
        g.do_step(5.0, 1.0)
    assert issubclass(FilterHealthError, ValueError)


@pytest.mark.parametrize("case", [1, 3])
def test_absurd_sensor_errors_are_reported_not_silent(case):
    """1000 × the prior σ: the linear model is far off. The filter must either raise a
    FilterHealthError or stay finite and show it in the NIS (χ²(4): 99.9 % at 18.5)."""
    f = CalibrationFilterModel({"case": case})
    try:
        history, _ = drive({**drawn_errors(2, scale=1000.0), "seed": 1}, [f], 2000)
    except FilterHealthError as e:
        assert f"case {case} at t = " in str(e)
        return
    outputs = history[0]
    assert all(math.isfinite(v) for out in outputs for v in out.values())
    assert np.mean([out["nis"] for out in outputs[1:]]) > 1e3 * chi2.ppf(0.999, 4)


@pytest.mark.parametrize("case", [1, 2, 3])
def test_process_noise_enters_the_velocity_variance(case):
    """From P_nav = 0 one step of accelerometer white noise N_a gives σ_V² = N_a² h (+ O(h²) couplings)."""
    na, h = 1e-3, 1.0
    out = CalibrationFilterModel({"case": case, "accel_random_walk": na, "prior_accel_bias_x": 0.0,
                                  "prior_accel_bias_y": 0.0, "prior_accel_scale_x": 0.0,
                                  "prior_accel_scale_y": 0.0})
    out.do_step(0.0, h)
    assert out.outputs()["sigma_d_v_north"] ** 2 == pytest.approx(na ** 2 * h, rel=1e-5)
    assert out.outputs()["sigma_d_latitude"] > 0.0


def test_step_validation():
    for case in (1, 2):
        f = CalibrationFilterModel({"case": case})
        with pytest.raises(ValueError, match="communication step must be >= 0 s"):
            f.do_step(0.0, -1.0)
        with pytest.raises(ValueError, match="too long"):
            f.do_step(0.0, 1e4)
    f = CalibrationFilterModel({"case": 3})  # sub-stepped to max_step: any step
    with pytest.raises(ValueError, match="communication step must be >= 0 s"):
        f.do_step(0.0, -1.0)
    f.do_step(0.0, 30.0)


@pytest.mark.parametrize("case", [1, 3])
def test_sigma_and_correlation_outputs_give_the_sensor_covariance(case):
    """σ_a, σ_b and corr_a__b rebuild the filter's 11 × 11 sensor-error covariance (for the full NEES)."""
    from ginscal.components.physics.sensors import CORRELATION_NAMES, CORRELATION_PAIRS

    f = CalibrationFilterModel({"case": case})
    history, _ = drive({"accel_bias_y": TABLE1_SIGMA.accel_bias_y, "seed": 3}, [f], 300)
    out = history[0][-1]
    sigma = np.array([out[f"sigma_{n}"] for n in SENSOR_ERROR_NAMES])
    corr = np.eye(len(SENSOR_ERROR_NAMES))
    for name, (i, j) in zip(CORRELATION_NAMES, CORRELATION_PAIRS):
        corr[i, j] = corr[j, i] = out[name]
    n = f.n_nav
    np.testing.assert_allclose(sigma[:, None] * corr * sigma[None, :], f.P[n:, n:], rtol=1e-12, atol=0.0)
    assert any(abs(out[name]) > 0.5 for name in CORRELATION_NAMES)  # the test learned correlated errors
