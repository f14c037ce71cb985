"""Compiled per-step kernels: the reference functions of this package, compiled by numba.

Each kernel is one compiled call per communication step that writes into a
preallocated output. It is built from the same reference functions the rest
of the package runs (made callable from compiled code by
:func:`.compiled.jitable`), so there is one copy of every equation; the
tests compare each kernel with its reference (``tests/test_kernels.py``).
Without numba (:data:`.compiled.AVAILABLE` false) the kernels are the plain
Python functions below, and the callers run the numpy reference instead.

Compiled code is cached by source content (:mod:`.compiled`); :func:`warm`
compiles every kernel for the argument types the models pass, so that no
compilation happens in a run (``ginscal build-fmus`` calls it).
"""
from __future__ import annotations

from collections import namedtuple
from dataclasses import fields

import numpy as np

from . import compiled, earth, error_model, filters, ins, ins_tangent, kalman, sensors, transform
from .linalg import matmul

for _f in (earth.meridian_radius, earth.prime_vertical_radius,
           earth.meridian_radius_derivative, earth.prime_vertical_radius_derivative,
           sensors.gyro_drift, sensors.accelerometer_output, transform.dcm_from_quat, transform.quat_rate_matrix,
           transform.half_quat_rate_matrix,
           ins.torquing_command, ins.specific_force_platform, ins.navigation_rates,
           ins.ins_derivative, ins.rk4_step, ins.integrate, transform.tilt_angle, transform.azimuth_angle,
           ins.outputs_into, ins.record_into,
           ins_tangent.jacobians_into, ins_tangent.normalization_jacobian,
           ins_tangent._stage_derivative, ins_tangent.rk4_tangent, ins_tangent.tangent_steps, ins_tangent.tangent_map,
           error_model.reference_point, error_model.rate_error_rows, error_model.navigation_rows,
           error_model.quaternion_kinematics_matrix, error_model.tilt_coupling,
           error_model.tuple_zeros, error_model.write_rows, error_model.system_matrix_euler,
           error_model.system_matrix_quaternion, error_model.system_matrix, error_model.process_noise_density,
           error_model.exact_error_map, error_model.exact_process_noise,
           kalman.expm_series, kalman.transition_top, kalman.van_loan_process_noise, kalman.propagate_covariance,
           kalman.joseph_form, kalman.group_maxima, kalman.covariance_health, kalman.symmetrize,
           kalman.correlation_coefficients, transform.wrapped_difference, filters.measurement,
           filters.filter_step, filters.filter_outputs, filters.filter_record):
    compiled.jitable(_f)

SiteTuple = namedtuple("SiteTuple", [f.name for f in fields(ins.Site)])
""":class:`~.ins.Site` as compiled code reads it (same attribute names)."""
ErrorsTuple = namedtuple("ErrorsTuple", sensors.SENSOR_ERROR_NAMES)
""":class:`~.sensors.SensorErrors` as compiled code reads it (same attribute names)."""


@compiled.jit
def site_tuple(values):
    """The :class:`SiteTuple` of ``values`` (7,) = :meth:`.ins.Site.as_array`."""
    return SiteTuple(values[0], values[1], values[2], values[3], (values[4], values[5], values[6]))


@compiled.jit
def errors_tuple(values):
    """The :class:`ErrorsTuple` of ``values`` (11,) = :meth:`.sensors.SensorErrors.as_array`."""
    return ErrorsTuple(values[0], values[1], values[2], values[3], values[4], values[5],
                       values[6], values[7], values[8], values[9], values[10])


if compiled.AVAILABLE:
    from numba.extending import overload

    @overload(sensors.errors_from_array)
    def _errors_from_array(values):
        """Compiled :func:`.sensors.errors_from_array`: the :class:`ErrorsTuple` of the values."""
        return lambda values: errors_tuple(values)


@compiled.jit
def ins_rk4(x, h, n_sub, site_values, error_values, out):
    """``n_sub`` steps of :func:`.ins.rk4_step` of size h / n_sub (docs/design.md §3).

    Parameters
    ----------
    x : (8,) float64 INS state at t.
    h : communication step [s] (float).
    n_sub : number of RK4 sub-steps (int ≥ 1).
    site_values : (7,) float64, :meth:`.ins.Site.as_array`.
    error_values : (11,) float64, :meth:`.sensors.SensorErrors.as_array`.
    out : (8,) float64, written with the state at t + h (may be ``x`` itself).

    Returns
    -------
    ``out``.
    """
    site = site_tuple(site_values)
    errors = errors_tuple(error_values)
    y = x
    for _ in range(n_sub):
        y = ins.rk4_step(y, h / n_sub, site, errors)
    out[:] = y
    return out


@compiled.jit
def ins_outputs(x, site_values, error_values, sensed_errors, noise, out):
    """:func:`.ins.outputs_into` compiled: an INS model's 13 outputs at state x (docs/design.md §3).

    Parameters
    ----------
    x : (8,) state; site_values : (7,) :meth:`.ins.Site.as_array`; error_values : (11,) sensor errors.
    sensed_errors : bool, the accelerometer errors apply; noise : (4,) output noise; out : (13,) written.

    Returns
    -------
    ``out``.
    """
    return ins.outputs_into(x, site_values[3], errors_tuple(error_values), sensed_errors, noise, out)


@compiled.jit
def ins_record(x, h, steps, n_sub, site_values, error_values, sensed_errors, noise, out):
    """:func:`.ins.record_into` compiled: a whole record of an INS model in one call (docs/design.md §3, §5).

    Parameters
    ----------
    x : (8,) state at t_0, overwritten with the state at t_steps; h : step [s]; steps; n_sub : sub-steps.
    site_values : (7,); error_values : (11,); sensed_errors : bool.
    noise : (steps + 1, 4) output noise; out : (steps + 1, 13) written.
    """
    ins.record_into(x, h, steps, n_sub, site_tuple(site_values), errors_tuple(error_values), sensed_errors,
                    noise, out)


@compiled.jit
def tangent_step(x, h, n_sub, site_values, theta, y, phi, gamma):
    """:func:`.ins_tangent.step_tangent` into preallocated arrays (docs/design.md §3, §4).

    Parameters
    ----------
    x : (8,) float64 state at t; h : communication step [s]; n_sub : RK4 sub-steps (≥ 1).
    site_values : (7,) :meth:`.ins.Site.as_array`; theta : (11,) sensor errors (SI).
    y : (8,), phi : (8, 8), gamma : (8, 11) float64, written with the state at t + h,
        ∂y/∂x and ∂y/∂θ.
    """
    yy, p, g = ins_tangent.tangent_steps(x, h, n_sub, site_tuple(site_values), errors_tuple(theta))
    y[:] = yy
    phi[:] = p
    gamma[:] = g


@compiled.jit
def sensitivity_run(h, steps, n_sub, site_values, theta, x, s):
    """The trajectory and sensitivities of :func:`.observability.sensitivities` in one call.

    x_{k+1}, Φ_k, G_k = :func:`.ins_tangent.step_tangent` (x_k), S_{k+1} = Φ_k S_k + G_k,
    from x_0 = x[0] and S_0 = s[0] as given (docs/design.md §4a, §4b).

    Parameters
    ----------
    h : step [s]; steps : N; n_sub : RK4 sub-steps per step.
    site_values : (7,); theta : (11,).
    x : (N+1, 8), s : (N+1, 8, 11) float64: rows 1 … N written from row 0.
    """
    site, errors = site_tuple(site_values), errors_tuple(theta)
    for k in range(steps):
        y, phi, gamma = ins_tangent.tangent_steps(x[k], h, n_sub, site, errors)
        x[k + 1] = y
        s[k + 1] = matmul(phi, s[k]) + gamma


@compiled.jit
def ins_run(x0, h, steps, n_sub, site_values, error_values, x):
    """:func:`.ins.integrate` compiled: ``steps`` × ``n_sub`` :func:`.ins.rk4_step` in one call (docs/design.md §3).

    Parameters
    ----------
    x0 : (8,) float64 initial state; h : communication step [s]; steps : N; n_sub : RK4 sub-steps per step.
    site_values : (7,) :meth:`.ins.Site.as_array`; error_values : (11,) :meth:`.sensors.SensorErrors.as_array`.
    x : (N+1, 8) float64, written with the states at t = 0, h, …, N h.
    """
    x[:] = ins.integrate(x0, h, steps, site_tuple(site_values), errors_tuple(error_values), n_sub)


@compiled.jit
def filter_step(case, u, x, p, r, h, terms, substeps, site_values, accel_random_walk, gyro_random_walk, f,
                starts, index, innovation):
    """:func:`.filters.filter_step` compiled, the site given as :meth:`.ins.Site.as_array` (7,).

    The calibration filter's one call per communication step (update,
    propagation, health test; docs/design.md §4, §5).
    """
    return filters.filter_step(case, u, x, p, r, h, terms, substeps, site_tuple(site_values), accel_random_walk,
                               gyro_random_walk, f, starts, index, innovation)


@compiled.jit
def filter_outputs(x, p, innovation, nis, est_slots, sigma_slots, innovation_slots, nis_slot, corr_slots, corr_rows,
                   corr_cols, out):
    """:func:`.filters.filter_outputs` compiled: the filter's one output call per step (docs/design.md §4.7)."""
    filters.filter_outputs(x, p, innovation, nis, est_slots, sigma_slots, innovation_slots, nis_slot, corr_slots,
                           corr_rows, corr_cols, out)


@compiled.jit
def filter_record(case, inputs, x, p, r, h, terms, substeps, site_values, accel_random_walk, gyro_random_walk, f,
                  starts, index, innovation, est_slots, sigma_slots, innovation_slots, nis_slot, corr_slots,
                  corr_rows, corr_cols, out):
    """:func:`.filters.filter_record` compiled, the site as :meth:`.ins.Site.as_array` (7,): a whole record of
    the calibration filter in one call (docs/design.md §4, §5)."""
    return filters.filter_record(case, inputs, x, p, r, h, terms, substeps, site_tuple(site_values),
                                 accel_random_walk, gyro_random_walk, f, starts, index, innovation, est_slots,
                                 sigma_slots, innovation_slots, nis_slot, corr_slots, corr_rows, corr_cols, out)


def warm() -> dict[str, int]:
    """Compile (or load from the cache) every kernel for the types the models pass.

    Returns
    -------
    kernel name → number of compiled signatures loaded from the cache
    (numba's dispatcher ``stats.cache_hits``; 0 when it was compiled now or
    numba is unavailable).
    """
    site = ins.Site.at(0.6, 2.2, 0.0)
    x = ins.initial_state(site, 0.0, -450.0)
    site_values, theta = site.as_array(), sensors.SensorErrors().as_array()
    ins_rk4(x, 1.0, 1, site_values, theta, np.empty(8))
    for sensed in (True, False):
        ins_outputs(x, site_values, theta, sensed, np.zeros(4), np.empty(ins.OUTPUT_COUNT))
        ins_record(x.copy(), 1.0, 2, 1, site_values, theta, sensed, np.zeros((3, 4)),
                   np.empty((3, ins.OUTPUT_COUNT)))
    tangent_step(x, 1.0, 1, site_values, theta, np.empty(8), np.empty((8, 8)), np.empty((8, 11)))
    sensitivity_run(1.0, 2, 1, site_values, theta, np.array([x, x, x]), np.zeros((3, 8, 11)))
    ins_run(x, 1.0, 2, 1, site_values, theta, np.empty((3, 8)))
    for case, noise in ((1, 0.0), (2, 0.0), (3, 0.0), (1, 1e-9), (3, 1e-9)):
        model = filters.CalibrationFilterModel({"case": case, "accel_random_walk": noise})
        model.do_step(0.0, 1.0)
        model.output_array()
        if case == 3:
            model.simulate(1.0, 1.0, 1, np.array([list(model.inputs.values())]))
    names = ("ins_rk4", "ins_run", "ins_outputs", "ins_record", "tangent_step", "sensitivity_run", "filter_step",
             "filter_outputs", "filter_record")
    if not compiled.AVAILABLE:
        return dict.fromkeys(names, 0)
    return {name: sum(globals()[name].stats.cache_hits.values()) for name in names}
