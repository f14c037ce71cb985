"""The calibration filter's Gauss–Markov bias states and the floor-quantization mean (docs/design.md §4.2).

With ``gyro_bias_instability`` or ``accel_bias_instability`` > 0 the GINS's biases have a first-order
Gauss–Markov part (docs/design.md §3); the filter of every case then carries one state per enabled bias
after its 18/19 states, acting on the navigation exactly as the constant bias it adds to, b ← a b + w with
the GINS's a = e^{−h/τ} and Var w = σ²(1 − a²). With both σ = 0 it has no such state and is the filter of
before bit for bit (the existing tests of tests/test_filters.py, tests/test_kernels.py and
tests/test_batch_backend.py, unchanged, check that).
"""
import math

import numpy as np
import pytest
from scipy.stats import chi2

from ginscal.components.estimation import filters, gain_sequence
from ginscal.components.models.calibration_filter import GAUSS_MARKOV_CHANNELS, CalibrationFilterModel
from ginscal.components.models.platform import GinsPlatformModel, TrueModelModel
from ginscal.components.physics.error_model import N_SENSOR, exact_error_map
from ginscal.components.physics.sensors import (POSITION_QUANTUM, QUANTIZATION_FLOOR, SENSOR_ERROR_NAMES,
                                                TABLE1_SIGMA, VELOCITY_QUANTUM)
from ginscal.components.units import FOOT, si_value
from ginscal.components.variables import Model

EPS = np.finfo(float).eps
GYRO_SIGMA = si_value("0.01", "deg/h")
ACCEL_SIGMA = si_value("30", "µg")
INSTABILITY = {"gyro_bias_instability": GYRO_SIGMA, "gyro_bias_correlation_time": 300.0,
               "accel_bias_instability": ACCEL_SIGMA, "accel_bias_correlation_time": 200.0}
"""A bias instability the size of Table 1's gyro bias σ, decorrelating within a short run."""
GM_NAMES = ("gyro_bias_instability", "gyro_bias_correlation_time", "accel_bias_instability",
            "accel_bias_correlation_time", "quantization_mode")
SLOTS = np.array([SENSOR_ERROR_NAMES.index(b) for b in GAUSS_MARKOV_CHANNELS])
"""The θ slot of each Gauss–Markov channel (gyro x, y, z, accelerometer x, y)."""


def drawn_errors(rng):
    """Sensor errors drawn from the Table 1 prior."""
    return {n: float(rng.normal() * getattr(TABLE1_SIGMA, n)) for n in SENSOR_ERROR_NAMES}


def record_inputs(steps, gins_parameters, truth_parameters=None):
    """The filter's inputs (steps, 15) at t_k = k s from a GINS and a true model, and the GINS at t_steps."""
    gins, truth = GinsPlatformModel(gins_parameters), TrueModelModel(truth_parameters or {})
    names = CalibrationFilterModel.input_names()
    g_names, t_names = GinsPlatformModel.output_names(), TrueModelModel.output_names()
    g_slot = [g_names.index(n[5:]) for n in names if n.startswith("gins_")]
    t_slot = [t_names.index(n[4:]) for n in names if n.startswith("ref_")]
    rows = np.empty((steps, len(names)))
    for k in range(steps):
        rows[k, :len(g_slot)] = gins.output_array()[g_slot]
        rows[k, len(g_slot):] = truth.output_array()[t_slot]
        gins.do_step(float(k), 1.0)
        truth.do_step(float(k), 1.0)
    return rows, gins


def stepped(model, inputs):
    """The record of ``model`` stepped on ``inputs`` (the direct backend's calls)."""
    return Model.simulate(model, 0.0, 1.0, len(inputs), inputs)


# --- declarations and layout --------------------------------------------------------------------------------

def test_the_filter_declares_the_gins_s_bias_instability_and_quantization_mode():
    """The same names, units, defaults and ranges as the GinsPlatform (one scenario value sets both), shared."""
    gins = {v.name: v for v in GinsPlatformModel.variables}
    mine = {v.name: v for v in CalibrationFilterModel.variables}
    for name in GM_NAMES:
        a, b = mine[name], gins[name]
        assert (a.unit, a.start, a.min, a.max, a.type) == (b.unit, b.start, b.min, b.max, b.type), name
        assert a.shared and a.causality == "parameter"


@pytest.mark.parametrize("case", [1, 2, 3])
@pytest.mark.parametrize("instability, channels", [
    ({}, ()),
    ({"gyro_bias_instability": GYRO_SIGMA}, GAUSS_MARKOV_CHANNELS[:3]),
    ({"accel_bias_instability": ACCEL_SIGMA}, GAUSS_MARKOV_CHANNELS[3:]),
    (INSTABILITY, GAUSS_MARKOV_CHANNELS),
])
def test_one_state_per_enabled_bias_after_the_18_or_19(case, instability, channels):
    """States [δx, θ, b]: b only for the channels with σ > 0, prior σ² (the GINS starts stationary), uncorrelated;
    the outputs are those of the filter without them (an FMU declares a fixed set)."""
    model = CalibrationFilterModel({"case": case, **instability})
    base = 18 if case == 1 else 19
    assert model.gauss_markov == channels and model.x.shape == (base + len(channels),)
    assert model.state_names[base:] == tuple(f"gauss_markov_{c}" for c in channels)
    sigma = [GYRO_SIGMA if c.startswith("gyro") else ACCEL_SIGMA for c in channels]
    assert np.array_equal(model.P[base:, base:], np.diag(np.square(sigma)))
    assert not np.any(model.P[base:, :base])
    assert CalibrationFilterModel.output_names() == type(model).output_names()
    assert model.outputs() == CalibrationFilterModel({"case": case}).outputs()  # the prior of θ and navigation


def test_without_instability_the_correlation_times_change_nothing():
    """σ = 0: no state, whatever τ — the record bit for bit that of the default parameters."""
    rng = np.random.default_rng(3)
    inputs, _ = record_inputs(120, {**drawn_errors(rng), "seed": 5})
    for case in (1, 3):
        expected = stepped(CalibrationFilterModel({"case": case}), inputs)
        model = CalibrationFilterModel({"case": case, "gyro_bias_correlation_time": 7.0,
                                        "accel_bias_correlation_time": 11.0})
        assert model.x.size == (18 if case == 1 else 19)
        assert np.array_equal(stepped(model, inputs), expected)


# --- the model: as the constant bias, decay and variance --------------------------------------------------------

def _sum_map(model):
    """T (n + 11, N): [δx, θ, b] → [δx, θ + E b], E putting each b on its θ slot."""
    n, size = model.n_nav, model.x.size
    t = np.eye(n + N_SENSOR, size)
    for j, slot in enumerate(model._gm_slots):
        t[n + slot, n + N_SENSOR + j] = 1.0
    return t


@pytest.mark.parametrize("case", [1, 2, 3])
def test_a_gauss_markov_state_acts_on_the_navigation_as_its_constant_bias(case):
    """One propagation (:func:`filters.filter_propagate`, white noise on) of the filter with Gauss–Markov states,
    with a = 1 and no increment, equals that of the filter without them whose θ holds θ + E b: x̂ ↦ T x̂,
    P ↦ T P Tᵀ commute with the step (docs/design.md §4.2).

    Each b column of Φ is its θ slot's column bit for bit. Case 3 predicts from θ̂ + E b̂, which is the same
    bits as the reduced filter's θ̂, so its navigation prediction is equal bit for bit. The rest differs by
    the rounding of sums in a different order only: |fl(A B) − A B| ≤ γ_k |A||B| (γ_k = k u / (1 − k u),
    u = eps/2; N. J. Higham, Accuracy and Stability of Numerical Algorithms, §3.5) for each product: T P Tᵀ,
    Φ P Φᵀ (two products over N), the addition of Q_d (the same bits in both) and the symmetrization, and
    the sums Φ x, so the bounds are 2 γ_{2N + 4} (|T||Φ||P||Φ|ᵀ|T|ᵀ + |T||P⁺||T|ᵀ) and 2 γ_{N + 2} |T||Φ||x|.
    """
    walks = {"gyro_random_walk": 1e-7, "accel_random_walk": 1e-4}
    rng = np.random.default_rng(11)
    inputs, _ = record_inputs(301, {**drawn_errors(rng), **INSTABILITY, **walks, "seed": 2, "v0_east": -1500 * FOOT})
    full = CalibrationFilterModel({"case": case, **INSTABILITY, **walks})
    stepped(full, inputs[:300])  # a P with every correlation, b included
    reduced = CalibrationFilterModel({"case": case, **walks})
    n, size = full.n_nav, full.x.size
    t = _sum_map(full)
    x, p, u = full.x.copy(), full.P.copy(), inputs[300]
    x_r = x[:n + N_SENSOR].copy()
    for j, slot in enumerate(full._gm_slots):
        x_r[n + slot] += x[n + N_SENSOR + j]  # θ̂ + b̂, the addition case 3 makes
    p_r = np.ascontiguousarray(t @ p @ t.T)
    held = full._configuration(1.0)._replace(site=full.site, gm_decay=np.ones(5), gm_variance=np.zeros(5))
    phi_full = np.eye(size)
    if case == 3:  # the exact Jacobian at the estimate θ̂ + E b̂, with its b columns
        phi_full[:n] = _case3_jacobian(full, held, u, x)
    else:
        phi_full[:n] = filters.linear_transition(held, filters.reference_of(full.site, u), np.zeros((size, size)))
    assert all(np.array_equal(phi_full[:n, n + N_SENSOR + j], phi_full[:n, n + slot]) for j, slot in enumerate(SLOTS))
    assert filters.filter_propagate(held, u, x, p, np.zeros((size, size))) == 0
    config_r = reduced._configuration(1.0)._replace(site=reduced.site)
    assert filters.filter_propagate(config_r, u, x_r, p_r, np.zeros((n + 11, n + 11))) == 0
    if case == 3:
        assert np.array_equal(x[:n], x_r[:n])
    at, x0, p0 = np.abs(t), np.abs(full.x), np.abs(full.P)
    bound_x = 2 * gamma(size + 2) * at @ np.abs(phi_full) @ x0
    bound_p = 2 * gamma(2 * size + 4) * (at @ np.abs(phi_full) @ p0 @ np.abs(phi_full).T @ at.T + at @ np.abs(p) @ at.T)
    assert np.all(np.abs(t @ x - x_r) <= bound_x)
    assert np.all(np.abs(t @ p @ t.T - p_r) <= bound_p)
    assert np.count_nonzero(t @ p @ t.T - p_r) > 0  # not vacuous: other sums, the same values to round-off


def _case3_jacobian(model, config, u, x):
    """Φ top rows (n, N) of a case-3 step from x: ∂Ψ/∂(δx, θ) at (x_T + δx̂, θ̂ + E b̂), each b column that of its
    θ slot (Ψ depends on θ + E b only)."""
    n = model.n_nav
    m = n + N_SENSOR
    theta = x[n:m].copy()
    for j, slot in enumerate(config.gm_slots):
        theta[slot] += x[m + j]
    _, phi_sensor = exact_error_map(np.ascontiguousarray(u[filters.REF_STATE:filters.REF_STATE_END]),
                                    x[:n].copy(), theta, 1.0, config.substeps, config.site)
    phi = np.zeros((n, x.size))
    phi[:, :m] = phi_sensor
    filters.with_gauss_markov_columns(phi, n, config.gm_slots)
    return phi


def gamma(k):
    """γ_k = k u / (1 − k u), u = eps / 2: the relative bound of a sum of k products (Higham §3.1)."""
    u = EPS / 2
    return k * u / (1 - k * u)


@pytest.mark.parametrize("case", [2, 3])
def test_without_measurements_the_bias_variance_relaxes_to_sigma2(case):
    """Propagation alone (:func:`filters.filter_propagate`) from P after 200 updates:
    P_bb,k = a^{2k} (P_bb,0 − σ²) + σ², P_bθ,k = a^k P_bθ,0, x̂_b,k = a^k x̂_b,0 — the predicted variance of each
    Gauss–Markov state returns to its stationary σ², as the GINS's bias has (docs/design.md §4.2).

    Each step rounds a·(a·P) + σ²(1 − a²) and a·x: the error of the recursion e_{k+1} = a² e_k + δ_k with
    |δ_k| ≤ 3u·(|P_0| + σ²) stays below 3u·k·(|P_0| + σ²) (a ≤ 1), u = eps/2; the closed form's own
    evaluation adds 3u·(|P_0| + σ²): 6u·k in all. Likewise u·k + 2u ≤ 3u·k for P_bθ and x̂_b.
    """
    rng = np.random.default_rng(4)
    steps, free = 200, 2000
    inputs, _ = record_inputs(steps + 1, {**drawn_errors(rng), **INSTABILITY, "seed": 9})
    model = CalibrationFilterModel({"case": case, **INSTABILITY})
    stepped(model, inputs[:steps])
    n, size = model.n_nav, model.x.size
    m = n + N_SENSOR
    config = model._configuration(1.0)._replace(site=model.site)
    sigma2 = np.square(model._gm_sigma)
    a = np.exp(-1.0 / model._gm_tau)
    assert np.array_equal(config.gm_decay, a) and np.array_equal(config.gm_variance, sigma2 * -np.expm1(-2.0 / model._gm_tau))
    x, p = model.x.copy(), model.P.copy()
    x0, pbb0, pbt0 = x[m:].copy(), np.diag(p)[m:].copy(), p[m:, n:m].copy()
    assert np.all(pbb0 < sigma2) and np.any(pbb0 < 0.9 * sigma2)  # the updates taught the filter about b
    f = np.zeros((size, size))
    u = inputs[steps]
    worst = 0.0
    for k in range(1, free + 1):
        assert filters.filter_propagate(config, u, x, p, f) == 0
        bound = 6 * (EPS / 2) * k * (np.abs(pbb0) + sigma2)
        expected = a ** (2 * k) * (pbb0 - sigma2) + sigma2
        assert np.all(np.abs(np.diag(p)[m:] - expected) <= bound), k
        assert np.all(np.abs(p[m:, n:m] - a[:, None] ** k * pbt0) <= 3 * (EPS / 2) * k * np.abs(pbt0))
        assert np.all(np.abs(x[m:] - a ** k * x0) <= 3 * (EPS / 2) * k * np.abs(a ** k * x0))
        worst = max(worst, float(np.max(np.abs(np.diag(p)[m:] / sigma2 - 1.0))))
    assert free > 6 * model._gm_tau.max()  # steady state: a^{2k} < e^{-12}
    assert np.all(np.abs(np.diag(p)[m:] / sigma2 - 1.0) < math.exp(-12) + 6 * (EPS / 2) * free * 2)
    assert worst > 0.1  # it started far below σ²


# --- bits: kernel and reference, the whole record, the gain sequence, the FMU -----------------------------------

@pytest.fixture(scope="module")
def unstable_inputs():
    """Two runs' inputs (300 steps) of GINS with bias instability on one true trajectory (same reference)."""
    rng = np.random.default_rng(7)
    return [record_inputs(300, {**drawn_errors(rng), **INSTABILITY, "quantization_mode": QUANTIZATION_FLOOR,
                                "seed": s})[0] for s in (1, 2)]


@pytest.mark.parametrize("case", [1, 2, 3])
def test_the_whole_record_equals_the_stepped_filter_with_gauss_markov_states(case, unstable_inputs):
    """Model.simulate (case 3: one compiled record; cases 1, 2: the gain sequence) gives the stepped record
    bit for bit, and leaves the same state."""
    parameters = {"case": case, **INSTABILITY, "quantization_mode": QUANTIZATION_FLOOR}
    first, second = unstable_inputs
    memo = {}
    for inputs in (first, second):
        usual = CalibrationFilterModel(parameters)
        expected = stepped(usual, inputs)
        whole = CalibrationFilterModel(parameters)
        assert np.array_equal(whole.simulate(0.0, 1.0, len(inputs), inputs, memo), expected)
        assert whole.get_state() == usual.get_state()
    if case != 3:
        assert memo[gain_sequence.SEQUENCE_KEY].size == 19 - (case == 1) + 5


@pytest.mark.parametrize("case", [1, 3])
def test_the_fmu_gives_the_direct_filter_s_outputs_with_gauss_markov_states(case, built_fmus, tmp_path,
                                                                          unstable_inputs):
    """The CalibrationFilter FMU through fmpy with bias instability and floor quantization: every output after
    each step, and after an FMU state set back, the direct model's bit for bit."""
    from fmu_instance import initialized

    parameters = {"case": case, **INSTABILITY, "quantization_mode": QUANTIZATION_FLOOR}
    fmu, ref = initialized(built_fmus["CalibrationFilter"], tmp_path / "f", "f", parameters)
    outputs = [ref[n] for n in CalibrationFilterModel.output_names()]
    inputs_vr = [ref[n] for n in CalibrationFilterModel.input_names()]
    inputs = unstable_inputs[0][:120]
    rows = [fmu.getReal(outputs)]
    for k, u in enumerate(inputs):
        fmu.setReal(inputs_vr, list(u))
        fmu.doStep(float(k), 1.0)
        rows.append(fmu.getReal(outputs))
        if k == 79:
            state = fmu.getFMUstate()
    again = []
    fmu.setFMUstate(state)
    fmu.freeFMUstate(state)
    for k in range(80, len(inputs)):
        fmu.setReal(inputs_vr, list(inputs[k]))
        fmu.doStep(float(k), 1.0)
        again.append(fmu.getReal(outputs))
    fmu.terminate()
    fmu.freeInstance()
    direct = stepped(CalibrationFilterModel(parameters), inputs)
    assert np.array_equal(np.array(rows), direct)
    assert np.array_equal(np.array(again), direct[81:])


# --- floor quantization ------------------------------------------------------------------------------------------

@pytest.mark.parametrize("case", [1, 2, 3])
def test_floor_mode_subtracts_the_known_mean_minus_half_a_quantum(case):
    """At t = 0 (x̂ = 0, navigation P = 0, S = R) the innovation is z − (−q/2) exactly and NIS =
    Σ 12 (z + q/2)²/q²; R is q²/12 in every mode."""
    truth = TrueModelModel().outputs()
    z = np.array([2e-9, -1e-9, 0.02, -0.05])
    q = np.array([POSITION_QUANTUM, POSITION_QUANTUM, VELOCITY_QUANTUM, VELOCITY_QUANTUM])
    measured = ("latitude", "longitude", "v_north", "v_east")
    reference = measured + ("q0", "q1", "q2", "q3", "f_x", "f_y", "f_z")
    results = {}
    for mode in (0, 1, 2):
        model = CalibrationFilterModel({"case": case, "quantization_mode": mode})
        model.set_inputs({**{f"ref_{n}": truth[n] for n in reference},
                          **{f"gins_{n}": truth[n] + dz for n, dz in zip(measured, z)}})
        measurement = filters.measurement(model._u)
        model.do_step(0.0, 1.0)
        assert np.array_equal(np.diag(model._r), q * q / 12.0)
        results[mode] = (model.innovation.copy(), measurement, model.nis)
    innovation, measurement, nis = results[QUANTIZATION_FLOOR]
    assert np.array_equal(innovation, measurement - (-q / 2))
    assert nis == pytest.approx(12.0 * float(np.sum((measurement + q / 2) ** 2 / q ** 2)), rel=1e-6)
    for mode in (0, 1):
        assert np.array_equal(results[mode][0], measurement)


# --- physics: the Monte Carlo NEES --------------------------------------------------------------------------------

RUNS, STEPS = 40, 1000
"""40 runs of 1000 s of a small-injection test (−50 ft/s east), where the linear filters of cases 1, 2 hold."""


@pytest.fixture(scope="module")
def monte_carlo():
    """Per run: θ (11,), the GINS's b at the end (5,), and (x̂, P) of case 2 with and without the Gauss–Markov
    states. θ ~ the Table 1 prior and b_0 ~ N(0, σ²) (the filter's prior), one GINS seed per run."""
    trajectory = {"v0_east": -50 * FOOT}
    rng = np.random.default_rng(20240613)
    runs = []
    for run in range(RUNS):
        errors = drawn_errors(rng)
        inputs, gins = record_inputs(STEPS, {**errors, **INSTABILITY, **trajectory, "seed": run}, trajectory)
        result = {"theta": np.array([errors[n] for n in SENSOR_ERROR_NAMES]), "b": gins.bias_instability.copy()}
        for label, parameters in (("gm", INSTABILITY), ("constant", {})):
            model = CalibrationFilterModel({"case": 2, **parameters})
            stepped(model, inputs)
            result[label] = (model.x.copy(), model.P.copy(), model.n_nav)
        runs.append(result)
    return runs


def _nees(estimate, covariance, truth):
    e = estimate - truth
    return float(e @ np.linalg.solve(covariance, e))


def _interval(dof):
    """The 99.9 % interval of the mean of RUNS NEES values of ``dof`` degrees of freedom: their sum is χ²(RUNS dof)."""
    return chi2.ppf([0.0005, 0.9995], RUNS * dof) / RUNS


def test_the_nees_of_theta_is_inside_its_chi2_interval_with_gauss_markov_states(monte_carlo):
    """GINS with bias instability, case 2 modelling it: the mean NEES of θ (11) over the runs, and of (θ, b) (16)
    with the GINS's b for the next step (what x̂_b predicts after do_step), is inside its 99.9 % χ² interval.
    The filter without the states, on the same records, is far outside (not vacuous)."""
    theta = [_nees(x[n:n + 11], p[n:n + 11, n:n + 11], r["theta"]) for r in monte_carlo
             for x, p, n in [r["gm"]]]
    full = [_nees(x[n:], p[n:, n:], np.concatenate([r["theta"], r["b"]])) for r in monte_carlo
            for x, p, n in [r["gm"]]]
    constant = [_nees(x[n:], p[n:, n:], r["theta"]) for r in monte_carlo for x, p, n in [r["constant"]]]
    low, high = _interval(11)
    assert low <= np.mean(theta) <= high, (np.mean(theta), low, high)
    low16, high16 = _interval(16)
    assert low16 <= np.mean(full) <= high16, (np.mean(full), low16, high16)
    assert np.mean(constant) > 100 * high


def test_the_predicted_bias_variance_stays_at_most_sigma2(monte_carlo):
    """With measurements the filter's σ of each b is below the stationary σ (it learns) and above 0."""
    for r in monte_carlo[:3]:
        x, p, n = r["gm"]
        variance = np.diag(p)[n + N_SENSOR:]
        sigma2 = np.square([GYRO_SIGMA] * 3 + [ACCEL_SIGMA] * 2)
        assert np.all(variance <= sigma2 * (1 + 4 * EPS)) and np.all(variance > 0.0)
