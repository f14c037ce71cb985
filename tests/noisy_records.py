"""The smoother tests' paper test and noise levels, and GINS outputs with sensor noise made step by step
here, independently of the GinsPlatform's code.

The smoother's tests use these records so that a convention shared by mistake between the GINS and the
estimators (the draw of a white-noise step, the Gauss–Markov discretization) would show as a failure.
"""
import math

import numpy as np

from ginscal.components.estimation.smoother import CHANNEL_SLOTS, NoiseModel
from ginscal.components.models.platform import TrueModelModel
from ginscal.components.physics import ins
from ginscal.components.physics.sensors import POSITION_QUANTUM, TABLE1_SIGMA, VELOCITY_QUANTUM

TRUE_MODEL = TrueModelModel()                         # the paper's site and −1500 ft/s east injection
SITE, X0 = TRUE_MODEL.site, TRUE_MODEL.x.copy()
PRIOR = TABLE1_SIGMA.as_array()
ARW = 0.001 * math.pi / 180.0 / 60.0                  # navigation grade: 0.001 deg/√h in rad/√s
VRW = 10e-6 * 9.80665                                 # and 10 µg/√Hz in m/s/√s


def gauss_markov_outputs(theta: np.ndarray, noise: NoiseModel, steps: int, site: ins.Site, x0: np.ndarray,
                         rng: np.random.Generator) -> np.ndarray:
    """GINS outputs (steps + 1, 4) [rad, rad, m/s, m/s] of a 1-s-step test with white noise and Gauss–Markov biases.

    Per 1-s step (one ins.step): the sensor errors θ plus, on the five channels of the smoother
    (accel x, y, gyro x, y, z), the bias b and a white draw of σ = N/√h held over the step. b_0 ~ N(0, σ_b²),
    b ← a b + σ_b √(−expm1(−2h/τ)) n, a = e^{−h/τ} (R. G. Brown, P. Y. C. Hwang); dithered quanta.
    """
    white, sb = noise.white_sigma(1.0), noise.bias_sigma()
    tau = noise.channels(("accel_bias_x", "accel_bias_y", "gyro_bias_x", "gyro_bias_y", "gyro_bias_z"))[2]
    a, gain = np.exp(-1.0 / tau), np.sqrt(-np.expm1(-2.0 / tau))
    b = sb * rng.standard_normal(5)
    x, site_values = np.empty((steps + 1, 8)), site.as_array()
    x[0] = x0
    for k in range(steps):
        v = theta.copy()
        v[CHANNEL_SLOTS] += b + white * rng.standard_normal(5)
        x[k + 1] = ins.step(x[k].copy(), 1.0, 1, site_values, v)
        b = a * b + sb * gain * rng.standard_normal(5)
    quanta = np.array([POSITION_QUANTUM, POSITION_QUANTUM, VELOCITY_QUANTUM, VELOCITY_QUANTUM])
    return x[:, :4] + rng.uniform(-0.5, 0.5, (steps + 1, 4)) * quanta
