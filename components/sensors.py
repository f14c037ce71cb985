"""Sensor error model of the gimballed platform, and velocity quantization.

docs/design.md §3, Table 1 of the paper. All values SI: gyro biases in rad/s,
mass-unbalance coefficients in rad/s per m/s² of specific force,
accelerometer biases in m/s², scale factors dimensionless.
"""
from __future__ import annotations

from dataclasses import astuple, dataclass, fields

import numpy as np

from .units import DEG_PER_HOUR, FOOT, STANDARD_GRAVITY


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

    def as_array(self) -> np.ndarray:
        """The coefficients in field order, shape (11,)."""
        return np.array(astuple(self))

    @classmethod
    def from_array(cls, values: np.ndarray) -> "SensorErrors":
        """Inverse of :meth:`as_array`."""
        return cls(*map(float, values))


SENSOR_ERROR_NAMES: tuple[str, ...] = tuple(f.name for f in fields(SensorErrors))
"""The 11 coefficient names, in state order."""

TABLE1_SIGMA = SensorErrors(
    gyro_bias_x=0.01 * DEG_PER_HOUR,
    gyro_bias_y=0.01 * DEG_PER_HOUR,
    gyro_bias_z=0.1 * DEG_PER_HOUR,
    mass_unbalance_ix=0.2 * DEG_PER_HOUR / STANDARD_GRAVITY,
    mass_unbalance_sx=0.2 * DEG_PER_HOUR / STANDARD_GRAVITY,
    mass_unbalance_iy=0.2 * DEG_PER_HOUR / STANDARD_GRAVITY,
    mass_unbalance_sy=0.2 * DEG_PER_HOUR / STANDARD_GRAVITY,
    accel_bias_x=100e-6 * STANDARD_GRAVITY,
    accel_bias_y=100e-6 * STANDARD_GRAVITY,
    accel_scale_x=3e-4,
    accel_scale_y=3e-4,
)
"""Table 1 of the paper: 1σ of each coefficient (SI)."""

VELOCITY_QUANTUM = 0.15 * FOOT
"""Velocity output quantum of the GINS: 0.15 ft/s [m/s] (docs/design.md §3)."""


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


def accelerometer_output(e: SensorErrors, fx: float, fy: float) -> tuple[float, float]:
    """Horizontal accelerometer outputs f̃ = f + B + K f [m/s²] (docs/design.md §3)."""
    return (fx + e.accel_bias_x + e.accel_scale_x * fx,
            fy + e.accel_bias_y + e.accel_scale_y * fy)


class VelocityQuantizer:
    """Seeded quantization noise of the velocity outputs (docs/design.md §3).

    Each output sample adds u ~ U[-quantum/2, quantum/2], independent per axis
    and per sample, drawn from ``numpy.random.Generator(PCG64(seed))`` in
    sample order (north then east). ``quantum = 0`` disables it.
    """

    def __init__(self, quantum: float, seed: int):
        self.quantum = float(quantum)
        self._rng = np.random.Generator(np.random.PCG64(int(seed)))

    def sample(self) -> tuple[float, float]:
        """The noise (u_N, u_E) [m/s] of the next output sample."""
        if self.quantum == 0.0:
            return (0.0, 0.0)
        u = self._rng.uniform(-0.5 * self.quantum, 0.5 * self.quantum, 2)
        return (float(u[0]), float(u[1]))

    def get_state(self) -> dict:
        """The generator state (JSON-serialisable)."""
        return self._rng.bit_generator.state

    def set_state(self, state: dict) -> None:
        """Restore a state from :meth:`get_state`."""
        self._rng.bit_generator.state = state
