"""Sensor error model of the gimballed platform, sensor white noise and output quantization.

docs/design.md §3, Table 1 of the paper. All values SI: gyro biases in rad/s,
mass-unbalance coefficients in rad/s per m/s² of specific force,
accelerometer biases in m/s², scale factors dimensionless, random walks
in rad/√s and m/s/√s, quanta in the unit of their output.
"""
from __future__ import annotations

import math
from collections import namedtuple
from dataclasses import dataclass, fields, replace
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any, NamedTuple, Self, cast

import numpy as np

from .. import compiled
from ..compiled import Array
from ..units import si_value


@dataclass(frozen=True)
class SensorErrors:
    """The 11 random-constant sensor error coefficients (SI).

    The field names are the GinsPlatform parameter names.
    """

    gyro_bias_x: float = 0.0
    gyro_bias_y: float = 0.0
    gyro_bias_z: float = 0.0
    mass_unbalance_ix: float = 0.0
    mass_unbalance_sx: float = 0.0
    mass_unbalance_iy: float = 0.0
    mass_unbalance_sy: float = 0.0
    accel_bias_x: float = 0.0
    accel_bias_y: float = 0.0
    accel_scale_x: float = 0.0
    accel_scale_y: float = 0.0

    def as_array(self) -> Array:
        """The coefficients in field order, shape (11,) (read field by field: ``dataclasses.astuple``
        deep-copies, 40 µs a call, and the GINS with sensor noise calls this every RK4 sub-step)."""
        return np.array([getattr(self, name) for name in SENSOR_ERROR_NAMES])

    @classmethod
    def from_array(cls, values: Array) -> "SensorErrors":
        """Inverse of :meth:`as_array`."""
        return cls(*map(float, values))


def errors_from_array(values: Array) -> SensorErrors:
    """:meth:`SensorErrors.from_array` as a function (compiled code gets the kernels' tuple of the same fields)."""
    return SensorErrors.from_array(values)


SENSOR_ERROR_NAMES: tuple[str, ...] = tuple(f.name for f in fields(SensorErrors))
"""The 11 coefficient names, in state order."""

if TYPE_CHECKING:  # the type checker reads the tuple as the class it mirrors: the same fields, in the same order
    ErrorsTuple = SensorErrors
else:
    ErrorsTuple = namedtuple("ErrorsTuple", SENSOR_ERROR_NAMES)  # fields from the declaration
""":class:`SensorErrors` as compiled code reads it (same attribute names; typed as :class:`SensorErrors`)."""


@compiled.jitable
def errors_tuple(values: Array) -> SensorErrors:
    """The :class:`ErrorsTuple` of ``values`` (11,) = :meth:`SensorErrors.as_array`."""
    return ErrorsTuple(values[0], values[1], values[2], values[3], values[4], values[5],
                       values[6], values[7], values[8], values[9], values[10])


def _errors_of_values(values: Array) -> SensorErrors:
    """What compiled code runs for :func:`errors_from_array`: the :class:`ErrorsTuple`."""
    return errors_tuple(values)


compiled.compiled_as(errors_from_array, {(1,): _errors_of_values})

SHORT_PREFIXES: dict[str, str] = {"gyro_bias_": "b_g", "mass_unbalance_": "m_", "accel_bias_": "b_a",
                                  "accel_scale_": "K_a"}
"""Short symbol of each kind of coefficient: name prefix -> symbol prefix (the axis suffix is kept):
gyro_bias_x -> b_gx, mass_unbalance_ix -> m_ix, accel_bias_x -> b_ax, accel_scale_x -> K_ax."""


def short_name(name: str) -> str:
    """The short symbol of sensor error ``name`` (:data:`SHORT_PREFIXES`), e.g. ``b_gx``; other names unchanged."""
    prefix = next((p for p in SHORT_PREFIXES if name.startswith(p)), None)
    return name if prefix is None else SHORT_PREFIXES[prefix] + name.removeprefix(prefix)


SENSOR_ERROR_SHORT_NAMES: tuple[str, ...] = tuple(short_name(n) for n in SENSOR_ERROR_NAMES)
"""The short symbols of the 11 coefficients, in state order (plot titles)."""

CORRELATION_PAIRS: tuple[tuple[int, int], ...] = tuple(
    (i, j) for i in range(len(SENSOR_ERROR_NAMES)) for j in range(i + 1, len(SENSOR_ERROR_NAMES)))
"""Index pairs (i < j) of the 55 correlations between the 11 sensor errors, row by row."""

CORRELATION_NAMES: tuple[str, ...] = tuple(
    f"corr_{SENSOR_ERROR_NAMES[i]}__{SENSOR_ERROR_NAMES[j]}" for i, j in CORRELATION_PAIRS)
"""Output names of those correlations, ``corr_<a>__<b>``: with ``sigma_<a>`` they give an estimator's
full 11 × 11 covariance, which the 11-dimensional NEES needs (docs/design.md §6)."""


TABLE1_SIGMA = SensorErrors(
    gyro_bias_x=si_value("0.01", "deg/h"),
    gyro_bias_y=si_value("0.01", "deg/h"),
    gyro_bias_z=si_value("0.1", "deg/h"),
    mass_unbalance_ix=si_value("0.2", "deg/h/g"),
    mass_unbalance_sx=si_value("0.2", "deg/h/g"),
    mass_unbalance_iy=si_value("0.2", "deg/h/g"),
    mass_unbalance_sy=si_value("0.2", "deg/h/g"),
    accel_bias_x=si_value("100", "µg"),
    accel_bias_y=si_value("100", "µg"),
    accel_scale_x=si_value("300", "ppm"),
    accel_scale_y=si_value("300", "ppm"),
)
"""Table 1 of the paper: 1σ of each coefficient (SI), the decimal values of the paper in its units."""

VELOCITY_QUANTUM = si_value("0.15", "ft/s")
"""Velocity output quantum of the GINS: 0.15 ft/s [m/s] (docs/design.md §3)."""

POSITION_QUANTUM = 2.0 * math.pi / 2**32
"""Position output quantum of the GINS: a 32-bit binary angle, 2π/2³² [rad] (docs/design.md §3)."""


QUANTIZATION_MODES: tuple[str, ...] = ("dither", "round", "floor")
"""The output quantization modes, by their ``quantization_mode`` value (index), docs/design.md §3:
dither x + U(−q/2, q/2); round q·round(x/q); floor q·floor(x/q), whose error has mean −q/2.
All three have error variance q²/12 for a signal that moves many quanta per sample."""
QUANTIZATION_DITHER, QUANTIZATION_ROUND, QUANTIZATION_FLOOR = range(3)
"""``quantization_mode`` values of :data:`QUANTIZATION_MODES`."""


PROCESS_NOISE_SOURCES: dict[str, str] = {"ARW": "gyro_random_walk", "VRW": "accel_random_walk",
                                         "gyro BI": "gyro_bias_instability", "accel BI": "accel_bias_instability"}
"""The GINS's process noise (the sensors' noise, beside the output quantization): short name (angle and
velocity random walk, gyro and accelerometer bias instability) → its :class:`NoiseModel` field."""


class NoiseModel(NamedTuple):
    """Every noise of the GINS, SI, by the GinsPlatform's parameter names (docs/design.md §3).

    The estimators that model the noise (``estimation.posterior_bound``,
    ``estimation.smoother``) take this record, each through a subclass that
    orders the channels its own way (:meth:`channels`).

    Attributes
    ----------
    position_quantum : q_p [rad], latitude and longitude output quantum; R = q_p²/12.
    velocity_quantum : q_v [m/s], v_north and v_east output quantum; R = q_v²/12.
    gyro_random_walk : N_g [rad/√s], white noise on each of the three gyro rates (ARW; 0: none).
    accel_random_walk : N_a [m/s/√s], white noise on each horizontal accelerometer (VRW; 0: none).
    gyro_bias_instability : σ_b [rad/s], stationary σ of the Gauss–Markov gyro bias, each axis (0: none).
    gyro_bias_correlation_time : τ [s] of that process (> 0).
    accel_bias_instability : σ_b [m/s²] of the Gauss–Markov accelerometer bias, x and y (0: none).
    accel_bias_correlation_time : τ [s] (> 0).
    quantization_mode : index of :data:`QUANTIZATION_MODES` (0 dither, 1 round, 2 floor).
    """

    position_quantum: float = POSITION_QUANTUM
    velocity_quantum: float = VELOCITY_QUANTUM
    gyro_random_walk: float = 0.0
    accel_random_walk: float = 0.0
    gyro_bias_instability: float = 0.0
    gyro_bias_correlation_time: float = 3600.0
    accel_bias_instability: float = 0.0
    accel_bias_correlation_time: float = 3600.0
    quantization_mode: int = QUANTIZATION_DITHER

    def measurement_variance(self) -> Array:
        """(4,) diagonal of R = diag(q_p², q_p², q_v², q_v²)/12 [rad², rad², m²/s², m²/s²] (every mode)."""
        qp, qv = float(self.position_quantum), float(self.velocity_quantum)
        return cast(Array, np.array([qp * qp, qp * qp, qv * qv, qv * qv]) / 12.0)

    def measurement_mean(self) -> Array:
        """(4,) mean of the quantization error on (latitude, longitude, v_north, v_east) [rad, rad, m/s, m/s]:
        −q/2 for ``floor``, 0 for ``dither`` and ``round`` (docs/design.md §3)."""
        if int(self.quantization_mode) != QUANTIZATION_FLOOR:
            return np.zeros(4)
        qp, qv = float(self.position_quantum), float(self.velocity_quantum)
        return cast(Array, -0.5 * np.array([qp, qp, qv, qv]))

    def process_noise(self) -> dict[str, float]:
        """field → value [SI] of each non-zero process noise (:data:`PROCESS_NOISE_SOURCES`; empty: the output
        quantization only)."""
        return {name: float(getattr(self, name)) for name in PROCESS_NOISE_SOURCES.values()
                if getattr(self, name) > 0.0}

    @classmethod
    def of(cls, parameters: Mapping[str, Any]) -> Self:
        """The record of a parameter mapping that holds every field name (others ignored), SI."""
        values: dict[str, Any] = {name: (int(parameters[name]) if name == "quantization_mode"
                                        else float(parameters[name])) for name in cls._fields if name in parameters}
        return cls(**values)

    def channels(self, biases: Sequence[str]) -> tuple[Array, Array, Array]:
        """N, σ_b and τ of the channels acting on the sensor errors ``biases`` (``gyro_bias_*``, ``accel_bias_*``).

        Returns three arrays of len(biases): the white-noise density N [rad/√s or m/s/√s],
        the bias instability σ_b [rad/s or m/s²] and its correlation time τ [s].
        """
        gyro = np.array([b.startswith("gyro_bias_") for b in biases])
        return (np.where(gyro, self.gyro_random_walk, self.accel_random_walk).astype(float),
                np.where(gyro, self.gyro_bias_instability, self.accel_bias_instability).astype(float),
                np.where(gyro, self.gyro_bias_correlation_time, self.accel_bias_correlation_time).astype(float))


@compiled.jitable
def gyro_drift(e: SensorErrors, fx: float, fy: float) -> tuple[float, float, float]:
    """Gyro drift δω in platform axes [rad/s] (docs/design.md §3).

    δω_x = w_dx + m_ix f_x + m_sx f_y,
    δω_y = w_dy + m_iy f_y + m_sy f_x,
    δω_z = w_dz,
    with f the specific force in platform axes [m/s²].
    """
    return (e.gyro_bias_x + e.mass_unbalance_ix * fx + e.mass_unbalance_sx * fy,
            e.gyro_bias_y + e.mass_unbalance_iy * fy + e.mass_unbalance_sy * fx,
            e.gyro_bias_z)


@compiled.jitable
def accelerometer_output(e: SensorErrors, fx: float, fy: float) -> tuple[float, float]:
    """Horizontal accelerometer outputs f̃ = f + B + K f [m/s²] (docs/design.md §3)."""
    return (fx + e.accel_bias_x + e.accel_scale_x * fx,
            fy + e.accel_bias_y + e.accel_scale_y * fy)


def with_white_noise(e: SensorErrors, gyro_noise: Array, accel_noise: Array,
                     gyro_random_walk: float, accel_random_walk: float, h: float) -> SensorErrors:
    """The sensor errors over one integration step of h with white noise (docs/design.md §3).

    A white rate held constant over the step is added to the biases:

        w_d,i ← w_d,i + N_g n_i / √h   (i = x, y, z),
        B_j   ← B_j   + N_a ν_j / √h   (j = x, y),

    with n, ν independent standard normal draws, so that the angle and
    velocity increments the noise adds over the step have σ = N √h (angle
    and velocity random walk of N_g [rad/√s] and N_a [m/s/√s]).

    Parameters
    ----------
    e : the random-constant errors.
    gyro_noise : (3,) standard normal draws n for the x, y, z gyros.
    accel_noise : (2,) standard normal draws ν for the x, y accelerometers.
    gyro_random_walk, accel_random_walk : N_g [rad/√s], N_a [m/s/√s].
    h : step [s], > 0.
    """
    g = gyro_random_walk / np.sqrt(h) * np.asarray(gyro_noise, dtype=float)
    a = accel_random_walk / np.sqrt(h) * np.asarray(accel_noise, dtype=float)
    return with_bias_instability(e, g, a)   # the same addition to the five biases


def gauss_markov_coefficients(sigma: float, tau: float, h: float) -> tuple[float, float]:
    """The exact discretization of a first-order Gauss–Markov process over a step h (docs/design.md §3).

    ḃ = −b/τ + w (w white) with stationary variance σ², sampled every h:
    b_{k+1} = a b_k + w_k, a = exp(−h/τ), Var w_k = σ²(1 − a²), with
    1 − a² computed as −expm1(−2h/τ) (no cancellation when h ≪ τ): the
    solution of the linear SDE over h, exact for any h (the first-order
    Gauss–Markov process of R. G. Brown and P. Y. C. Hwang, *Introduction to
    Random Signals and Applied Kalman Filtering*, Wiley).

    Parameters
    ----------
    sigma : σ, stationary 1σ [the unit of b], ≥ 0.
    tau : τ, correlation time [s], > 0.
    h : step [s], > 0.

    Returns
    -------
    a : the one-step correlation exp(−h/τ) [1].
    sigma_w : the 1σ of the increment w, σ √(1 − a²) [the unit of b].
    """
    return math.exp(-h / tau), sigma * math.sqrt(-math.expm1(-2.0 * h / tau))


def gauss_markov_step(b: Array, a: float, sigma_w: float, draws: Array) -> Array:
    """b ← a b + σ_w n: one step of :func:`gauss_markov_coefficients`'s recursion, n standard normal draws.

    Parameters
    ----------
    b : (k,) the process at t [its unit].
    a, sigma_w : :func:`gauss_markov_coefficients` of the step.
    draws : (k,) standard normal n.

    Returns
    -------
    (k,) the process at t + h (a new array).
    """
    return cast(Array, a * np.asarray(b, dtype=float) + sigma_w * np.asarray(draws, dtype=float))


def with_bias_instability(e: SensorErrors, gyro_bias: Array, accel_bias: Array) -> SensorErrors:
    """The sensor errors with bias offsets added (docs/design.md §3).

    w_d,i ← w_d,i + b_g,i (i = x, y, z), B_j ← B_j + b_a,j (j = x, y): the bias
    instability, or the white rate of :func:`with_white_noise`, held constant over one RK4 sub-step.

    Parameters
    ----------
    e : the random-constant errors.
    gyro_bias : (3,) b_g [rad/s]; accel_bias : (2,) b_a [m/s²].
    """
    g, a = np.asarray(gyro_bias, dtype=float), np.asarray(accel_bias, dtype=float)
    return replace(e, gyro_bias_x=e.gyro_bias_x + float(g[0]), gyro_bias_y=e.gyro_bias_y + float(g[1]),
                   gyro_bias_z=e.gyro_bias_z + float(g[2]),
                   accel_bias_x=e.accel_bias_x + float(a[0]), accel_bias_y=e.accel_bias_y + float(a[1]))


def quantize(values: Array, quanta: Sequence[float] | Array, mode: int) -> Array:
    """Deterministic output quantization, in place (docs/design.md §3).

    Column i of ``values`` (its last axis) becomes q_i round(x/q_i) (``round``,
    numpy's round half to even) or q_i floor(x/q_i) (``floor``); a column with
    q_i = 0 is left exact, and ``dither`` (whose quantization is the added
    noise of :class:`OutputQuantizer`) leaves every column as it is. The same
    elementwise operations on a row or a block of rows give the same bits.

    Parameters
    ----------
    values : (..., k) outputs [their units], overwritten.
    quanta : (k,) quantum of each column [its unit], ≥ 0.
    mode : a :data:`QUANTIZATION_MODES` index.

    Returns
    -------
    ``values``.
    """
    if mode == QUANTIZATION_DITHER:
        return values
    operation = np.round if mode == QUANTIZATION_ROUND else np.floor
    for i, q in enumerate(quanta):
        if q > 0.0:
            values[..., i] = q * operation(values[..., i] / q)
    return values


def noise_generator(seed: int) -> np.random.Generator:
    """The one generator of a GINS's noise: ``Generator(PCG64(seed))``."""
    return np.random.Generator(np.random.PCG64(int(seed)))


class OutputQuantizer:
    """Seeded uniform quantization noise of a set of outputs (docs/design.md §3).

    Each output sample adds u_i ~ U[-q_i/2, q_i/2] to output i, independent
    per output and per sample, drawn from ``rng`` in output order. An output
    with q_i = 0 draws nothing, so the others' draws are those they would
    have without it (one ``uniform`` per sample over the outputs with q_i > 0).

    Parameters
    ----------
    quanta : (k,) quantum of each output [its unit], >= 0.
    rng : the generator (shared with the other noise of the same GINS).
    """

    def __init__(self, quanta: Sequence[float] | Array, rng: np.random.Generator) -> None:
        self.quanta = np.array(quanta, dtype=float)
        self._active = self.quanta > 0.0
        self._half = 0.5 * self.quanta[self._active]
        self._low, self._width = -self._half, 2.0 * self._half
        self._rng = rng

    def sample(self) -> Array:
        """The noise u (k,) of the next output sample.

        −q/2 + q r with r = ``rng.random()``: ``rng.uniform(−q/2, q/2)`` draw for draw
        (numpy's own formula, low + (high − low) r), without its argument handling.
        """
        u = np.zeros(len(self.quanta))
        if self._half.size:
            u[self._active] = self._low + self._width * self._rng.random(self._half.size)
        return u

    def samples(self, count: int) -> Array:
        """The noise (count, k) of the next ``count`` samples: :meth:`sample` ``count`` times, draw for draw.

        One ``rng.random((count, k_active))`` takes the same doubles from the
        stream, in the same order, as ``count`` calls of ``rng.random(k_active)``.
        """
        u = np.zeros((count, len(self.quanta)))
        if self._half.size:
            u[:, self._active] = self._low + self._width * self._rng.random((count, self._half.size))
        return u
