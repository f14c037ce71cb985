"""WGS-84 Earth model: radii of curvature, their derivatives, normal gravity.

docs/design.md §2. All angles in rad, lengths in m.

References
----------
NIMA TR8350.2, "Department of Defense World Geodetic System 1984", 3rd ed.
(2000), §3 (defining parameters) and §4 (Somigliana normal gravity, eq. 4-1,
and its height expansion, eq. 4-3).
"""
from __future__ import annotations

import math

from .. import compiled

A = 6378137.0
"""Semi-major axis [m]."""
E2 = 6.69437999014e-3
"""First eccentricity squared [1]."""
RATE = 7.292115e-5
"""Earth rotation rate Ω [rad/s]."""
F = 1.0 / 298.257223563
"""Flattening [1]."""
GAMMA_E = 9.7803253359
"""Normal gravity at the equator [m/s²]."""
K_SOMIGLIANA = 0.00193185265241
"""Somigliana constant k = (b γ_p) / (a γ_e) - 1 [1]."""
M_RATIO = 0.00344978650684
"""m = Ω² a² b / GM [1]."""


@compiled.jitable
def meridian_radius(lat: float) -> float:
    """Meridian radius of curvature R_M(L) [m].

    R_M = a (1 - e²) / (1 - e² sin²L)^(3/2).
    """
    s = math.sin(lat)
    radius: float = A * (1.0 - E2) / (1.0 - E2 * s * s) ** 1.5  # typed: a float power is Any to the checker
    return radius


@compiled.jitable
def prime_vertical_radius(lat: float) -> float:
    """Prime-vertical radius of curvature R_N(L) [m].

    R_N = a / (1 - e² sin²L)^(1/2).
    """
    s = math.sin(lat)
    return A / math.sqrt(1.0 - E2 * s * s)


@compiled.jitable
def meridian_radius_derivative(lat: float) -> float:
    """dR_M/dL [m/rad] = 3 a (1 - e²) e² sinL cosL / (1 - e² sin²L)^(5/2)."""
    s, c = math.sin(lat), math.cos(lat)
    derivative: float = 3.0 * A * (1.0 - E2) * E2 * s * c / (1.0 - E2 * s * s) ** 2.5  # typed: see meridian_radius
    return derivative


@compiled.jitable
def prime_vertical_radius_derivative(lat: float) -> float:
    """dR_N/dL [m/rad] = a e² sinL cosL / (1 - e² sin²L)^(3/2)."""
    s, c = math.sin(lat), math.cos(lat)
    derivative: float = A * E2 * s * c / (1.0 - E2 * s * s) ** 1.5  # typed: see meridian_radius
    return derivative


def normal_gravity(lat: float, height: float = 0.0) -> float:
    """Normal gravity magnitude g(L, h) [m/s²] (Somigliana, TR8350.2 eq. 4-1, 4-3).

    g0 = γ_e (1 + k sin²L) / sqrt(1 - e² sin²L), then
    g = g0 [1 - 2/a (1 + f + m - 2 f sin²L) h + 3 h² / a²].
    """
    s2 = math.sin(lat) ** 2
    g0 = GAMMA_E * (1.0 + K_SOMIGLIANA * s2) / math.sqrt(1.0 - E2 * s2)
    return g0 * (1.0 - 2.0 / A * (1.0 + F + M_RATIO - 2.0 * F * s2) * height
                 + 3.0 * height * height / (A * A))


def earth_rate_ned(lat: float) -> tuple[float, float, float]:
    """Earth rate in local-level NED axes ω_ie^n = [Ω cosL, 0, -Ω sinL] [rad/s].

    For the vehicle at rest this is also ω_in^n (docs/design.md §3).
    """
    return (RATE * math.cos(lat), 0.0, -RATE * math.sin(lat))


def schuler_frequency(lat: float, height: float = 0.0) -> float:
    """Schuler angular frequency ω_s = sqrt(g / R) [rad/s], R = sqrt(R_M R_N) + h."""
    radius = math.sqrt(meridian_radius(lat) * prime_vertical_radius(lat)) + height
    return math.sqrt(normal_gravity(lat, height) / radius)
