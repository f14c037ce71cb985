"""The calibration filter model driven by the GINS and the true model in Jacobi order (docs/design.md §4, §5).

Direct path, no FMUs: at each communication point t the filters get the
GinsPlatform and TrueModel outputs at t, then every model steps t → t + h.
"""
import json
import math

import numpy as np
import pytest
from scipy.stats import chi2

from ginscal.components import MODELS, error_model as em
from ginscal.components.filters import CalibrationFilterModel, midpoint_inputs
from ginscal.components.kalman import FilterHealthError
from ginscal.components.platform_models import GinsPlatformModel, TrueModelModel
from ginscal.components.sensors import SENSOR_ERROR_NAMES, TABLE1_SIGMA, VELOCITY_QUANTUM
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
    assert variables["second_order"].start == 1 and variables["linearization"].start == 0
    assert variables["sigma_velocity"].start == pytest.approx(0.15 * 0.3048 / math.sqrt(12.0), rel=1e-15)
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
    ({"second_order": 2}, "second_order must be one of 0, 1"),
    ({"linearization": 0.5}, "linearization must be one of 0, 1"),
    ({"sigma_velocity": 0.0}, "sigma_velocity must be > 0 m/s"),
    ({"prior_gyro_bias_x": -1.0}, "prior_gyro_bias_x must be >= 0 rad/s"),
    ({"q_attitude": float("nan")}, "q_attitude must be >= 0 rad2/s"),
])
def test_invalid_parameters(parameters, message):
    with pytest.raises(ValueError, match=message):
        CalibrationFilterModel(parameters)
    with pytest.raises(KeyError, match="no parameter"):
        CalibrationFilterModel({"sigma": 1.0})


# --- behaviour -----------------------------------------------------------

def test_error_free_gins_leaves_every_estimate_zero():
    """No sensor errors, no quantization: GINS and true model are the same computation.

    z is then exactly 0 at every step, so are the innovations and every estimate.
    """
    filters = [CalibrationFilterModel({"case": c, "linearization": m}) for c in (1, 2, 3) for m in (0, 1)]
    history, measurements = drive({"velocity_quantum": 0.0, "position_quantum": 0.0}, filters, 600)
    assert not np.any(measurements)
    for outputs in history:
        for out in outputs:
            assert all(out[k] == 0.0 for k in out if k.startswith(("est_", "innovation_")) or k == "nis")
        assert outputs[-1]["sigma_accel_bias_y"] < 0.1 * TABLE1_SIGMA.accel_bias_y  # it did learn


def test_single_accelerometer_bias_is_recovered():
    """accel_bias_y = 100 µg alone, quantization off, 5000 s.

    Case 2 recovers it to far better than 5 %, and the other ten estimates stay
    near 0 (within 1 % of their prior σ) — but not within their own 3σ: σ has
    shrunk to ~1e-5 of the prior, below the model error of case 2 (the
    neglected second-order terms and the zero-order hold of F, ~1e-3 of the
    error signal). Case 3 with the midpoint linearization keeps all of them
    within 3σ.
    """
    bias = TABLE1_SIGMA.accel_bias_y
    filters = [CalibrationFilterModel({"case": 2}), CalibrationFilterModel({"case": 3, "linearization": 1})]
    history, _ = drive({"velocity_quantum": 0.0, "position_quantum": 0.0, "accel_bias_y": bias}, filters, 5000)
    case2, case3 = history[0][-1], history[1][-1]
    others = [n for n in SENSOR_ERROR_NAMES if n != "accel_bias_y"]
    for out in (case2, case3):
        assert abs(out["est_accel_bias_y"] / bias - 1.0) < 0.05
        assert all(abs(out[f"est_{n}"]) < 0.01 * getattr(TABLE1_SIGMA, n) for n in others)
    assert max(abs(case3[f"est_{n}"]) / case3[f"sigma_{n}"] for n in others) < 3.0
    assert abs(case3["est_accel_bias_y"] - bias) < 3.0 * case3["sigma_accel_bias_y"]


def test_case3_without_second_order_terms_is_case2_bit_for_bit():
    filters = [CalibrationFilterModel({"case": 2}), CalibrationFilterModel({"case": 3, "second_order": 0}),
               CalibrationFilterModel({"case": 3})]
    history, _ = drive({**drawn_errors(), "seed": 5}, filters, 300)
    for case2, case3_off, case3 in zip(*history):
        assert hex_outputs(case2) == hex_outputs(case3_off)
    assert history[2][-1]["est_accel_bias_y"] != history[0][-1]["est_accel_bias_y"]  # the terms do act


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


@pytest.mark.parametrize("parameters", [{"case": 1}, {"case": 2}, {"case": 3}, {"case": 3, "linearization": 1},
                                        {"case": 2, "q_velocity": 1e-8, "q_attitude": 1e-16}])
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


def test_process_noise_enters_the_velocity_variance():
    """From P_nav = 0 one step of white acceleration noise q gives σ_V² = q h (+ O(h²) couplings)."""
    q, h = 1e-6, 1.0
    out = CalibrationFilterModel({"case": 2, "q_velocity": q, "prior_accel_bias_x": 0.0,
                                  "prior_accel_bias_y": 0.0, "prior_accel_scale_x": 0.0,
                                  "prior_accel_scale_y": 0.0})
    out.do_step(0.0, h)
    assert out.outputs()["sigma_d_v_north"] ** 2 == pytest.approx(q * h, rel=1e-6)
    assert out.outputs()["sigma_d_latitude"] > 0.0


def test_midpoint_linearization():
    now = [0.6, 10.0, -400.0, 1.0, 0.01, 0.02, 0.0, 0.3, -0.4]
    previous = [0.6 - 1e-5, 12.0, -401.0, 1.0, 0.008, 0.021, 0.001, 0.2, -0.3, 2.0]
    lat, vn, ve, q, fx, fy = midpoint_inputs(now, previous, 1.0)  # h/2 = a quarter of the previous step
    assert (lat, vn, ve, fx, fy) == pytest.approx((0.6 + 2.5e-6, 9.5, -399.75, 0.325, -0.425), rel=1e-12)
    assert q == pytest.approx([1.0, 0.0105, 0.01975, -0.00025], rel=1e-12)
    # the first step has no previous inputs and holds t; later steps differ
    a, b = CalibrationFilterModel({"case": 2}), CalibrationFilterModel({"case": 2, "linearization": 1})
    history, _ = drive(drawn_errors(), [a, b], 3)
    assert hex_outputs(history[0][1]) == hex_outputs(history[1][1])
    assert history[0][3]["sigma_d_v_north"] != history[1][3]["sigma_d_v_north"]


def test_step_validation():
    f = CalibrationFilterModel()
    with pytest.raises(ValueError, match="communication step must be >= 0 s"):
        f.do_step(0.0, -1.0)
    with pytest.raises(ValueError, match="too long"):
        f.do_step(0.0, 1e4)
