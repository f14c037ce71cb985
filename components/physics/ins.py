"""One run of the gimballed INS at rest (docs/design.md §3).

The state is ``x = [L, l, V_N, V_E, q0, q1, q2, q3]`` (shape (8,)): the
navigation computer's latitude and longitude [rad], its velocity [m/s] and
the physical platform attitude q = q_p^n. Height is fixed at the site height;
the vertical channel is not mechanized. The same equations serve the GINS
(with sensor errors) and the true model (``SensorErrors()``, all zero).
"""
from __future__ import annotations

import math
from collections import namedtuple
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING, Callable, Mapping, NamedTuple, Sequence

import numpy as np

from .. import compiled
from ..compiled import Array
from ..linalg import matmul
from . import earth
from .sensors import SensorErrors, accelerometer_output, errors_tuple, gyro_drift
from .transform import azimuth_angle, tilt_angle

Stepper = Callable[[Array, float, int, Array, Array, Array], Array]
"""The type of :func:`stepper`'s function ``f(x, h, n_sub, site_values, error_values, out) -> out``."""
OutputWriter = Callable[[Array, Array, Array, bool, Array, Array], Array]
"""The type of :func:`output_writer`'s ``f(x, site_values, error_values, sensed_errors, noise, out) -> out``."""
Recorder = Callable[[Array, float, int, Array, Array, bool, Array, Array], None]
"""The type of :func:`recorder`'s ``f(x, h, n_sub, site_values, error_values, sensed_errors, noise, out)``."""

STATE_NAMES = ("latitude", "longitude", "v_north", "v_east", "q0", "q1", "q2", "q3")
"""Names of the INS state components, in order."""


@dataclass(frozen=True)
class Site:
    """The fixed test site: position, gravity and Earth rate there.

    Attributes
    ----------
    latitude, longitude : rad
    height : m
    gravity : normal gravity g(L0, h0) [m/s²]
    earth_rate : ω_in^n = [Ω cos L0, 0, −Ω sin L0] [rad/s] (vehicle at rest)
    """

    latitude: float
    longitude: float
    height: float
    gravity: float
    earth_rate: tuple[float, float, float]

    @classmethod
    def at(cls, latitude: float, longitude: float, height: float = 0.0) -> "Site":
        """The site at (L0 [rad], l0 [rad], h0 [m]) with WGS-84 gravity and rate."""
        return cls(latitude, longitude, height, earth.normal_gravity(latitude, height),
                   earth.earth_rate_ned(latitude))

    def as_array(self) -> Array:
        """[L0, l0, h0, g, ω_x, ω_y, ω_z], shape (7,): the site as the compiled step takes it."""
        return np.array([self.latitude, self.longitude, self.height, self.gravity, *self.earth_rate])

    @classmethod
    def from_array(cls, values: Array) -> "Site":
        """Inverse of :meth:`as_array`."""
        v = [float(a) for a in values]
        return cls(v[0], v[1], v[2], v[3], (v[4], v[5], v[6]))


@compiled.jitable
def torquing_command(lat: float, v_north: float, v_east: float, height: float) -> tuple[float, float, float]:
    """Platform torquing command ω_cmd in platform axes [rad/s] (docs/design.md §3).

    ω_cmd = [Ω cos L + V_E/(R_N+h), −V_N/(R_M+h), −Ω sin L − V_E tan L/(R_N+h)].
    """
    rn = earth.prime_vertical_radius(lat) + height
    rm = earth.meridian_radius(lat) + height
    return (earth.RATE * math.cos(lat) + v_east / rn,
            -v_north / rm,
            -earth.RATE * math.sin(lat) - v_east * math.tan(lat) / rn)


@compiled.jitable
def specific_force_platform(q: Array, gravity: float) -> tuple[float, float, float]:
    """Specific force at rest sensed in platform axes f^p = C(q)ᵀ [0, 0, −g] [m/s²].

    f_x = −g C31, f_y = −g C32, f_z = −g C33 (docs/design.md §3).
    """
    q0, q1, q2, q3 = q
    return (-gravity * 2.0 * (q1 * q3 - q0 * q2),
            -gravity * 2.0 * (q2 * q3 + q0 * q1),
            -gravity * (q0 * q0 - q1 * q1 - q2 * q2 + q3 * q3))


@compiled.jitable
def navigation_rates(lat: float, v_north: float, v_east: float, fx: float, fy: float,
                     height: float) -> tuple[float, float, float, float]:
    """Navigation computer rates (L̇, l̇, V̇_N, V̇_E) (docs/design.md §3).

    L̇ = V_N/(R_M+h), l̇ = V_E/((R_N+h) cos L),
    V̇_N = f̃_x − (2Ω sin L + V_E tan L/(R_N+h)) V_E,
    V̇_E = f̃_y + (2Ω sin L + V_E tan L/(R_N+h)) V_N,
    with f̃ the accelerometer outputs in platform (≈ computed) axes [m/s²].
    """
    rn = earth.prime_vertical_radius(lat) + height
    rm = earth.meridian_radius(lat) + height
    coriolis = 2.0 * earth.RATE * math.sin(lat) + v_east * math.tan(lat) / rn
    return (v_north / rm,
            v_east / (rn * math.cos(lat)),
            fx - coriolis * v_east,
            fy + coriolis * v_north)


@compiled.jitable
def ins_derivative(x: Array, site: Site, errors: SensorErrors) -> Array:
    """ẋ of the INS state (8,) at rest on ``site`` with ``errors`` (docs/design.md §3).

    The platform's inertial rate is ω_ip^p = ω_cmd + δω; q̇ = ½ q ⊗ [0, ω_ip^p]
    − ½ [0, ω_in^n] ⊗ q.
    """
    lat, _, vn, ve, q0, q1, q2, q3 = x
    fx, fy, _ = specific_force_platform(x[4:], site.gravity)
    ax, ay = accelerometer_output(errors, fx, fy)
    dlat, dlon, dvn, dve = navigation_rates(lat, vn, ve, ax, ay, site.height)
    cx, cy, cz = torquing_command(lat, vn, ve, site.height)
    ex, ey, ez = gyro_drift(errors, fx, fy)
    wx, wy, wz = cx + ex, cy + ey, cz + ez
    nx, ny, nz = site.earth_rate
    # ½ q ⊗ [0, w] − ½ [0, n] ⊗ q, expanded
    return np.array([
        dlat, dlon, dvn, dve,
        0.5 * (-q1 * (wx - nx) - q2 * (wy - ny) - q3 * (wz - nz)),
        0.5 * (q0 * (wx - nx) + q2 * (wz + nz) - q3 * (wy + ny)),
        0.5 * (q0 * (wy - ny) - q1 * (wz + nz) + q3 * (wx + nx)),
        0.5 * (q0 * (wz - nz) + q1 * (wy + ny) - q2 * (wx + nx)),
    ])


@compiled.jitable
def rk4_step(x: Array, h: float, site: Site, errors: SensorErrors) -> Array:
    """One classical Runge–Kutta step of :func:`ins_derivative`, then q renormalized.

    Parameters
    ----------
    x : (8,) state at t.
    h : step [s].

    Returns
    -------
    (8,) state at t + h.
    """
    k1 = ins_derivative(x, site, errors)
    k2 = ins_derivative(x + (0.5 * h) * k1, site, errors)
    k3 = ins_derivative(x + (0.5 * h) * k2, site, errors)
    k4 = ins_derivative(x + h * k3, site, errors)
    y = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    y[4:] /= math.sqrt(float(matmul(y[4:], y[4:])))
    return y


def step(x: Array, h: float, n_sub: int, site_values: Array, error_values: Array,
         out: Array | None = None) -> Array:
    """``n_sub`` :func:`rk4_step` steps of size h / n_sub, compiled where available.

    Runs :func:`ins_rk4` when numba is available,
    else :func:`reference_step` (see :func:`stepper`; a model can keep
    ``stepper()`` to skip this look-up every step).

    Parameters
    ----------
    x : (8,) float64 state at t (C-contiguous, writable: other layouts compile anew).
    h : communication step [s].
    n_sub : number of sub-steps (≥ 1).
    site_values : (7,) :meth:`Site.as_array`.
    error_values : (11,) :meth:`SensorErrors.as_array`.
    out : (8,) float64 for the result (may be ``x``), or None for a new array.

    Returns
    -------
    (8,) state at t + h (``out``).
    """
    return stepper()(x, float(h), int(n_sub), site_values, error_values, np.empty(8) if out is None else out)


def stepper() -> Stepper:
    """The INS step function ``f(x, h, n_sub, site_values, error_values, out) -> out`` of :func:`step`.

    The compiled kernel :func:`ins_rk4` when numba is available, else :func:`reference_step`.
    """
    return ins_rk4 if compiled.AVAILABLE else reference_step


def output_writer() -> OutputWriter:
    """The output function ``f(x, site_values, error_values, sensed_errors, noise, out)`` of :func:`outputs_into`.

    The compiled kernel :func:`ins_outputs` when numba is available, else :func:`reference_outputs`.
    """
    return ins_outputs if compiled.AVAILABLE else reference_outputs


def recorder() -> Recorder | None:
    """The compiled whole-record function :func:`ins_record` of :func:`record_into`, or None without numba.

    ``f(x, h, n_sub, site_values, error_values, sensed_errors, noise, out)`` (the record's length is that of
    ``noise``); without numba a model records step by step instead.
    """
    return ins_record if compiled.AVAILABLE else None


def reference_outputs(x: Array, site_values: Array, error_values: Array, sensed_errors: bool,
                      noise: Array, out: Array) -> Array:
    """:func:`outputs_into` with the site and errors as arrays, in numpy (the fallback)."""
    return outputs_into(x, float(site_values[3]), SensorErrors.from_array(error_values), sensed_errors, noise, out)


def reference_step(x: Array, h: float, n_sub: int, site_values: Array,
                   error_values: Array, out: Array) -> Array:
    """:func:`step` through :func:`rk4_step` in numpy (the fallback); warns once per process."""
    compiled.warn_fallback()
    site, errors = Site.from_array(site_values), SensorErrors.from_array(error_values)
    for _ in range(n_sub):
        x = rk4_step(x, h / n_sub, site, errors)
    out[:] = x
    return out


OUTPUT_COUNT = 13
"""The outputs of an INS model, in order: L, l, V_N, V_E, q0…q3, f_x, f_y, f_z, tilt, azimuth."""


@compiled.jitable
def outputs_into(x: Array, gravity: float, errors: SensorErrors, sensed_errors: bool, noise: Array,
                 out: Array) -> Array:
    """The outputs of an INS model at state x, written into ``out`` (docs/design.md §3).

    [L + u_L, l + u_l, V_N + u_N, V_E + u_E, q0, q1, q2, q3, f_x, f_y, f_z, tilt, azimuth]:
    the navigation outputs with their output noise u, the platform attitude,
    the specific force in platform axes (:func:`specific_force_platform`; with
    ``sensed_errors``, the horizontal components as the accelerometers give
    them, :func:`~ginscal.components.physics.sensors.accelerometer_output`), and the
    platform's tilt and azimuth (:func:`~ginscal.components.physics.transform.tilt_angle`,
    :func:`~ginscal.components.physics.transform.azimuth_angle`).

    Parameters
    ----------
    x : (8,) INS state; gravity : g at the site [m/s²].
    errors : the sensor errors (:class:`~ginscal.components.physics.sensors.SensorErrors` or the kernels' tuple).
    sensed_errors : whether the accelerometer errors apply (the GINS) or not (the true model).
    noise : (4,) output noise on (V_N, V_E, L, l) [m/s, m/s, rad, rad].
    out : (13,) written.

    Returns
    -------
    ``out``.
    """
    q = x[4:]
    fx, fy, fz = specific_force_platform(q, gravity)
    if sensed_errors:
        fx, fy = accelerometer_output(errors, fx, fy)
    out[0] = x[0] + noise[2]
    out[1] = x[1] + noise[3]
    out[2] = x[2] + noise[0]
    out[3] = x[3] + noise[1]
    for i in range(4, 8):
        out[i] = x[i]
    out[8] = fx
    out[9] = fy
    out[10] = fz
    out[11] = tilt_angle(q)
    out[12] = azimuth_angle(q)
    return out


@compiled.jitable
def record_into(x: Array, h: float, n_sub: int, site: Site, errors: SensorErrors, sensed_errors: bool,
                noise: Array, out: Array) -> None:
    """A whole record of an INS model: ``steps`` = len(noise) − 1 steps of h from x, the outputs at every point.

    Row k of ``out`` is :func:`outputs_into` at t_k = k h with ``noise[k]``
    of the trajectory of :func:`integrate` (each step ``n_sub`` :func:`rk4_step`
    of h / n_sub, as the model's communication step; docs/design.md §3, §5).
    No injection is applied (the caller splits the record at the injections).

    Parameters
    ----------
    x : (8,) state at t_0, overwritten with the state at t_steps.
    h : step [s]; n_sub : RK4 sub-steps per step (≥ 1).
    site : the test site (or the kernels' tuple); errors : the sensor errors (or the kernels' tuple).
    sensed_errors : as :func:`outputs_into`; noise : (steps + 1, 4) output noise (its rows set ``steps``).
    out : (steps + 1, 13) written.
    """
    steps = noise.shape[0] - 1
    states = integrate(x, h, steps, site, errors, n_sub)
    for k in range(steps + 1):
        outputs_into(states[k], site.gravity, errors, sensed_errors, noise[k], out[k])
    x[:] = states[steps]


def initial_state(site: Site, v_north: float, v_east: float) -> Array:
    """x(0): computed position at the site, the injected velocity, q = [1, 0, 0, 0]."""
    return np.array([site.latitude, site.longitude, v_north, v_east, 1.0, 0.0, 0.0, 0.0])


def substep_count(h: float, max_step: float) -> int:
    """Number of equal RK4 sub-steps of a communication step h [s] with none longer than ``max_step`` [s].

    max(1, ⌈h/max_step − 1e-9⌉), the rule of
    :class:`~ginscal.components.models.platform.InsModel` and of the case-3 filter (the 1e-9 keeps
    h = k·max_step at k sub-steps despite round-off).
    """
    return max(1, math.ceil(h / max_step - 1e-9))


@compiled.jitable
def integrate(x0: Array, h: float, steps: int, site: Site, errors: SensorErrors,
              substeps: int = 1) -> Array:
    """The trajectory of ``steps`` RK4 steps of size h (``substeps`` each).

    A pure function, compiled as is (``site`` and ``errors`` then the kernels' tuples):
    :func:`ginscal.components.physics.ins.ins_run` and :func:`record_into`.

    Returns
    -------
    (steps + 1, 8) states at t = 0, h, …, steps·h.
    """
    out = np.empty((steps + 1, 8))
    out[0] = x = np.asarray(x0, dtype=np.float64)
    for k in range(steps):
        for _ in range(substeps):
            x = rk4_step(x, h / substeps, site, errors)
        out[k + 1] = x
    return out


INJECTION_SLOTS = 4
"""Number of velocity-error injection slots of GinsPlatform and TrueModel (docs/design.md §3)."""
INJECTION_SLOT_NAMES = tuple((f"injection{k}_time", f"injection{k}_v_north", f"injection{k}_v_east")
                             for k in range(1, INJECTION_SLOTS + 1))
"""Parameter names (time [s], north and east increment [m/s]) of slot k = 1 … 4, in slot order."""
INJECTION_TOLERANCE = 1e-9
"""An injection at time τ is due at the first communication point t with t ≥ τ − this [s]."""


class Injection(NamedTuple):
    """One velocity-error injection: at ``time`` [s] after the start, V_N += ``v_north``, V_E += ``v_east`` [m/s]."""

    time: float
    v_north: float
    v_east: float


def injection_schedule(parameters: Mapping[str, float]) -> tuple[Injection, ...]:
    """The injection schedule of a GinsPlatform or TrueModel parameter set (docs/design.md §3).

    Reads the slots :data:`INJECTION_SLOT_NAMES` (a slot absent from
    ``parameters`` is its default, 0); ``v0_north``/``v0_east`` are not part
    of it (they are the initial state, :func:`initial_state`).

    Returns
    -------
    The non-zero slots as :class:`Injection`, sorted by time (slots of equal
    time in slot order).

    Raises
    ------
    ValueError
        naming the first slot whose time is negative or not finite, or whose
        increment is not finite.
    """
    schedule = []
    for names in INJECTION_SLOT_NAMES:
        time, v_north, v_east = (float(parameters.get(name, 0.0)) for name in names)
        if not (math.isfinite(time) and time >= 0.0):
            raise ValueError(f"{names[0]} must be a finite time >= 0 s, got {time}")
        for name, value in zip(names[1:], (v_north, v_east)):
            if not math.isfinite(value):
                raise ValueError(f"{name} must be a finite velocity in m/s, got {value}")
        if v_north != 0.0 or v_east != 0.0:
            schedule.append(Injection(time, v_north, v_east))
    return tuple(sorted(schedule, key=lambda injection: injection.time))


def due_injections(schedule: tuple[Injection, ...], t_previous: float | None,
                   t_now: float) -> tuple[Injection, ...]:
    """The injections applied at the communication point ``t_now`` (docs/design.md §3).

    An injection at time τ applies at the first point at or after it:
    t_previous < τ − :data:`INJECTION_TOLERANCE` ≤ t_now, with
    ``t_previous`` the previous communication point, or None at the first
    point of the run (then every injection with τ − tolerance ≤ t_now, i.e.
    those at τ = 0 for t_now = 0). Times are measured from the start of the
    run [s].
    """
    return tuple(i for i in schedule
                 if (t_previous is None or t_previous < i.time - INJECTION_TOLERANCE)
                 and i.time - INJECTION_TOLERANCE <= t_now)


def apply_injections(x: Array, schedule: tuple[Injection, ...], t_previous: float | None,
                     t_now: float) -> Array:
    """The INS state (8,) at ``t_now`` after the injections due there (docs/design.md §3).

    V_N += Δ_N, V_E += Δ_E for each of :func:`due_injections`, in schedule
    order; the rest of x is unchanged. Returns ``x`` itself if none is due,
    else a new array.
    """
    due = due_injections(schedule, t_previous, t_now)
    if not due:
        return x
    y = np.array(x, dtype=float)
    for injection in due:
        y[2] += injection.v_north
        y[3] += injection.v_east
    return y


# --- compiled kernels: one call per step or per record (docs/design.md §3, §5) -----------------------

if TYPE_CHECKING:  # the type checker reads the tuple as the class it mirrors: the same fields, in the same order
    SiteTuple = Site
else:
    SiteTuple = namedtuple("SiteTuple", [f.name for f in fields(Site)])  # fields from Site
""":class:`Site` as compiled code reads it (same attribute names; typed as :class:`Site`)."""


@compiled.jitable
def site_tuple(values: Array | Sequence[float]) -> Site:
    """The :class:`SiteTuple` of ``values`` (7,) = :meth:`Site.as_array` (an array or its list)."""
    return SiteTuple(values[0], values[1], values[2], values[3], (values[4], values[5], values[6]))


@compiled.jit
def ins_rk4(x: Array, h: float, n_sub: int, site_values: Array, error_values: Array, out: Array) -> Array:
    """``n_sub`` steps of :func:`rk4_step` of size h / n_sub, compiled (docs/design.md §3).

    Parameters
    ----------
    x : (8,) float64 INS state at t.
    h : communication step [s] (float).
    n_sub : number of RK4 sub-steps (int ≥ 1).
    site_values : (7,) float64, :meth:`Site.as_array`.
    error_values : (11,) float64, :meth:`~.sensors.SensorErrors.as_array`.
    out : (8,) float64, written with the state at t + h (may be ``x`` itself).

    Returns
    -------
    ``out``.
    """
    site = site_tuple(site_values)
    errors = errors_tuple(error_values)
    y = x
    for _ in range(n_sub):
        y = rk4_step(y, h / n_sub, site, errors)
    out[:] = y
    return out


@compiled.jit
def ins_outputs(x: Array, site_values: Array, error_values: Array, sensed_errors: bool, noise: Array,
                out: Array) -> Array:
    """:func:`outputs_into` compiled: an INS model's 13 outputs at state x (docs/design.md §3).

    Parameters
    ----------
    x : (8,) state; site_values : (7,) :meth:`Site.as_array`; error_values : (11,) sensor errors.
    sensed_errors : bool, the accelerometer errors apply; noise : (4,) output noise; out : (13,) written.

    Returns
    -------
    ``out``.
    """
    return outputs_into(x, site_values[3], errors_tuple(error_values), sensed_errors, noise, out)


@compiled.jit
def ins_record(x: Array, h: float, n_sub: int, site_values: Array, error_values: Array, sensed_errors: bool,
               noise: Array, out: Array) -> None:
    """:func:`record_into` compiled: a whole record of an INS model in one call (docs/design.md §3, §5).

    Parameters
    ----------
    x : (8,) state at t_0, overwritten with the state at t_steps; h : step [s]; n_sub : sub-steps.
    site_values : (7,); error_values : (11,); sensed_errors : bool.
    noise : (steps + 1, 4) output noise (its rows set ``steps``); out : (steps + 1, 13) written.
    """
    record_into(x, h, n_sub, site_tuple(site_values), errors_tuple(error_values), sensed_errors, noise, out)


@compiled.jit
def ins_run(x0: Array, h: float, steps: int, n_sub: int, site_values: Array, error_values: Array,
            x: Array) -> None:
    """:func:`integrate` compiled: ``steps`` × ``n_sub`` :func:`rk4_step` in one call (docs/design.md §3).

    Parameters
    ----------
    x0 : (8,) float64 initial state; h : communication step [s]; steps : N; n_sub : RK4 sub-steps per step.
    site_values : (7,) :meth:`Site.as_array`; error_values : (11,) :meth:`~.sensors.SensorErrors.as_array`.
    x : (N+1, 8) float64, written with the states at t = 0, h, …, N h.
    """
    x[:] = integrate(x0, h, steps, site_tuple(site_values), errors_tuple(error_values), n_sub)
