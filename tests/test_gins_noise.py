"""The GINS's bias instability (Gauss–Markov) and quantization modes (components/models/platform.py,
components/physics/sensors.py; docs/design.md §3)."""
import math

import numpy as np
import pytest

from ginscal.components.models.platform import GinsPlatformModel
from ginscal.components.physics import ins, sensors
from ginscal.components.physics.sensors import (POSITION_QUANTUM, QUANTIZATION_DITHER, QUANTIZATION_FLOOR,
                                                QUANTIZATION_MODES, QUANTIZATION_ROUND, VELOCITY_QUANTUM,
                                                SensorErrors)
from ginscal.components.units import si_value

EPS = np.finfo(float).eps
GYRO_SIGMA = si_value("0.003", "deg/h")
ACCEL_SIGMA = si_value("10", "µg")
ERRORS = {"gyro_bias_x": 2e-8, "gyro_bias_y": -3e-8, "gyro_bias_z": 1e-7, "mass_unbalance_ix": 5e-8,
          "mass_unbalance_sy": -4e-8, "accel_bias_x": 3e-4, "accel_bias_y": -2e-4, "accel_scale_x": 1e-4,
          "accel_scale_y": -2e-4}
"""Some random-constant sensor errors (SI), of Table 1's size."""


def _stepped(model, steps, h=1.0, t0=0.0):
    """Outputs (steps + 1, 13) and states (steps + 1, 8) of ``model`` stepped by do_step/output_array."""
    outputs, states = [model.output_array().copy()], [model.x.copy()]
    for k in range(steps):
        model.do_step(t0 + k * h, h)
        outputs.append(model.output_array().copy())
        states.append(model.x.copy())
    return np.array(outputs), np.array(states)


def _reference(parameters, steps, h=1.0, gm_gyro=(0.0, 1.0), gm_accel=(0.0, 1.0)):
    """The GINS's record rebuilt from the documented draw order (the class docstring) with the INS kernels
    and an independent generator PCG64(seed): the sensor errors of each sub-step given explicitly.

    ``gm_gyro``, ``gm_accel``: (σ, τ) of the Gauss–Markov biases (σ = 0: none, nothing drawn).
    Returns the outputs (steps + 1, 13) and the bias b (steps + 1, 5) at the communication points.
    """
    p = GinsPlatformModel.with_defaults(parameters)
    rng = np.random.Generator(np.random.PCG64(int(p["seed"])))
    site = ins.Site.at(p["latitude0"], p["longitude0"], p["height0"]).as_array()
    base = SensorErrors(**{n: float(p[n]) for n in sensors.SENSOR_ERROR_NAMES})
    qv, qp = p["velocity_quantum"], p["position_quantum"]
    n_g, n_a = p["gyro_random_walk"], p["accel_random_walk"]
    (s_g, tau_g), (s_a, tau_a) = gm_gyro, gm_accel
    b = np.zeros(5)
    if s_g > 0:
        b[:3] = s_g * rng.standard_normal(3)
    if s_a > 0:
        b[3:] = s_a * rng.standard_normal(2)

    def output_noise():   # (v_north, v_east, latitude, longitude), uniform over each quantum > 0
        u = np.zeros(4)
        active = np.array([qv, qv, qp, qp]) > 0
        q = np.array([qv, qv, qp, qp])[active]
        u[active] = -q / 2 + q * rng.random(active.sum())
        return u

    x = ins.initial_state(ins.Site.from_array(site), p["v0_north"], p["v0_east"])
    n = ins.substep_count(h, p["max_step"])
    hs = h / n
    out = [ins.reference_outputs(x, site, base.as_array(), True, output_noise(), np.empty(13))]
    bs = [b.copy()]
    for _ in range(steps):
        for _ in range(n):
            g = rng.standard_normal(3) if n_g > 0 else np.zeros(3)
            a = rng.standard_normal(2) if n_a > 0 else np.zeros(2)
            values = base.as_array()
            values[[0, 1, 2, 7, 8]] += b                                 # the bias held over the sub-step
            values[[0, 1, 2]] += n_g / math.sqrt(hs) * g                 # then the white rate
            values[[7, 8]] += n_a / math.sqrt(hs) * a
            if s_g > 0:
                b[:3] = math.exp(-hs / tau_g) * b[:3] + s_g * math.sqrt(-math.expm1(-2 * hs / tau_g)) \
                    * rng.standard_normal(3)
            if s_a > 0:
                b[3:] = math.exp(-hs / tau_a) * b[3:] + s_a * math.sqrt(-math.expm1(-2 * hs / tau_a)) \
                    * rng.standard_normal(2)
            x = ins.step(x, hs, 1, site, values)
        out.append(ins.reference_outputs(x, site, base.as_array(), True, output_noise(), np.empty(13)))
        bs.append(b.copy())
    return np.array(out), np.array(bs)


# --- σ = 0: nothing new -----------------------------------------------------------------------------

@pytest.mark.parametrize("extra", [{}, {"gyro_random_walk": 1e-6, "accel_random_walk": 2e-5, "max_step": 0.5}])
def test_without_bias_instability_the_gins_is_the_former_one_bit_for_bit(extra):
    """Both σ = 0 (whatever τ): the record of the code path without Gauss–Markov (constant errors, white noise,
    the uniform output noise, drawn in their documented order) bit for bit; no draw more."""
    parameters = {"seed": 12, **ERRORS, **extra}
    expected, _ = _reference(parameters, 40)
    for taus in ({}, {"gyro_bias_correlation_time": 7.0, "accel_bias_correlation_time": 11.0}):
        model = GinsPlatformModel({**parameters, **taus})
        record, _ = _stepped(model, 40)
        assert np.array_equal(record, expected)
        assert np.array_equal(model.bias_instability, np.zeros(5))
        whole = GinsPlatformModel({**parameters, **taus})
        assert np.array_equal(whole.simulate(0.0, 1.0, 40, np.empty((40, 0))), expected)
        assert whole.rng.bit_generator.state == model.rng.bit_generator.state


# --- the Gauss–Markov process -----------------------------------------------------------------------

def test_the_discretization_is_exact_and_the_increment_variance_keeps_the_process_stationary():
    """a = exp(−h/τ), σ_w² = σ²(1 − a²): two steps of h are one step of 2h in distribution
    (a(h)² = a(2h), a² σ_w(h)² + σ_w(h)² = σ_w(2h)²), and σ_w² = σ² (1 − a²) keeps Var b = σ²."""
    sigma, tau, h = 3.0, 50.0, 0.1
    a1, w1 = sensors.gauss_markov_coefficients(sigma, tau, h)
    a2, w2 = sensors.gauss_markov_coefficients(sigma, tau, 2 * h)
    assert a1 * a1 == pytest.approx(a2, rel=4 * EPS)
    assert a1 * a1 * w1 * w1 + w1 * w1 == pytest.approx(w2 * w2, rel=8 * EPS)
    assert a1 * a1 * sigma ** 2 + w1 * w1 == pytest.approx(sigma ** 2, rel=8 * EPS)
    # h ≪ τ: σ_w ≈ σ √(2h/τ) to first order, no cancellation in 1 − a² (relative error of order h/τ)
    a, w = sensors.gauss_markov_coefficients(sigma, 1e12, 1e-3)
    assert w == pytest.approx(sigma * math.sqrt(2e-3 / 1e12), rel=1e-14)
    assert sensors.gauss_markov_coefficients(0.0, tau, h) == (math.exp(-h / tau), 0.0)


def _variance_of_lag_product_mean(n, k, sigma, rho):
    """Var of c_k = (1/m) Σ_{i<m} y_i y_{i+k} (m = n − k) for a stationary Gaussian AR(1) y of variance σ² and
    one-step correlation ρ, known mean 0: by Isserlis' theorem Cov(y_i y_{i+k}, y_j y_{j+k}) =
    γ(d)² + γ(d+k) γ(d−k) with d = j − i, γ(d) = σ² ρ^|d|, summed exactly over the m² pairs."""
    m = n - k
    d = np.arange(-(m - 1), m)
    gamma = lambda lag: sigma ** 2 * rho ** np.abs(lag)  # noqa: E731
    return float(np.sum((m - np.abs(d)) * (gamma(d) ** 2 + gamma(d + k) * gamma(d - k)))) / m ** 2


def test_the_bias_is_stationary_with_variance_sigma2_and_lag_correlation_a_to_the_k():
    """The GINS's b at the communication points (h = 1 s, two sub-steps of 0.5 s each) is a stationary
    AR(1) of variance σ² and one-step correlation exp(−h/τ): its sample moments c_k = mean(b_i b_{i+k})
    (k = 0 … 3; mean known 0) match σ² e^{−kh/τ} within 4 of their standard errors, computed exactly for
    that process (:func:`_variance_of_lag_product_mean`); 4 σ over the 20 checks: a false alarm
    probability ≈ 20 × 6e-5 ≈ 1e-3."""
    tau_g, tau_a, steps = 2.0, 3.0, 20000
    model = GinsPlatformModel({"seed": 5, "max_step": 0.5, "gyro_bias_instability": GYRO_SIGMA,
                               "gyro_bias_correlation_time": tau_g, "accel_bias_instability": ACCEL_SIGMA,
                               "accel_bias_correlation_time": tau_a})
    b = [model.bias_instability.copy()]
    for k in range(steps):
        model.do_step(float(k), 1.0)
        b.append(model.bias_instability.copy())
    b = np.array(b)
    n = len(b)
    for channel in range(5):
        sigma, tau = (GYRO_SIGMA, tau_g) if channel < 3 else (ACCEL_SIGMA, tau_a)
        rho = math.exp(-1.0 / tau)
        y = b[:, channel]
        for k in range(4):
            c = float(np.mean(y[:n - k] * y[k:]))
            se = math.sqrt(_variance_of_lag_product_mean(n, k, sigma, rho))
            assert abs(c - sigma ** 2 * rho ** k) < 4 * se, (channel, k, c / sigma ** 2, rho ** k, se / sigma ** 2)


def test_the_bias_starts_stationary():
    """b_0 over 4000 seeds: N(0, σ²) on each channel, independent; its mean square within 4 standard
    errors σ² √(2/n) of σ² (n independent normals), its mean within 4 σ/√n of 0."""
    seeds = 4000
    b0 = np.array([GinsPlatformModel({"seed": s, "gyro_bias_instability": GYRO_SIGMA,
                                      "accel_bias_instability": ACCEL_SIGMA}).bias_instability
                   for s in range(seeds)])
    sigma = np.array([GYRO_SIGMA] * 3 + [ACCEL_SIGMA] * 2)
    z = b0 / sigma
    assert np.all(np.abs(np.mean(z * z, axis=0) - 1.0) < 4 * math.sqrt(2 / seeds))
    assert np.all(np.abs(z.mean(axis=0)) < 4 / math.sqrt(seeds))
    corr = np.corrcoef(z.T)[np.triu_indices(5, 1)]
    assert np.all(np.abs(corr) < 4 / math.sqrt(seeds))    # independent channels (SE of a correlation 1/√n)


def test_a_gins_with_a_gauss_markov_gyro_bias_is_a_gins_stepped_with_that_bias_bit_for_bit():
    """The only error a Gauss–Markov gyro bias (no quantization, no other error): the GINS is the INS stepped
    sub-step by sub-step with the bias sequence of the documented draws given explicitly as its gyro biases."""
    sigma, tau = 1e-6, 30.0    # large enough to move the navigation visibly
    parameters = {"seed": 9, "max_step": 0.25, "velocity_quantum": 0.0, "position_quantum": 0.0,
                  "gyro_bias_instability": sigma, "gyro_bias_correlation_time": tau}
    expected, bias = _reference(parameters, 50, gm_gyro=(sigma, tau))
    model = GinsPlatformModel(parameters)
    b = [model.bias_instability.copy()]
    record = [model.output_array().copy()]
    for k in range(50):
        model.do_step(float(k), 1.0)
        record.append(model.output_array().copy())
        b.append(model.bias_instability.copy())
    assert np.array_equal(np.array(b), bias)
    assert np.array_equal(np.array(record), expected)
    # and it moves the navigation: against the same GINS without the bias (errors of ≈ σ g t²/2 in velocity)
    plain, _ = _stepped(GinsPlatformModel({**parameters, "gyro_bias_instability": 0.0}), 50)
    assert np.max(np.abs(record[-1][2:4] - plain[-1][2:4])) > 0.0


def test_every_noise_together_follows_the_documented_draw_order_bit_for_bit():
    """Sensor errors, white noise, both Gauss–Markov kinds and the output noise from one PCG64(seed), in the
    order of the class docstring, and :meth:`simulate` (stepping, as the draws interleave) the same."""
    parameters = {"seed": 21, **ERRORS, "max_step": 0.5, "gyro_random_walk": 1e-6, "accel_random_walk": 3e-5,
                  "gyro_bias_instability": GYRO_SIGMA, "gyro_bias_correlation_time": 40.0,
                  "accel_bias_instability": ACCEL_SIGMA, "accel_bias_correlation_time": 60.0,
                  "injection1_time": 17.0, "injection1_v_north": 2.0}
    expected, _ = _reference({k: v for k, v in parameters.items() if not k.startswith("injection")}, 0,
                             gm_gyro=(GYRO_SIGMA, 40.0), gm_accel=(ACCEL_SIGMA, 60.0))
    stepped, _ = _stepped(GinsPlatformModel(parameters), 30)
    assert np.array_equal(stepped[0], expected[0])
    no_injection = {k: v for k, v in parameters.items() if not k.startswith("injection")}
    expected, _ = _reference(no_injection, 30, gm_gyro=(GYRO_SIGMA, 40.0), gm_accel=(ACCEL_SIGMA, 60.0))
    assert np.array_equal(_stepped(GinsPlatformModel(no_injection), 30)[0], expected)
    whole = GinsPlatformModel(parameters)
    assert np.array_equal(whole.simulate(0.0, 1.0, 30, np.empty((30, 0))), stepped)


def test_the_state_carries_the_bias():
    """get_state/set_state: the continuation from a saved state is the same, bias instability included."""
    model = GinsPlatformModel({"seed": 4, "gyro_bias_instability": GYRO_SIGMA, "accel_bias_instability": ACCEL_SIGMA,
                               "gyro_random_walk": 1e-6})
    _stepped(model, 10)
    state = model.get_state()
    ahead, _ = _stepped(model, 10, t0=10.0)
    model.set_state(state)
    again, _ = _stepped(model, 10, t0=10.0)
    assert np.array_equal(again, ahead)
    other = GinsPlatformModel({"seed": 99, "gyro_bias_instability": GYRO_SIGMA,
                               "accel_bias_instability": ACCEL_SIGMA, "gyro_random_walk": 1e-6})
    other.set_state(state)
    assert np.array_equal(_stepped(other, 10, t0=10.0)[0], ahead)


# --- quantization modes -----------------------------------------------------------------------------

QUANTA = np.array([POSITION_QUANTUM, POSITION_QUANTUM, VELOCITY_QUANTUM, VELOCITY_QUANTUM])
"""The quanta of (latitude, longitude, v_north, v_east), the default ones."""
BOTH_AXES = {"v0_north": si_value("-1500", "ft/s")}
"""An injection on the north axis too, so that all four outputs move many quanta per step."""


def _exact_and_quantized(mode, steps, extra=None):
    model = GinsPlatformModel({"seed": 3, **ERRORS, **BOTH_AXES, "quantization_mode": mode, **(extra or {})})
    out, x = _stepped(model, steps)
    return x[:, :4], out[:, :4], model


@pytest.mark.parametrize("mode", [QUANTIZATION_ROUND, QUANTIZATION_FLOOR])
def test_round_and_floor_give_multiples_of_the_quantum_within_their_bounds(mode):
    """out/q integral to float precision (|out/q − round(out/q)| ≤ 2 ulp of out/q: one rounding in q·k,
    one in the division); round: |x − out| ≤ q/2, floor: 0 ≤ x − out < q, each up to one ulp of x
    (the rounding of q·k)."""
    x, out, _ = _exact_and_quantized(mode, 600)
    ratio = out / QUANTA
    assert np.all(np.abs(ratio - np.round(ratio)) <= 2 * EPS * np.abs(ratio))
    error = x - out
    slack = np.spacing(np.abs(x))
    if mode == QUANTIZATION_ROUND:
        assert np.all(np.abs(error) <= QUANTA / 2 + slack)
    else:
        assert np.all(error >= -slack) and np.all(error < QUANTA + slack)


def test_floor_error_has_mean_minus_half_a_quantum_and_variance_q2_over_12():
    """Over 5000 s the floor error e = out − x on each output: mean −q/2 within 4 standard errors q/√(12 n),
    variance q²/12 within 4 standard errors q² /√(180 n) (the standard error of the sample variance of a
    uniform: (μ4 − σ⁴)/n = q⁴ (1/80 − 1/144)/n = q⁴/(180 n)). n independent samples: each output moves
    many quanta per step (with ±1500 ft/s on both axes, position by ≳ 1e4 quanta and velocity by ≈ 10 away
    from the turning points of the Schuler oscillation), so its fractional part is ≈ i.i.d. uniform."""
    x, out, _ = _exact_and_quantized(QUANTIZATION_FLOOR, 5000)
    e = out - x
    n = len(e)
    assert np.all(np.abs(e.mean(axis=0) + QUANTA / 2) < 4 * QUANTA / math.sqrt(12 * n)), e.mean(axis=0) / QUANTA
    assert np.all(np.abs(e.var(axis=0) - QUANTA ** 2 / 12) < 4 * QUANTA ** 2 / math.sqrt(180 * n)), \
        e.var(axis=0) / QUANTA ** 2
    assert np.allclose(sensors.NoiseModel(quantization_mode=QUANTIZATION_FLOOR).measurement_mean(), -QUANTA / 2,
                       rtol=EPS, atol=0)


def test_round_and_floor_draw_nothing_for_the_outputs():
    """In round or floor mode the uniform quantizer draws nothing: with white noise and bias instability
    the INS state is bit for bit that of a dither GINS without output noise (both quanta 0), and so is the
    generator's state; round or floor of that state is the output."""
    noise = {"gyro_random_walk": 1e-6, "accel_random_walk": 2e-5, "gyro_bias_instability": GYRO_SIGMA,
             "accel_bias_instability": ACCEL_SIGMA}
    silent = GinsPlatformModel({"seed": 3, **ERRORS, **BOTH_AXES, **noise, "velocity_quantum": 0.0,
                                "position_quantum": 0.0})
    out_silent, x_silent = _stepped(silent, 50)
    assert np.array_equal(out_silent[:, :4], x_silent[:, :4])       # no quantum: exact
    for mode in (QUANTIZATION_ROUND, QUANTIZATION_FLOOR):
        x, out, model = _exact_and_quantized(mode, 50, noise)
        assert np.array_equal(x, x_silent[:, :4])
        assert model.rng.bit_generator.state == silent.rng.bit_generator.state
        operation = np.round if mode == QUANTIZATION_ROUND else np.floor
        assert np.array_equal(out, QUANTA * operation(x / QUANTA))


@pytest.mark.parametrize("mode", [QUANTIZATION_ROUND, QUANTIZATION_FLOOR])
def test_a_zero_quantum_is_exact_in_every_mode(mode):
    """position_quantum = 0: latitude and longitude exact, the velocity still q·round/floor(x/q)."""
    x, out, _ = _exact_and_quantized(mode, 30, {"position_quantum": 0.0})
    assert np.array_equal(out[:, :2], x[:, :2])
    operation = np.round if mode == QUANTIZATION_ROUND else np.floor
    assert np.array_equal(out[:, 2:], QUANTA[2:] * operation(x[:, 2:] / QUANTA[2:]))
    assert np.any(out[:, 2:] != x[:, 2:])


@pytest.mark.parametrize("mode", range(len(QUANTIZATION_MODES)))
def test_the_whole_record_equals_the_stepped_record_in_every_mode(mode):
    """simulate (one compiled record per stretch between injections, quantized as a block) against
    do_step/output_array (quantized row by row): bit for bit, an injection inside the record included."""
    parameters = {"seed": 6, **ERRORS, "quantization_mode": mode, "injection1_time": 23.0,
                  "injection1_v_north": -3.0, "max_step": 0.5}
    whole = GinsPlatformModel(parameters)
    record = whole.simulate(2.0, 1.0, 60, np.empty((60, 0)))
    stepped = GinsPlatformModel(parameters)
    assert np.array_equal(record, _stepped(stepped, 60, t0=2.0)[0])
    assert whole.get_state() == stepped.get_state()


def test_dither_is_the_default_and_today_s_uniform_noise():
    assert GinsPlatformModel.with_defaults({})["quantization_mode"] == QUANTIZATION_DITHER
    expected, _ = _reference({"seed": 2, **ERRORS}, 20)
    assert np.array_equal(_stepped(GinsPlatformModel({"seed": 2, **ERRORS, "quantization_mode": 0}), 20)[0],
                          expected)


@pytest.mark.parametrize("mode", range(len(QUANTIZATION_MODES)))
def test_the_fmu_gives_the_direct_model_s_outputs_with_every_noise(built_fmus, tmp_path, mode):
    """The GinsPlatform FMU (through fmpy) with white noise, both bias instabilities, two sub-steps per
    step and each quantization mode: the direct model's outputs bit for bit (the same Python code on the
    same generator), and its FMU state (get, run on, set back) continues bit for bit, bias included."""
    from fmu_instance import initialized

    parameters = {"seed": 8, **ERRORS, "quantization_mode": mode, "max_step": 0.5, "gyro_random_walk": 1e-6,
                  "accel_random_walk": 3e-5, "gyro_bias_instability": 1e-7, "gyro_bias_correlation_time": 50.0,
                  "accel_bias_instability": 1e-4, "accel_bias_correlation_time": 80.0}
    fmu, ref = initialized(built_fmus["GinsPlatform"], tmp_path / "x", "g", parameters)
    names = [v.name for v in GinsPlatformModel.of_causality("output")]
    vrs = [ref[n] for n in names]
    rows = [fmu.getReal(vrs)]
    for k in range(20):
        fmu.doStep(float(k), 1.0)
        rows.append(fmu.getReal(vrs))
    state = fmu.getFMUstate()
    ahead = []
    for k in range(20, 30):
        fmu.doStep(float(k), 1.0)
        ahead.append(fmu.getReal(vrs))
    fmu.setFMUstate(state)
    fmu.freeFMUstate(state)
    again = []
    for k in range(20, 30):
        fmu.doStep(float(k), 1.0)
        again.append(fmu.getReal(vrs))
    fmu.terminate()
    fmu.freeInstance()
    direct = _stepped(GinsPlatformModel(parameters), 30)[0]
    assert np.array_equal(np.array(rows + ahead), direct)
    assert np.array_equal(np.array(again), direct[21:])
