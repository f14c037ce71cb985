"""One step of the calibration Kalman filter, cases 1–3, as pure functions over arrays (docs/design.md §4).

:func:`filter_step` (update, propagation, health test), :func:`filter_outputs`
and :func:`filter_record` are the numpy reference; ``*_kernel`` are the same
functions compiled (the site as :meth:`~ginscal.components.physics.ins.Site.as_array`).
The model that runs them, and what each case does, is
:class:`~ginscal.components.models.calibration_filter.CalibrationFilterModel`.
"""
from __future__ import annotations

import math

import numpy as np

from .. import compiled
from ..linalg import matmul
from ..physics.error_model import (
    exact_error_map,
    exact_process_noise,
    process_noise_density,
    reference_point,
    system_matrix,
)
from ..physics.ins import site_tuple
from ..physics.transform import wrapped_difference
from .kalman import (
    COVARIANCE_HEALTHY,
    correlation_coefficients,
    covariance_health,
    joseph_form,
    propagate_covariance,
    symmetrize,
    transition_top,
    van_loan_process_noise,
)

MEASUREMENT_NOT_FINITE, TRANSITION_NOT_FINITE, STATE_NOT_FINITE = 101, 102, 103
"""Results of :func:`filter_step` besides the codes of :func:`~ginscal.components.estimation.kalman.covariance_health`."""


@compiled.jitable
def measurement(u: np.ndarray) -> np.ndarray:
    """z(t) = GINS − true (latitude, longitude, V_N, V_E) from the inputs (23,) in input order (docs/design.md §4)."""
    return np.array([u[0] - u[4], wrapped_difference(u[1] - u[5]), u[2] - u[6], u[3] - u[7]])


@compiled.jitable
def filter_step(case: int, u: np.ndarray, x: np.ndarray, p: np.ndarray, r: np.ndarray, h: float, terms: int,
                substeps: int, site, accel_random_walk: float, gyro_random_walk: float, f: np.ndarray,
                starts: np.ndarray, index: np.ndarray, innovation: np.ndarray) -> tuple[int, float]:
    """One step of the calibration filter: update with z(t), propagate to t + h (docs/design.md §4, §5).

    A pure function over arrays, compiled as is into the filter's one call per
    step (:func:`ginscal.components.estimation.filters.filter_step_kernel`). Update: Joseph
    form (:func:`~ginscal.components.estimation.kalman.joseph_form`). Propagation, cases
    1 and 2: Φ = expm(F h) by :func:`~ginscal.components.estimation.kalman.transition_top`
    with F at the true-model inputs at t, Q_d by van Loan; case 3: the exact
    step (:func:`~ginscal.components.physics.error_model.exact_error_map`) and
    :func:`~ginscal.components.physics.error_model.exact_process_noise`. Then the
    health test of P (:func:`~ginscal.components.estimation.kalman.covariance_health`)
    and P ← ½ (P + Pᵀ).

    Parameters
    ----------
    case : 1, 2 or 3; u : (23,) inputs at t in :meth:`CalibrationFilterModel.input_names` order.
    x : (N,) state, p : (N, N) covariance (C order), innovation : (4,): updated in place.
    r : (4, 4) R; h : step [s]; terms : Taylor terms (:func:`~ginscal.components.estimation.kalman.series_terms`);
    substeps : RK4 sub-steps of case 3; site : the test site (or the kernels' tuple of it).
    accel_random_walk, gyro_random_walk : N_a [m/s/√s], N_g [rad/√s].
    f : (N, N) work array of F (cases 1, 2; its sensor rows stay zero).
    starts, index : :func:`~ginscal.components.estimation.kalman.state_groups` of the state.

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
    z = measurement(u)
    if not math.isfinite(z.sum()):
        return MEASUREMENT_NOT_FINITE, 0.0
    x_new, p_new, nu, nis = joseph_form(x, p, z, r)
    x[:] = x_new
    p[:] = p_new
    innovation[:] = nu
    n = 7 if case == 1 else 8
    noise = accel_random_walk > 0.0 or gyro_random_walk > 0.0
    qd = np.zeros((n, n))
    if case == 3:
        dx, phi_top = exact_error_map(np.ascontiguousarray(u[4:12]), x[:n].copy(), x[n:].copy(), h, substeps,
                                      site)
        if not math.isfinite(phi_top.sum()):
            return TRANSITION_NOT_FINITE, nis
        x[:n] = dx
        if noise and h > 0.0:
            qd = exact_process_noise(phi_top[:, n:], h, accel_random_walk, gyro_random_walk)
    else:
        ref = reference_point(site, u[4], u[6], u[7], (u[8], u[9], u[10], u[11]), u[12], u[13])
        system_matrix(f, ref, case)
        phi_top = transition_top(f[:n], h, terms)
        x[:n] = matmul(phi_top, x)
        if noise:
            qc = process_noise_density(ref, case, accel_random_walk, gyro_random_walk)
            qd = van_loan_process_noise(np.ascontiguousarray(f[:n, :n]), qc, h, terms)
    if not math.isfinite(x.sum()):
        return STATE_NOT_FINITE, nis
    propagate_covariance(p, phi_top)
    if noise:
        p[:n, :n] += qd
    status = covariance_health(p, starts, index)
    if status != COVARIANCE_HEALTHY:
        return status, nis
    symmetrize(p)
    return 0, nis


@compiled.jitable
def filter_outputs(x: np.ndarray, p: np.ndarray, innovation: np.ndarray, nis: float, est_slots: np.ndarray,
                   sigma_slots: np.ndarray, innovation_slots: np.ndarray, nis_slot: int, corr_slots: np.ndarray,
                   corr_rows: np.ndarray, corr_cols: np.ndarray, out: np.ndarray) -> None:
    """Every output of the filter written into ``out`` at its slot (docs/design.md §4.7).

    A pure function over arrays, compiled as is into the filter's one output
    call per step (:func:`ginscal.components.estimation.filters.filter_outputs_kernel`).
    σ = √max(diag P, 0) (a round-off negative variance gives σ 0);
    correlations by :func:`~ginscal.components.estimation.kalman.correlation_coefficients`.

    Parameters
    ----------
    x : (N,) state; p : (N, N) covariance; innovation : (4,) last innovation; nis : last NIS.
    est_slots, sigma_slots : (N,) output index of est_/sigma_ of each state; innovation_slots : (4,);
    nis_slot : index of ``nis``; corr_slots : (K,) index of each correlation output, of the pair
    (corr_rows[k], corr_cols[k]) of states.
    out : (n_outputs,) written at those slots; the others (the states a case lacks) are left as they are.
    """
    out[est_slots] = x
    out[sigma_slots] = np.sqrt(np.maximum(np.diag(p), 0.0))
    out[innovation_slots] = innovation
    out[nis_slot] = nis
    out[corr_slots] = correlation_coefficients(p, corr_rows, corr_cols)


@compiled.jitable
def filter_record(case: int, inputs: np.ndarray, x: np.ndarray, p: np.ndarray, r: np.ndarray, h: float,
                  terms: int, substeps: int, site, accel_random_walk: float, gyro_random_walk: float,
                  f: np.ndarray, starts: np.ndarray, index: np.ndarray, innovation: np.ndarray,
                  est_slots: np.ndarray, sigma_slots: np.ndarray, innovation_slots: np.ndarray, nis_slot: int,
                  corr_slots: np.ndarray, corr_rows: np.ndarray, corr_cols: np.ndarray, out: np.ndarray
                  ) -> tuple[int, int, float]:
    """The filter over a whole record: :func:`filter_step` with ``inputs[k]``, then :func:`filter_outputs`
    into ``out[k + 1]``, for k = 0 … steps − 1 (docs/design.md §4, §5).

    The calls a stepping master makes, in one loop (compiled as
    :func:`ginscal.components.estimation.filters.filter_record_kernel`); it stops at the first
    step whose status is not 0.

    Parameters
    ----------
    inputs : (steps, 23) the inputs at t_k; out : (steps + 1, n_outputs), rows 1 … written (row 0 and the
        slots :func:`filter_outputs` leaves are the caller's).
    The others as :func:`filter_step` and :func:`filter_outputs`; x, p, innovation are advanced in place.

    Returns
    -------
    steps done, the status of the last step (0 if all were done), the NIS of the last step.
    """
    nis = 0.0
    for k in range(inputs.shape[0]):
        status, nis = filter_step(case, inputs[k], x, p, r, h, terms, substeps, site, accel_random_walk,
                                  gyro_random_walk, f, starts, index, innovation)
        if status != 0:
            return k, status, nis
        filter_outputs(x, p, innovation, nis, est_slots, sigma_slots, innovation_slots, nis_slot, corr_slots,
                       corr_rows, corr_cols, out[k + 1])
    return inputs.shape[0], 0, nis


# --- compiled kernels: the filter's calls per step and per record (docs/design.md §4, §5) ---------------

@compiled.jit
def filter_step_kernel(case, u, x, p, r, h, terms, substeps, site_values, accel_random_walk, gyro_random_walk, f,
                       starts, index, innovation):
    """:func:`filter_step` compiled, the site given as :meth:`~..physics.ins.Site.as_array` (7,).

    The calibration filter's one call per communication step (update,
    propagation, health test; docs/design.md §4, §5).
    """
    return filter_step(case, u, x, p, r, h, terms, substeps, site_tuple(site_values), accel_random_walk,
                       gyro_random_walk, f, starts, index, innovation)


@compiled.jit
def filter_outputs_kernel(x, p, innovation, nis, est_slots, sigma_slots, innovation_slots, nis_slot, corr_slots,
                          corr_rows, corr_cols, out):
    """:func:`filter_outputs` compiled: the filter's one output call per step (docs/design.md §4.7)."""
    filter_outputs(x, p, innovation, nis, est_slots, sigma_slots, innovation_slots, nis_slot, corr_slots,
                   corr_rows, corr_cols, out)


@compiled.jit
def filter_record_kernel(case, inputs, x, p, r, h, terms, substeps, site_values, accel_random_walk,
                         gyro_random_walk, f, starts, index, innovation, est_slots, sigma_slots, innovation_slots,
                         nis_slot, corr_slots, corr_rows, corr_cols, out):
    """:func:`filter_record` compiled, the site as :meth:`~..physics.ins.Site.as_array` (7,): a whole record of
    the calibration filter in one call (docs/design.md §4, §5)."""
    return filter_record(case, inputs, x, p, r, h, terms, substeps, site_tuple(site_values), accel_random_walk,
                         gyro_random_walk, f, starts, index, innovation, est_slots, sigma_slots, innovation_slots,
                         nis_slot, corr_slots, corr_rows, corr_cols, out)
