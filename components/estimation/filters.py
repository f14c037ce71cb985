"""One step of the calibration Kalman filter, cases 1–3, as pure functions over arrays (docs/design.md §4).

:func:`filter_step` (update, propagation, health test), :func:`filter_outputs`
and :func:`filter_record` are the numpy reference; ``*_kernel`` are the same
functions compiled (the site as :meth:`~ginscal.components.physics.ins.Site.as_array`).
The model that runs them, and what each case does, is
:class:`~ginscal.components.models.calibration_filter.CalibrationFilterModel`.

A filter's constant configuration is one :class:`FilterConfig`, its output slots one
:class:`OutputSlots`, and its inputs are read at the slots named once here
(:data:`INPUT_NAMES`, :data:`GINS_LATITUDE` …): numba compiles the named tuples
as they are, so no kernel takes more than eight arguments.
"""
from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

from .. import compiled
from ..compiled import Array, IndexArray
from ..linalg import matmul
from ..physics.error_model import (
    exact_error_map,
    N_SENSOR,
    exact_process_noise,
    process_noise_density,
    Reference,
    reference_point,
    system_matrix,
)
from ..physics.ins import Site, SiteTuple
from ..physics.transform import wrapped_difference
from .kalman import (
    COVARIANCE_HEALTHY,
    correlation_coefficients,
    covariance_health,
    gauss_markov_covariance,
    joseph_form,
    propagate_covariance,
    symmetrize,
    transition_top,
    van_loan_process_noise,
)

INPUT_NAMES = ("gins_latitude", "gins_longitude", "gins_v_north", "gins_v_east",
               "ref_latitude", "ref_longitude", "ref_v_north", "ref_v_east",
               "ref_q0", "ref_q1", "ref_q2", "ref_q3", "ref_f_x", "ref_f_y", "ref_f_z")
"""The filter's inputs in slot order (the model declares them in this order)."""
GINS_LATITUDE, GINS_LONGITUDE, GINS_V_NORTH, GINS_V_EAST = (INPUT_NAMES.index(f"gins_{n}") for n in (
    "latitude", "longitude", "v_north", "v_east"))
"""Slots of the GINS outputs (the measured quantities)."""
REF_LATITUDE, REF_LONGITUDE, REF_V_NORTH, REF_V_EAST = (INPUT_NAMES.index(f"ref_{n}") for n in (
    "latitude", "longitude", "v_north", "v_east"))
"""Slots of the true-model latitude, longitude, north and east velocity."""
REF_Q0, REF_Q1, REF_Q2, REF_Q3 = (INPUT_NAMES.index(f"ref_q{i}") for i in range(4))
"""Slots of the true-model attitude quaternion."""
REF_F_X, REF_F_Y = INPUT_NAMES.index("ref_f_x"), INPUT_NAMES.index("ref_f_y")
"""Slots of the true-model specific force (x, y; z is not used)."""
REF_STATE, REF_STATE_END = REF_LATITUDE, REF_Q3 + 1
"""The true-model INS state x_T = [L, l, V_N, V_E, q0 … q3] is ``u[REF_STATE:REF_STATE_END]``."""
assert REF_STATE_END - REF_STATE == 8 and REF_Q0 == REF_V_EAST + 1

MEASUREMENT_NOT_FINITE, TRANSITION_NOT_FINITE, STATE_NOT_FINITE = 101, 102, 103
"""Results of :func:`filter_step` besides the codes of :func:`~ginscal.components.estimation.kalman.covariance_health`."""


class FilterConfig(NamedTuple):
    """The constant configuration of one calibration filter at one communication step h (docs/design.md §4).

    Attributes
    ----------
    case : 1, 2 or 3.
    r : (4, 4) measurement noise covariance R.
    z_mean : (4,) known mean of the measurement noise [rad, rad, m/s, m/s], subtracted from z (−q/2 per
        channel for ``floor`` quantization, else 0).
    h : communication step [s]; terms : Taylor terms of cases 1, 2
        (:func:`~ginscal.components.estimation.kalman.series_terms`); substeps : RK4 sub-steps of case 3.
    site : the test site (:class:`~ginscal.components.physics.ins.SiteTuple`, or a
        :class:`~ginscal.components.physics.ins.Site` for the numpy reference).
    accel_random_walk, gyro_random_walk : N_a [m/s/√s], N_g [rad/√s].
    gm_slots : (B,) the sensor-error index (in θ) whose bias each Gauss–Markov state adds to.
    gm_decay : (B,) a = e^{−h/τ} of each Gauss–Markov state; gm_variance : (B,) σ²(1 − a²) (B = 0: none).
    starts, group_of : :func:`~ginscal.components.estimation.kalman.state_groups` of the state.
    """

    case: int
    r: Array
    z_mean: Array
    h: float
    terms: int
    substeps: int
    site: Site
    accel_random_walk: float
    gyro_random_walk: float
    gm_slots: IndexArray
    gm_decay: Array
    gm_variance: Array
    starts: IndexArray
    group_of: IndexArray


class OutputSlots(NamedTuple):
    """Where each output of the filter goes in its output buffer (docs/design.md §4.7).

    Attributes
    ----------
    est, sigma : (K,) output index of est_/sigma_ of the first K states (navigation and θ; the
        Gauss–Markov states have no outputs).
    innovation : (4,); nis : index of ``nis``.
    corr : (C,) index of each correlation output, of the pair (corr_rows[c], corr_cols[c]) of states.
    """

    est: IndexArray
    sigma: IndexArray
    innovation: IndexArray
    nis: int
    corr: IndexArray
    corr_rows: IndexArray
    corr_cols: IndexArray


@compiled.jitable
def measurement(u: Array) -> Array:
    """z(t) = GINS − true (latitude, longitude, V_N, V_E) from the inputs (15,) in input order (docs/design.md §4)."""
    return np.array([u[GINS_LATITUDE] - u[REF_LATITUDE], wrapped_difference(u[GINS_LONGITUDE] - u[REF_LONGITUDE]),
                     u[GINS_V_NORTH] - u[REF_V_NORTH], u[GINS_V_EAST] - u[REF_V_EAST]])


@compiled.jitable
def reference_of(site: Site, u: Array) -> Reference:
    """The linearization point of cases 1, 2 from the true-model inputs ``u`` (:func:`reference_point`)."""
    return reference_point(site, u[REF_LATITUDE], u[REF_V_NORTH], u[REF_V_EAST],
                           (u[REF_Q0], u[REF_Q1], u[REF_Q2], u[REF_Q3]), u[REF_F_X], u[REF_F_Y])


@compiled.jitable
def linear_transition(config: FilterConfig, ref: Reference, f: Array) -> Array:
    """Φ_top (n, N) of cases 1, 2 at the linearization point ``ref`` (:func:`reference_of`), F written into
    ``f`` (docs/design.md §4.5).

    Φ_top = expm(F h) top rows (:func:`~ginscal.components.estimation.kalman.transition_top`); the column of
    each Gauss–Markov state is that of the θ slot it adds to (exact for a bias held over the step).
    """
    n = 7 if config.case == 1 else 8
    system_matrix(f, ref, config.case)
    phi_top = transition_top(f[:n], config.h, config.terms)
    with_gauss_markov_columns(phi_top, n, config.gm_slots)
    return phi_top


@compiled.jitable
def with_gauss_markov_columns(phi_top: Array, n: int, gm_slots: IndexArray) -> None:
    """Φ_top's column n + 11 + j ← its column n + gm_slots[j], in place (b_j acts as that θ slot does)."""
    m = n + N_SENSOR
    for j in range(gm_slots.shape[0]):
        for i in range(phi_top.shape[0]):
            phi_top[i, m + j] = phi_top[i, n + gm_slots[j]]


@compiled.jitable
def filter_step(config: FilterConfig, u: Array, x: Array, p: Array, f: Array,
                innovation: Array) -> tuple[int, float]:
    """One step of the calibration filter: update with z(t), propagate to t + h (docs/design.md §4, §5).

    A pure function over arrays, compiled as is into the filter's one call per
    step (:func:`ginscal.components.estimation.filters.filter_step_kernel`). Update: Joseph
    form (:func:`~ginscal.components.estimation.kalman.joseph_form`) with z − ``config.z_mean``.
    Propagation (:func:`filter_propagate`), cases 1 and 2: Φ = expm(F h) by :func:`linear_transition`
    with F at the true-model inputs at t, Q_d by van Loan; case 3: the exact
    step (:func:`~ginscal.components.physics.error_model.exact_error_map`) from θ̂ + E b̂ and
    :func:`~ginscal.components.physics.error_model.exact_process_noise`. Gauss–Markov states b
    (``config.gm_slots``): each acts on the navigation as the bias slot of θ it adds to, held over the
    step (its Φ columns are that slot's), then x_b ← a x_b, P ← M P M + Q_b
    (:func:`~ginscal.components.estimation.kalman.gauss_markov_covariance`). Then the
    health test of P (:func:`~ginscal.components.estimation.kalman.covariance_health`)
    and P ← ½ (P + Pᵀ).

    Parameters
    ----------
    config : the filter's :class:`FilterConfig` at this step's h.
    u : (15,) inputs at t in :data:`INPUT_NAMES` order.
    x : (N,) state, p : (N, N) covariance (C order), innovation : (4,): updated in place.
    f : (N, N) work array of F (cases 1, 2; its sensor and Gauss–Markov rows and columns stay zero).

    Returns
    -------
    status : 0, or the first defect found (:data:`MEASUREMENT_NOT_FINITE`, :data:`TRANSITION_NOT_FINITE`,
        :data:`STATE_NOT_FINITE`, a :func:`~ginscal.components.estimation.kalman.covariance_health` code); the
        quantities are left as they were when it was found.
    nis : νᵀ S⁻¹ ν of the update (0 if it was not reached).

    Raises
    ------
    numpy.linalg.LinAlgError
        S not positive definite.
    """
    z = measurement(u) - config.z_mean
    if not math.isfinite(z.sum()):
        return MEASUREMENT_NOT_FINITE, 0.0
    x_new, p_new, nu, nis = joseph_form(x, p, z, config.r)
    x[:] = x_new
    p[:] = p_new
    innovation[:] = nu
    return filter_propagate(config, u, x, p, f), nis


@compiled.jitable
def filter_propagate(config: FilterConfig, u: Array, x: Array, p: Array, f: Array) -> int:
    """The propagation of :func:`filter_step` from t to t + h, then the health test and P ← ½ (P + Pᵀ)
    (docs/design.md §4.2, §4.5, §4.6): no measurement.

    Parameters
    ----------
    config : the filter's :class:`FilterConfig` at this step's h.
    u : (15,) inputs at t in :data:`INPUT_NAMES` order (the true-model ones are used).
    x : (N,) state, p : (N, N) covariance (C order): advanced in place to t + h.
    f : (N, N) work array of F (cases 1, 2).

    Returns
    -------
    0, or the first defect found (:data:`TRANSITION_NOT_FINITE`, :data:`STATE_NOT_FINITE`, a
    :func:`~ginscal.components.estimation.kalman.covariance_health` code).
    """
    case, h = config.case, config.h
    n = 7 if case == 1 else 8
    m = n + N_SENSOR
    gauss_markov = config.gm_slots.shape[0] > 0
    accel_random_walk, gyro_random_walk = config.accel_random_walk, config.gyro_random_walk
    noise = accel_random_walk > 0.0 or gyro_random_walk > 0.0
    qd = np.zeros((n, n))
    if case == 3:
        theta = x[n:m].copy()
        for j in range(config.gm_slots.shape[0]):
            theta[config.gm_slots[j]] += x[m + j]
        dx, phi_sensor = exact_error_map(np.ascontiguousarray(u[REF_STATE:REF_STATE_END]), x[:n].copy(), theta,
                                         h, config.substeps, config.site)
        if not math.isfinite(phi_sensor.sum()):
            return TRANSITION_NOT_FINITE
        x[:n] = dx
        if noise and h > 0.0:
            qd = exact_process_noise(phi_sensor[:, n:], h, accel_random_walk, gyro_random_walk)
        if gauss_markov:
            phi_top = np.zeros((n, x.shape[0]))
            phi_top[:, :m] = phi_sensor
            with_gauss_markov_columns(phi_top, n, config.gm_slots)
        else:
            phi_top = phi_sensor
    else:
        ref = reference_of(config.site, u)
        phi_top = linear_transition(config, ref, f)
        x[:n] = matmul(phi_top, x)
        if noise:
            qc = process_noise_density(ref, case, accel_random_walk, gyro_random_walk)
            qd = van_loan_process_noise(np.ascontiguousarray(f[:n, :n]), qc, h, config.terms)
    if gauss_markov:
        x[m:] = config.gm_decay * x[m:]
    if not math.isfinite(x.sum()):
        return STATE_NOT_FINITE
    propagate_covariance(p, phi_top)
    if gauss_markov:
        gauss_markov_covariance(p, config.gm_decay, config.gm_variance)
    if noise:
        p[:n, :n] += qd
    status = covariance_health(p, config.starts, config.group_of)
    if status != COVARIANCE_HEALTHY:
        return status
    symmetrize(p)
    return 0


def filter_outputs(x: Array, p: Array, innovation: Array, nis: float, slots: OutputSlots,
                   out: Array) -> None:
    """Every output of the filter written into ``out`` at its slot (docs/design.md §4.7).

    A pure function over arrays, compiled as is into the filter's one output
    call per step (:func:`ginscal.components.estimation.filters.filter_outputs_kernel`).
    σ = √max(diag P, 0) (a round-off negative variance gives σ 0);
    correlations by :func:`~ginscal.components.estimation.kalman.correlation_coefficients`.

    Parameters
    ----------
    x : (N,) state; p : (N, N) covariance; innovation : (4,) last innovation; nis : last NIS.
    slots : the :class:`OutputSlots` (est_/sigma_ of the first K states: the Gauss–Markov states after
        them have none).
    out : (n_outputs,) written at those slots; the others (the states a case lacks) are left as they are.
    """
    k = slots.est.shape[0]
    out[slots.est] = x[:k]
    out[slots.sigma] = np.sqrt(np.maximum(np.diag(p)[:k], 0.0))
    out[slots.innovation] = innovation
    out[slots.nis] = nis
    out[slots.corr] = correlation_coefficients(p, slots.corr_rows, slots.corr_cols)


def filter_outputs_loops(x: Array, p: Array, innovation: Array, nis: float, slots: OutputSlots, out: Array) -> None:
    """:func:`filter_outputs` slot by slot (no index arrays gathered); σ of a NaN variance is NaN, as the
    reference's ``np.maximum`` gives."""
    for i in range(slots.est.shape[0]):
        out[slots.est[i]] = x[i]
        variance = p[i, i]
        out[slots.sigma[i]] = math.sqrt(0.0 if variance < 0.0 else variance)
    for i in range(innovation.shape[0]):
        out[slots.innovation[i]] = innovation[i]
    out[slots.nis] = nis
    corr = correlation_coefficients(p, slots.corr_rows, slots.corr_cols)
    for i in range(corr.shape[0]):
        out[slots.corr[i]] = corr[i]


compiled.compiled_as(filter_outputs, {(1, 2, 1, 0, 0, 1): filter_outputs_loops})


@compiled.jitable
def filter_record(config: FilterConfig, inputs: Array, x: Array, p: Array, f: Array,
                  innovation: Array, slots: OutputSlots, out: Array) -> tuple[int, int, float]:
    """The filter over a whole record: :func:`filter_step` with ``inputs[k]``, then :func:`filter_outputs`
    into ``out[k + 1]``, for k = 0 … steps − 1 (docs/design.md §4, §5).

    The calls a stepping master makes, in one loop (compiled as
    :func:`ginscal.components.estimation.filters.filter_record_kernel`); it stops at the first
    step whose status is not 0.

    Parameters
    ----------
    inputs : (steps, 15) the inputs at t_k; out : (steps + 1, n_outputs), rows 1 … written (row 0 and the
        slots :func:`filter_outputs` leaves are the caller's).
    The others as :func:`filter_step` and :func:`filter_outputs`; x, p, innovation are advanced in place.

    Returns
    -------
    steps done, the status of the last step (0 if all were done), the NIS of the last step.
    """
    nis = 0.0
    for k in range(inputs.shape[0]):
        status, nis = filter_step(config, inputs[k], x, p, f, innovation)
        if status != 0:
            return k, status, nis
        filter_outputs(x, p, innovation, nis, slots, out[k + 1])
    return inputs.shape[0], 0, nis


# --- compiled kernels: the filter's calls per step and per record (docs/design.md §4, §5) ---------------

def plain_config(config: FilterConfig) -> tuple[Any, ...]:
    """``config`` as the per-step kernel takes it: a plain tuple, its site (a
    :class:`~..physics.ins.SiteTuple`) a plain tuple too; :func:`named_config` names it again.

    numba's dispatcher types a plain tuple of arrays and numbers in C, and a NamedTuple in Python:
    1.0 against 4.5 µs a call (measured), a call per filter step.
    """
    site = config.site
    return (*config[:6], (site.latitude, site.longitude, site.height, site.gravity, site.earth_rate), *config[7:])


@compiled.jitable
def named_config(values: tuple[Any, ...]) -> FilterConfig:
    """The :class:`FilterConfig` of :func:`plain_config`'s ``values``."""
    v = values
    return FilterConfig(v[0], v[1], v[2], v[3], v[4], v[5], SiteTuple(*v[6]), v[7], v[8], v[9], v[10], v[11], v[12],
                        v[13])


@compiled.jit
def filter_step_kernel(config: tuple[Any, ...], u: Array, x: Array, p: Array, f: Array,
                       innovation: Array) -> tuple[int, float]:
    """:func:`filter_step` compiled, ``config`` its :func:`plain_config`.

    The calibration filter's one call per communication step (update,
    propagation, health test; docs/design.md §4, §5).
    """
    return filter_step(named_config(config), u, x, p, f, innovation)


@compiled.jit
def filter_outputs_kernel(x: Array, p: Array, innovation: Array, nis: float, slots: tuple[Any, ...],
                          out: Array) -> None:
    """:func:`filter_outputs` compiled, ``slots`` the plain ``tuple(OutputSlots)`` (as :func:`plain_config`):
    the filter's one output call per step (docs/design.md §4.7)."""
    filter_outputs(x, p, innovation, nis, OutputSlots(*slots), out)


@compiled.jit
def filter_record_kernel(config: FilterConfig, inputs: Array, x: Array, p: Array, f: Array, innovation: Array,
                         slots: OutputSlots, out: Array) -> tuple[int, int, float]:
    """:func:`filter_record` compiled: a whole record of the calibration filter in one call
    (docs/design.md §4, §5)."""
    return filter_record(config, inputs, x, p, f, innovation, slots, out)
