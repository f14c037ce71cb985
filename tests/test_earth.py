"""WGS-84 radii, their derivatives and normal gravity (components/physics/earth.py)."""
import math

import pytest

from ginscal.components.physics import earth


@pytest.mark.parametrize("lat_deg", [0.0, 36.4, 60.0, -45.0])
def test_radius_derivatives_match_central_differences(lat_deg):
    lat, d = math.radians(lat_deg), 1e-5
    for radius, derivative in [(earth.meridian_radius, earth.meridian_radius_derivative),
                               (earth.prime_vertical_radius, earth.prime_vertical_radius_derivative)]:
        numeric = (radius(lat + d) - radius(lat - d)) / (2 * d)
        # central difference error ~ d² R''' / 6 ≈ 1e-10 · 1e5 m ≈ 1e-5 m/rad
        assert derivative(lat) == pytest.approx(numeric, abs=1e-3)


def test_radii_at_equator_and_pole():
    assert earth.prime_vertical_radius(0.0) == pytest.approx(earth.A, rel=1e-15)
    assert earth.meridian_radius(0.0) == pytest.approx(earth.A * (1 - earth.E2), rel=1e-15)
    # both radii equal a / sqrt(1 - e²) at the pole
    polar = earth.A / math.sqrt(1 - earth.E2)
    assert earth.meridian_radius(math.pi / 2) == pytest.approx(polar, rel=1e-12)
    assert earth.prime_vertical_radius(math.pi / 2) == pytest.approx(polar, rel=1e-12)


def test_somigliana_gravity_reference_values():
    # TR8350.2 Table 3.4: γ_e = 9.7803253359, γ_p = 9.8321849378 m/s²
    assert earth.normal_gravity(0.0) == pytest.approx(9.7803253359, abs=1e-10)
    assert earth.normal_gravity(math.pi / 2) == pytest.approx(9.8321849378, abs=1e-9)
    # free-air gradient ≈ -3.086e-6 (m/s²)/m near the surface
    lat = math.radians(45.0)
    gradient = (earth.normal_gravity(lat, 100.0) - earth.normal_gravity(lat)) / 100.0
    assert gradient == pytest.approx(-3.086e-6, rel=5e-3)


def test_schuler_period_at_the_paper_site():
    period = 2 * math.pi / earth.schuler_frequency(math.radians(36.4))
    assert period / 60.0 == pytest.approx(84.4, abs=0.1)
