"""The GINS's noise (components/platform_models.py, docs/design.md §3): output quantization
of velocity and position, gyro and accelerometer white noise, one seeded generator."""
import json
import math

import numpy as np
import pytest

from ginscal.components import earth, ins
from ginscal.components.platform_models import GinsPlatformModel, TrueModelModel
from ginscal.components.sensors import SENSOR_ERROR_NAMES, TABLE1_SIGMA, VELOCITY_QUANTUM, SensorErrors
from ginscal.components.units import DEG, DEG_PER_ROOT_HOUR, STANDARD_GRAVITY
from ginscal.orchestrator.quantities import parse_quantity

ERRORS = {name: (-1.0) ** i * getattr(TABLE1_SIGMA, name) for i, name in enumerate(SENSOR_ERROR_NAMES)}
"""1σ of Table 1 with alternating signs: every sensor error non-zero."""
AT_REST = {"v0_east": 0.0, "velocity_quantum": 0.0, "position_quantum": 0.0}
"""A GINS at rest with no sensor errors and no quantization: only the white noise moves it."""


def _outputs(model, steps, h=1.0):
    rows = [model.outputs()]
    for k in range(steps):
        model.do_step(k * h, h)
        rows.append(model.outputs())
    return {key: np.array([r[key] for r in rows]) for key in rows[0]}


def test_without_position_quantum_and_white_noise_the_outputs_are_the_former_ones_bit_for_bit():
    """The former GINS: RK4 with the constant errors, velocity + uniform(-q/2, q/2, 2) from PCG64(seed)."""
    params = {**ERRORS, "seed": 7, "max_step": 0.5, "position_quantum": 0.0}
    out = _outputs(GinsPlatformModel(params), 200)
    p = GinsPlatformModel.with_defaults(params)
    site = ins.Site.at(p["latitude0"], p["longitude0"], p["height0"])
    errors = SensorErrors(**ERRORS)
    rng = np.random.Generator(np.random.PCG64(7))
    x = ins.initial_state(site, p["v0_north"], p["v0_east"])
    q = VELOCITY_QUANTUM
    for k in range(201):
        if k:
            x = ins.rk4_step(ins.rk4_step(x, 0.5, site, errors), 0.5, site, errors)
        u = rng.uniform(-0.5 * q, 0.5 * q, 2)
        assert out["latitude"][k] == x[0] and out["longitude"][k] == x[1]
        assert out["v_north"][k] == x[2] + u[0] and out["v_east"][k] == x[3] + u[1]
        assert [out[f"q{i}"][k] for i in range(4)] == list(x[4:])


def test_position_outputs_carry_uniform_noise_independent_of_the_velocity_noise():
    qp, n = 1e-7, 5000  # a quantum far above the RK4 round-off of the position
    gins = _outputs(GinsPlatformModel({**AT_REST, "velocity_quantum": VELOCITY_QUANTUM, "position_quantum": qp,
                                       "seed": 3}), n)
    truth = _outputs(TrueModelModel({"v0_east": 0.0}), n)
    u = np.column_stack([gins[k] - truth[k] for k in ("v_north", "v_east", "latitude", "longitude")])
    assert np.array_equal(gins["q0"], truth["q0"])  # no sensor errors: the same state, only output noise
    for i, quantum in enumerate((VELOCITY_QUANTUM, VELOCITY_QUANTUM, qp, qp)):
        assert np.all(np.abs(u[:, i]) <= 0.5 * quantum * (1 + 1e-6))
        assert abs(u[:, i].var() / (quantum ** 2 / 12) - 1) < 5 * math.sqrt(0.8 / len(u))
    corr = np.corrcoef(u.T)
    assert np.all(np.abs(corr[np.triu_indices(4, 1)]) < 5 / math.sqrt(len(u)))


def _ensemble(params, runs, steps, h=1.0):
    """GINS − true outputs of ``runs`` seeds, each key → (runs, steps + 1)."""
    truth = _outputs(TrueModelModel({k: v for k, v in params.items() if k in ("v0_east", "max_step")}), steps, h)
    runs_out = [_outputs(GinsPlatformModel({**params, "seed": s}), steps, h) for s in range(runs)]
    return {k: np.array([r[k] for r in runs_out]) - truth[k] for k in ("v_north", "v_east", "q1", "q2", "q3")}


def test_accelerometer_white_noise_is_a_velocity_random_walk():
    """t ≪ Schuler period: δV(t) = N_a W(t), Var δV = N_a² t; increments of 1 s independent with σ² = N_a² · 1 s."""
    na, runs, steps = 100e-6 * STANDARD_GRAVITY, 150, 50  # 100 µg/√Hz
    e = _ensemble({**AT_REST, "accel_random_walk": na, "max_step": 0.5}, runs, steps)
    dv = np.concatenate([e["v_north"], e["v_east"]])  # (2 runs, steps + 1), both channels independent
    t = np.arange(steps + 1.0)
    increments = np.diff(dv, axis=1).ravel()
    assert abs(increments.var() / na ** 2 - 1) < 5 * math.sqrt(2 / increments.size)
    final = (dv[:, -1] ** 2).mean()  # ensemble variance at t = 50 s (mean 0)
    assert abs(final / (na ** 2 * t[-1]) - 1) < 5 * math.sqrt(2 / len(dv))
    # the velocity error torques the platform (ω_cmd = [V_E/R_N, −V_N/R_M, ·]): θ = ∫ δV/R dt, Var = N_a² t³ / (3 R²)
    rm, rn = earth.meridian_radius(36.4 * DEG), earth.prime_vertical_radius(36.4 * DEG)
    tilt2 = ((2 * e["q1"][:, -1]) ** 2 + (2 * e["q2"][:, -1]) ** 2).mean()
    assert abs(tilt2 / (na ** 2 * t[-1] ** 3 / 3 * (1 / rm ** 2 + 1 / rn ** 2)) - 1) < 5 * math.sqrt(1 / runs)


def test_gyro_white_noise_is_an_angle_random_walk():
    """t ≪ Schuler period: each platform angle 2 q_i = N_g W(t), Var = N_g² t; the tilt² = φ² + θ² grows as 2 N_g² t."""
    ng, runs, steps = 0.01 * DEG_PER_ROOT_HOUR, 150, 50
    e = _ensemble({**AT_REST, "gyro_random_walk": ng, "max_step": 0.5}, runs, steps)
    angles = 2 * np.stack([e["q1"], e["q2"], e["q3"]])  # (3, runs, steps + 1), small angles
    increments = np.diff(angles, axis=2).ravel()
    assert abs(increments.var() / ng ** 2 - 1) < 5 * math.sqrt(2 / increments.size)
    tilt2 = (angles[0, :, -1] ** 2 + angles[1, :, -1] ** 2).mean()
    assert abs(tilt2 / (2 * ng ** 2 * steps) - 1) < 5 * math.sqrt(1 / runs)
    # and the velocity error follows the tilt: δV = g ∫ θ dt, Var = g² N_g² t³ / 3
    dv = np.concatenate([e["v_north"][:, -1], e["v_east"][:, -1]])
    g = earth.normal_gravity(36.4 * DEG, 0.0)
    assert abs((dv ** 2).mean() / (g ** 2 * ng ** 2 * steps ** 3 / 3) - 1) < 5 * math.sqrt(1 / runs)


def test_zero_white_noise_draws_nothing():
    a = GinsPlatformModel({**ERRORS, "seed": 4})
    b = GinsPlatformModel({**ERRORS, "seed": 4, "gyro_random_walk": 0.0, "accel_random_walk": 0.0})
    for k in range(20):
        a.do_step(k, 1.0)
        b.do_step(k, 1.0)
    assert a.get_state() == b.get_state()


def test_state_with_every_noise_restores_the_same_continuation():
    params = {**ERRORS, "seed": 9, "max_step": 0.5, "gyro_random_walk": 0.01 * DEG_PER_ROOT_HOUR,
              "accel_random_walk": 50e-6 * STANDARD_GRAVITY, "position_quantum": 1e-8}
    m = GinsPlatformModel(params)
    for k in range(30):
        m.do_step(float(k), 1.0)
    state = json.loads(json.dumps(m.get_state()))  # the FMU state is serialised
    ahead = [m.do_step(30.0 + k, 1.0) or m.outputs() for k in range(20)]
    fresh = GinsPlatformModel(params)
    fresh.set_state(state)
    assert [fresh.do_step(30.0 + k, 1.0) or fresh.outputs() for k in range(20)] == ahead
    m.set_state(state)
    assert [m.do_step(30.0 + k, 1.0) or m.outputs() for k in range(20)] == ahead


@pytest.mark.parametrize("name", ["position_quantum", "gyro_random_walk", "accel_random_walk"])
def test_negative_noise_is_refused(name):
    with pytest.raises(ValueError, match=name):
        GinsPlatformModel({name: -1e-9})


@pytest.mark.parametrize("text, name, si", [
    ("0.01 deg/√h", "gyro_random_walk", 0.01 * DEG / 60),
    ("0.01 deg/sqrt(h)", "gyro_random_walk", 0.01 * DEG / 60),
    ("2e-6 rad/sqrt(s)", "gyro_random_walk", 2e-6),
    ("25 µg/√Hz", "accel_random_walk", 25e-6 * STANDARD_GRAVITY),
    ("25 ug/sqrt(Hz)", "accel_random_walk", 25e-6 * STANDARD_GRAVITY),
    ("3e-4 m/s/sqrt(s)", "accel_random_walk", 3e-4),
    ("0.0003 arcsec", "position_quantum", 0.0003 * DEG / 3600),
])
def test_the_scenario_syntax_takes_the_noise_units(text, name, si):
    unit = next(v.unit for v in GinsPlatformModel.variables if v.name == name)
    assert parse_quantity(text, unit) == pytest.approx(si, rel=1e-15)


def test_a_random_walk_unit_is_not_a_rate():
    from ginscal.orchestrator.quantities import QuantityError
    with pytest.raises(QuantityError, match="converts to"):
        parse_quantity("0.01 deg/h", "rad/s0.5")
    with pytest.raises(QuantityError, match="converts to"):
        parse_quantity("25 ug", "m/s1.5")
