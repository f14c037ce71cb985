"""The tangent-linear INS step against the integrator and its central differences."""
import math

import numpy as np
import pytest

from ginscal.components.physics import earth, ins, ins_tangent
from ginscal.components.physics.sensors import TABLE1_SIGMA, SensorErrors
from ginscal.components.units import DEG, FOOT

SITE = ins.Site.at(36.4 * DEG, 127.4 * DEG, 0.0)
THETA_SIGMA = TABLE1_SIGMA.as_array()
RADIUS = math.sqrt(earth.meridian_radius(SITE.latitude) * earth.prime_vertical_radius(SITE.latitude))
OMEGA_S = math.sqrt(SITE.gravity / RADIUS)
OUTPUT_SCALE = np.array([RADIUS, RADIUS, 1.0, 1.0] + [2.0 * SITE.gravity / OMEGA_S] * 4)
"""Natural scale of each state [m/unit]: position × R, velocity, attitude × 2g/ω_s (all in m or m/s)."""


def _theta(seed, k=3.0):
    return THETA_SIGMA * k * np.random.default_rng(seed).standard_normal(11)


def _paper_state(t, theta):
    x = ins.initial_state(SITE, 0.0, -1500.0 * FOOT)
    for _ in range(t):
        x = ins.rk4_step(x, 1.0, SITE, SensorErrors.from_array(theta))
    return x


@pytest.fixture(scope="module", params=[0, 1267, 2534])
def point(request):
    theta = _theta(request.param)
    return _paper_state(request.param, theta), theta


def _psi(x, theta, h=1.0, substeps=1):
    for _ in range(substeps):
        x = ins.rk4_step(x, h / substeps, SITE, SensorErrors.from_array(theta))
    return x


def _central(fun, z0, steps):
    cols = []
    for j, s in enumerate(steps):
        e = np.zeros_like(z0)
        e[j] = s
        cols.append((fun(z0 + e) - fun(z0 - e)) / (2.0 * s))
    return np.stack(cols, axis=1)


def _scaled_column_error(exact, numeric, input_scale):
    """max over columns of |Δ| / |numeric| in the natural scaling of outputs and inputs."""
    d = np.abs(OUTPUT_SCALE[:, None] * (exact - numeric) * input_scale[None, :]).max(axis=0)
    n = np.abs(OUTPUT_SCALE[:, None] * numeric * input_scale[None, :]).max(axis=0)
    zero = n == 0.0  # no dependence at all (the longitude column): the exact column must be zero too
    assert np.all(exact[:, zero] == 0.0)
    return np.max(d[~zero] / n[~zero])


def test_derivative_equals_the_ins_equations(point):
    x, theta = point
    f, _, _ = ins_tangent.derivative_jacobians(x, SITE, theta)
    expected = ins.ins_derivative(x, SITE, SensorErrors.from_array(theta))
    np.testing.assert_allclose(f, expected, rtol=1e-14, atol=1e-20)


def test_derivative_jacobians_against_central_differences(point):
    x, theta = point
    _, a, b = ins_tangent.derivative_jacobians(x, SITE, theta)

    def f_x(z):
        return ins.ins_derivative(z, SITE, SensorErrors.from_array(theta))

    def f_t(t):
        return ins.ins_derivative(x, SITE, SensorErrors.from_array(t))

    x_scale = 1.0 / OUTPUT_SCALE
    assert _scaled_column_error(a, _central(f_x, x, 0.1 * x_scale), x_scale) < 1e-7
    assert _scaled_column_error(b, _central(f_t, theta, THETA_SIGMA), THETA_SIGMA) < 1e-7


@pytest.mark.parametrize("substeps", [1, 3])
def test_step_is_the_integrator_bit_for_bit(point, substeps):
    x, theta = point
    y, _, _ = ins_tangent.step_tangent(x, 1.0, substeps, SITE, theta)
    np.testing.assert_array_equal(y, _psi(x, theta, 1.0, substeps))


def _assert_agrees_within_resolution(exact, numeric, y, steps, rtol=1e-7):
    """|exact − numeric| ≤ rtol |numeric| + the round-off of the difference quotient.

    A central difference of an output of size |y_i| with step δ_j cannot resolve
    less than ~eps |y_i| / δ_j: the latitude (0.64 rad) resolves 1e-16 rad, which
    is what a sensor error changes it by in one step (an h³ effect).
    """
    resolution = 8.0 * np.finfo(float).eps * np.abs(y)[:, None] / np.asarray(steps)[None, :]
    excess = np.abs(exact - numeric) - (rtol * np.abs(numeric) + resolution)
    assert excess.max() <= 0.0, np.unravel_index(excess.argmax(), excess.shape)


@pytest.mark.parametrize("substeps", [1, 2])
def test_step_jacobians_against_central_differences(point, substeps):
    x, theta = point
    y, phi, gamma = ins_tangent.step_tangent(x, 1.0, substeps, SITE, theta)
    x_steps = 0.1 / OUTPUT_SCALE  # 0.1 m, 0.1 m/s and the tilt that makes 0.1 m/s
    theta_steps = 100.0 * THETA_SIGMA  # the map is nearly linear in θ: truncation stays below 1e-9
    phi_num = _central(lambda z: _psi(z, theta, 1.0, substeps), x, x_steps)
    gamma_num = _central(lambda t: _psi(x, t, 1.0, substeps), theta, theta_steps)
    _assert_agrees_within_resolution(phi, phi_num, y, x_steps)
    _assert_agrees_within_resolution(gamma, gamma_num, y, theta_steps)


def test_renormalization_projects_onto_the_tangent_space(point):
    x, theta = point
    y, phi, gamma = ins_tangent.rk4_step_tangent(x, 1.0, SITE, theta)
    q = y[4:]
    # a perturbation of the unit quaternion stays tangent to the sphere at first order
    np.testing.assert_allclose(q @ phi[4:], 0.0, atol=1e-15)
    np.testing.assert_allclose(q @ gamma[4:], 0.0, atol=1e-15)


def test_sensitivity_of_a_bias_over_many_steps_matches_the_closed_form():
    """S = ∂V_N/∂B_x after t s at rest, no injection: (sin ω_s t)/ω_s (docs/design.md §8)."""
    x = ins.initial_state(SITE, 0.0, 0.0)
    theta = np.zeros(11)
    s = np.zeros((8, 11))
    t_end = 600
    for _ in range(t_end):
        x, phi, gamma = ins_tangent.rk4_step_tangent(x, 1.0, SITE, theta)
        s = phi @ s + gamma
    omega = earth.schuler_frequency(SITE.latitude)
    b_x = 7
    # Foucault coupling (Ω sin L ≈ 4.3e-5 rad/s) changes this by ≪ 1 % over 600 s
    assert s[2, b_x] == pytest.approx(math.sin(omega * t_end) / omega, rel=2e-3)
