"""The platform's declared parameters: test site, velocity-error injections, sensor errors, noise (docs/design.md §3).

Declared once here; the GinsPlatform and the TrueModel
(:mod:`ginscal.components.models.platform`) and the estimators take them by
the same names, so that one scenario value sets the simulation and the
estimators together. Defaults are the paper's test: 36.4° N, 127.4° E,
h = 0, −1500 ft/s injected on the east channel.
"""
from __future__ import annotations

import math

from ..units import si_value
from ..variables import POSITIVE, parameter
from . import ins
from .sensors import (
    POSITION_QUANTUM,
    QUANTIZATION_DITHER,
    QUANTIZATION_MODES,
    SENSOR_ERROR_NAMES,
    VELOCITY_QUANTUM,
)

PAPER_LATITUDE = si_value("36.4", "deg")
PAPER_LONGITUDE = si_value("127.4", "deg")
PAPER_V0_EAST = si_value("-1500", "ft/s")

SITE_PARAMETERS = (
    parameter("latitude0", "rad", "Latitude of the test site (geodetic, WGS-84)", PAPER_LATITUDE, "deg",
              min=-math.pi / 2, max=math.pi / 2),
    parameter("longitude0", "rad", "Longitude of the test site", PAPER_LONGITUDE, "deg",
              min=-math.pi, max=2 * math.pi),
    parameter("height0", "m", "Height of the test site above the ellipsoid", 0.0, "ft"),
)
INJECTION_PARAMETERS = (
    parameter("v0_north", "m/s", "Velocity error injected into the north channel at t = 0", 0.0, "ft/s"),
    parameter("v0_east", "m/s", "Velocity error injected into the east channel at t = 0", PAPER_V0_EAST, "ft/s"),
    *(declaration
      for k, (time, north, east) in enumerate(ins.INJECTION_SLOT_NAMES, start=1)
      for declaration in (
          parameter(time, "s", f"Time of velocity-error injection {k} after the start of the run; "
                    "applied at the first communication point at or after it", 0.0, min=0.0),
          parameter(north, "m/s", f"North velocity error added at injection {k} (0: slot unused)", 0.0, "ft/s"),
          parameter(east, "m/s", f"East velocity error added at injection {k} (0: slot unused)", 0.0, "ft/s"))),
    parameter("max_step", "s", "Largest RK4 step; a longer communication step is sub-stepped", 1.0, min=POSITIVE),
)
"""The velocity-error injections (v0 and the slots of :data:`~ginscal.components.physics.ins.INJECTION_SLOT_NAMES`)
and the integration step, the same on GinsPlatform and TrueModel so that one scenario value sets both
(docs/design.md §3)."""

_SENSOR_DOC = {
    "gyro_bias_x": ("rad/s", "deg/h", "Bias of the x (north) gyro"),
    "gyro_bias_y": ("rad/s", "deg/h", "Bias of the y (east) gyro"),
    "gyro_bias_z": ("rad/s", "deg/h", "Bias of the z (vertical) gyro"),
    "mass_unbalance_ix": ("rad.s/m", "deg/h/g", "x gyro drift per specific force along its input axis (f_x)"),
    "mass_unbalance_sx": ("rad.s/m", "deg/h/g", "x gyro drift per specific force along its spin axis (f_y)"),
    "mass_unbalance_iy": ("rad.s/m", "deg/h/g", "y gyro drift per specific force along its input axis (f_y)"),
    "mass_unbalance_sy": ("rad.s/m", "deg/h/g", "y gyro drift per specific force along its spin axis (f_x)"),
    "accel_bias_x": ("m/s2", "µg", "Bias of the x (north) accelerometer"),
    "accel_bias_y": ("m/s2", "µg", "Bias of the y (east) accelerometer"),
    "accel_scale_x": ("1", "ppm", "Scale-factor error of the x accelerometer"),
    "accel_scale_y": ("1", "ppm", "Scale-factor error of the y accelerometer"),
}
"""SI unit, display unit and meaning of each sensor error coefficient."""

SENSOR_PARAMETERS = tuple(
    parameter(name, _SENSOR_DOC[name][0], _SENSOR_DOC[name][2], 0.0, _SENSOR_DOC[name][1])
    for name in SENSOR_ERROR_NAMES)


NOISE_PARAMETERS = (
    parameter("velocity_quantum", "m/s",
              "Velocity output quantum; v_north and v_east carry uniform noise of this width (0 disables)",
              VELOCITY_QUANTUM, "ft/s", min=0.0),
    parameter("position_quantum", "rad",
              "Position output quantum; latitude and longitude carry uniform noise of this width (0 disables)",
              POSITION_QUANTUM, "arcsec", min=0.0),
    parameter("gyro_random_walk", "rad/s0.5",
              "Gyro white noise (angle random walk) on each of the x, y, z gyro rates (0 disables)",
              0.0, "deg/√h", min=0.0),
    parameter("accel_random_walk", "m/s1.5",
              "Accelerometer white noise (velocity random walk) on the x and y accelerometers (0 disables)",
              0.0, "µg/√Hz", min=0.0),
    parameter("gyro_bias_instability", "rad/s",
              "Gyro bias instability: stationary 1 sigma of a first-order Gauss-Markov process added to each of "
              "the x, y, z gyro biases (0 disables)", 0.0, "deg/h", min=0.0),
    parameter("gyro_bias_correlation_time", "s",
              "Correlation time of the gyro bias instability (Gauss-Markov tau)", 3600.0, min=POSITIVE),
    parameter("accel_bias_instability", "m/s2",
              "Accelerometer bias instability: stationary 1 sigma of a first-order Gauss-Markov process added "
              "to each of the x, y accelerometer biases (0 disables)", 0.0, "µg", min=0.0),
    parameter("accel_bias_correlation_time", "s",
              "Correlation time of the accelerometer bias instability (Gauss-Markov tau)", 3600.0, min=POSITIVE),
    parameter("quantization_mode", "1",
              "Output quantization of latitude, longitude, v_north and v_east: 0 dither (uniform noise of one "
              "quantum added, the default), 1 round (q round(x/q)), 2 floor (q floor(x/q), mean -q/2)",
              QUANTIZATION_DITHER, type="Integer", min=0, max=len(QUANTIZATION_MODES) - 1,
              choices=QUANTIZATION_MODES),
)
"""The GINS's noise: output quantization, sensor white noise and bias instability (docs/design.md §3)."""

NOISE_NAMES: tuple[str, ...] = tuple(v.name for v in NOISE_PARAMETERS)
"""The names of :data:`NOISE_PARAMETERS`: the field names of :class:`~.sensors.NoiseModel` (a test checks it)."""


FEATURED_BY_INJECTION = {
    **{name: ("gyro_bias_x", "accel_bias_y")
       for name in ("v0_east", *(east for _, _, east in ins.INJECTION_SLOT_NAMES))},
    **{name: ("gyro_bias_y", "accel_bias_x")
       for name in ("v0_north", *(north for _, north, _ in ins.INJECTION_SLOT_NAMES))},
}
"""Injection parameter → the sensor errors an injection on that axis features (the paper's Fig. 1 and 2
for the east axis: the north gyro bias and the east accelerometer bias; for the north axis the
analogous east gyro and north accelerometer biases), for :attr:`Model.featured`."""


