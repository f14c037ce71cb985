"""The GINS's noise (components/models/platform.py, docs/design.md §3): output quantization
of velocity and position, gyro and accelerometer white noise, one seeded generator; and the
velocity-error injection schedule of GinsPlatform and TrueModel (components/physics/ins.py)."""
import json
import math

import numpy as np
import pytest

from ginscal.components.physics import earth, ins
from ginscal.components.models.platform import GinsPlatformModel, TrueModelModel
from ginscal.components.physics.sensors import SENSOR_ERROR_NAMES, TABLE1_SIGMA, VELOCITY_QUANTUM, SensorErrors
from ginscal.components.units import DEG, DEG_PER_ROOT_HOUR, FOOT, STANDARD_GRAVITY
from ginscal.components.variables import ParameterError
from ginscal.orchestrator.scenario.quantities import parse_quantity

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
    from ginscal.orchestrator.scenario.quantities import QuantityError
    with pytest.raises(QuantityError, match="converts to"):
        parse_quantity("0.01 deg/h", "rad/s0.5")
    with pytest.raises(QuantityError, match="converts to"):
        parse_quantity("25 ug", "m/s1.5")


# --- velocity-error injections (docs/design.md §3) ----------------------------

def _slot(k, time, v_north=0.0, v_east=0.0):
    """Parameters of injection slot k."""
    return {f"injection{k}_time": time, f"injection{k}_v_north": v_north, f"injection{k}_v_east": v_east}


@pytest.mark.parametrize("model", [GinsPlatformModel, TrueModelModel])
def test_both_models_declare_the_same_injection_slots_with_time_at_least_zero(model):
    declared = {v.name: v for v in model.variables}
    for k, names in enumerate(ins.INJECTION_SLOT_NAMES, start=1):
        assert names == (f"injection{k}_time", f"injection{k}_v_north", f"injection{k}_v_east")
        time, north, east = (declared[n] for n in names)
        assert (time.unit, time.min, time.start) == ("s", 0.0, 0.0)
        assert (north.unit, north.display_unit, north.start) == ("m/s", "ft/s", 0.0)
        assert (east.unit, east.display_unit, east.start) == ("m/s", "ft/s", 0.0)
    assert set(GinsPlatformModel.variables) >= set(TrueModelModel.of_causality("parameter"))


def test_the_schedule_is_sorted_by_time_and_drops_zero_increments():
    params = {**_slot(1, 2500.0, v_north=3.0), **_slot(2, 0.0, v_east=-4.0), **_slot(3, 100.0),
              **_slot(4, 2500.0, v_east=5.0)}
    assert ins.injection_schedule(params) == (ins.Injection(0.0, 0.0, -4.0), ins.Injection(2500.0, 3.0, 0.0),
                                              ins.Injection(2500.0, 0.0, 5.0))
    assert ins.injection_schedule({}) == ()   # absent slots are their default, unused
    assert ins.injection_schedule(GinsPlatformModel.default_parameters()) == ()


def test_an_injection_is_due_at_the_first_point_at_or_after_its_time():
    schedule = (ins.Injection(0.0, 1.0, 0.0), ins.Injection(10.4, 2.0, 0.0), ins.Injection(12.0, 3.0, 0.0))
    assert ins.due_injections(schedule, None, 0.0) == schedule[:1]
    assert ins.due_injections(schedule, 0.0, 1.0) == ()
    assert ins.due_injections(schedule, 10.0, 11.0) == schedule[1:2]
    assert ins.due_injections(schedule, 11.0, 12.0 - 0.5e-9) == schedule[2:]   # within the 1e-9 s tolerance
    assert ins.due_injections(schedule, 11.0, 12.0 - 2e-9) == ()
    assert ins.due_injections(schedule, 0.0, 20.0) == schedule[1:]   # one long step: both, in order
    x = ins.initial_state(ins.Site.at(0.5, 1.0), 0.25, -0.5)
    y = ins.apply_injections(x, schedule, 0.0, 20.0)
    assert list(y) == [*x[:2], 0.25 + 2.0 + 3.0, -0.5, *x[4:]]
    assert ins.apply_injections(x, schedule, 0.0, 1.0) is x


@pytest.mark.parametrize("model, k", [(GinsPlatformModel, 1), (TrueModelModel, 4)])
def test_a_slot_at_time_zero_is_v0_bit_for_bit(model, k):
    v0 = -1500 * FOOT
    params = ERRORS if model is GinsPlatformModel else {}  # the GINS with its errors and quantization
    plain = _outputs(model({**params, "v0_east": v0}), 5000)
    slotted = _outputs(model({**params, "v0_east": 0.0, **_slot(k, 0.0, v_east=v0)}), 5000)
    for key in plain:
        assert np.array_equal(plain[key], slotted[key]), key


@pytest.mark.parametrize("h, time, at", [(1.0, 10.4, 11), (1.0, 11.0 - 0.5e-9, 11), (1.0, 11.0 + 2e-9, 12),
                                         (5.0, 7.0, 2)])
def test_an_injection_between_points_applies_at_the_next_point(h, time, at):
    delta = 20 * FOOT
    plain = _outputs(TrueModelModel(), 30, h)
    injected = _outputs(TrueModelModel(_slot(2, time, v_north=delta)), 30, h)
    for key in plain:
        assert np.array_equal(plain[key][:at], injected[key][:at]), key
    assert injected["v_north"][at] == plain["v_north"][at] + delta   # the outputs at that point are post-injection
    assert injected["v_north"][at + 1] - plain["v_north"][at + 1] == pytest.approx(delta, rel=1e-3)
    on_the_point = _outputs(TrueModelModel(_slot(2, at * h, v_north=delta)), 30, h)
    assert all(np.array_equal(on_the_point[key], injected[key]) for key in plain)


def test_the_times_count_from_the_start_of_the_run():
    a, b = TrueModelModel(_slot(1, 3.0, v_east=1.0)), TrueModelModel(_slot(1, 3.0, v_east=1.0))
    for k in range(6):
        a.do_step(float(k), 1.0)
        b.do_step(100.0 + k, 1.0)
        assert a.outputs() == b.outputs()


def test_the_same_injection_into_gins_and_truth_leaves_gins_minus_truth_continuous():
    big_t, params = 40, {**ERRORS, "velocity_quantum": 0.0, "position_quantum": 0.0, "v0_east": 0.0}
    slot = _slot(3, float(big_t), v_north=1000 * FOOT, v_east=-700 * FOOT)

    def gins_minus_truth(extra):
        gins = _outputs(GinsPlatformModel({**params, **extra}), 60)
        truth = _outputs(TrueModelModel({"v0_east": 0.0, **extra}), 60)
        return {key: gins[key] - truth[key] for key in ("v_north", "v_east")}

    plain_error, error = gins_minus_truth({}), gins_minus_truth(slot)
    for key in error:   # at T only the round-off of adding the same Δ to both
        assert np.array_equal(error[key][:big_t], plain_error[key][:big_t])
        assert abs(error[key][big_t] - plain_error[key][big_t]) < 1e-12


@pytest.mark.parametrize("name, value", [("injection2_time", -1.0), ("injection3_time", math.nan),
                                         ("injection4_time", math.inf), ("injection1_v_east", math.inf)])
@pytest.mark.parametrize("model", [GinsPlatformModel, TrueModelModel])
def test_invalid_injections_are_refused_naming_the_variable(model, name, value):
    """The declaration refuses them (check_declared): the error names the parameter structurally."""
    with pytest.raises(ParameterError, match=f"^{name} must be ") as info:
        model({name: value})
    assert info.value.name == name


def test_model_state_restores_across_an_injection():
    params = {**ERRORS, "seed": 5, **_slot(1, 30.0, v_north=200 * FOOT), **_slot(2, 35.5, v_east=-100 * FOOT)}
    m = GinsPlatformModel(params)
    for k in range(20):
        m.do_step(float(k), 1.0)
    state = json.loads(json.dumps(m.get_state()))
    ahead = [m.do_step(20.0 + k, 1.0) or m.outputs() for k in range(30)]
    fresh = GinsPlatformModel(params)   # as the FMU restores: rebuilt from the parameters, then the state
    fresh.set_state(state)
    assert [fresh.do_step(20.0 + k, 1.0) or fresh.outputs() for k in range(30)] == ahead


def test_fmu_runs_the_schedule_and_restores_its_state_across_an_injection(built_fmus, tmp_path):
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    params = {**ERRORS, "seed": 6, **_slot(1, 0.0, v_north=10 * FOOT), **_slot(3, 25.0, v_north=300 * FOOT),
              **_slot(4, 12.3, v_east=-40 * FOOT)}
    folder = extract(str(built_fmus["GinsPlatform"]), str(tmp_path / "gins"))
    md = read_model_description(folder)
    ref = {v.name: v.valueReference for v in md.modelVariables}
    outputs = [v.valueReference for v in md.modelVariables if v.causality == "output"]

    def instance(name, values):
        fmu = FMU2Slave(guid=md.guid, unzipDirectory=folder, modelIdentifier="GinsPlatform", instanceName=name)
        fmu.instantiate()
        fmu.setupExperiment(startTime=0.0)
        for key, value in values.items():
            (fmu.setInteger if key == "seed" else fmu.setReal)([ref[key]], [value])
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        return fmu

    direct = GinsPlatformModel(params)
    expected = [[direct.outputs()[v.name] for v in GinsPlatformModel.of_causality("output")]]
    for k in range(40):
        direct.do_step(float(k), 1.0)
        expected.append([direct.outputs()[v.name] for v in GinsPlatformModel.of_causality("output")])
    a = instance("a", params)
    rows = [a.getReal(outputs)]
    for k in range(20):
        a.doStep(float(k), 1.0)
        rows.append(a.getReal(outputs))
    state = a.getFMUstate()
    for k in range(20, 40):
        a.doStep(float(k), 1.0)
        rows.append(a.getReal(outputs))
    assert rows == expected
    a.setFMUstate(state)
    again = [a.doStep(float(k), 1.0) or a.getReal(outputs) for k in range(20, 40)]
    b = instance("b", {})   # default parameters: the serialized state carries the schedule
    restored = b.deSerializeFMUstate(a.serializeFMUstate(state))
    b.setFMUstate(restored)
    resumed = [b.doStep(float(k), 1.0) or b.getReal(outputs) for k in range(20, 40)]
    for fmu, s in ((a, state), (b, restored)):
        fmu.freeFMUstate(s)
        fmu.terminate()
        fmu.freeInstance()
    assert again == expected[21:] and resumed == expected[21:]


def _stepped_record(model, t0: float, h: float, steps: int) -> np.ndarray:
    rows = [model.output_array().copy()]
    for k in range(steps):
        model.do_step(t0 + k * h, h)
        rows.append(model.output_array().copy())
    return np.array(rows)


@pytest.mark.parametrize("model_class, parameters", [
    (GinsPlatformModel, {"seed": 7, "gyro_bias_x": 1e-7, "accel_scale_y": 2e-4,
                         "injection1_time": 37.0, "injection1_v_north": 3.0,
                         "injection2_time": 38.2, "injection2_v_east": -5.0, "max_step": 0.4}),
    (GinsPlatformModel, {"seed": 8, "position_quantum": 0.0}),
    (TrueModelModel, {"injection1_time": 12.0, "injection1_v_east": 20.0}),
])
def test_the_whole_record_equals_the_stepped_record_bit_for_bit(model_class, parameters):
    """Model.simulate of the INS models (one compiled call per stretch between injections, the output
    noise in one block) against do_step/output_array step by step: the same values, the model left
    in the same state (it continues the same)."""
    t0, h, steps = 5.0, 1.0, 60
    whole, stepped = model_class(parameters), model_class(parameters)
    record = whole.simulate(t0, h, steps, np.empty((steps, 0)))
    expected = _stepped_record(stepped, t0, h, steps)
    assert np.array_equal(record, expected)
    assert whole.get_state() == stepped.get_state()
    whole.do_step(t0 + steps * h, h)
    stepped.do_step(t0 + steps * h, h)
    assert np.array_equal(whole.output_array(), stepped.output_array())


def test_with_white_noise_the_whole_record_is_stepped():
    """Sensor white noise draws between the steps: simulate steps, so the draws stay in their order."""
    parameters = {"seed": 3, "gyro_random_walk": 1e-6}
    record = GinsPlatformModel(parameters).simulate(0.0, 1.0, 20, np.empty((20, 0)))
    assert np.array_equal(record, _stepped_record(GinsPlatformModel(parameters), 0.0, 1.0, 20))
