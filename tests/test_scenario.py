"""Scenario files: valid ones load, each malformed one is one error naming its field.

Also the unit-bearing values (:mod:`ginscal.orchestrator.scenario.quantities`) and the
seeded draws (:mod:`ginscal.orchestrator.scenario.draws`, docs/design.md §6).
"""
import copy
import math
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from ginscal.components import MODELS
from ginscal.components.physics.sensors import SENSOR_ERROR_NAMES, TABLE1_SIGMA
from ginscal.components.units import DISPLAY_UNITS, FOOT, si_value
from ginscal.components.variables import Model, ParameterError, Variable, output, parameter
from ginscal.orchestrator.scenario.draws import SEED_BOUND, RandomSpec, draw_parameters
from ginscal.orchestrator.scenario.interfaces import builtin_interface
from ginscal.orchestrator.scenario.quantities import QuantityError, format_quantity, parse_quantity, shown
from ginscal.orchestrator.scenario import ScenarioError, load_scenario, scenario_from_dict

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = ROOT / "scenarios"

BASE = {
    "name": "small",
    "time": {"start": "0 s", "stop": "10 s", "step": "1 s"},
    "parameters": {"latitude0": "36.4 deg", "v0_east": "-1500 ft/s"},
    "instances": {
        "gins": {"model": "GinsPlatform", "parameters": {"seed": 3, "gyro_bias_x": "0.01 deg/h"}},
        "truth": {"model": "TrueModel"},
        "kf": {"model": "CalibrationFilter", "parameters": {"case": 2}},
    },
    "connections": [
        "gins.latitude -> kf.gins_latitude",
        {"from": "truth", "to": "kf", "variables": {"latitude": "ref_latitude", "v_east": "ref_v_east"}},
        {"from": "gins", "to": ["kf"], "variables": {v: f"gins_{v}" for v in ("longitude", "v_north", "v_east")}},
        {"from": "truth", "to": "kf", "variables": {v: f"ref_{v}" for v in (
            "longitude", "v_north", "q0", "q1", "q2", "q3", "f_x", "f_y", "f_z")}},
    ],
    "random": {"seed": 5, "normal": {"gins.accel_bias_x": "100 ug"}, "seeds": ["gins.seed"]},
}
"""A small valid scenario; each malformed case below changes one thing."""


def changed(path, value):
    """BASE with the item at ``path`` (keys / list indices) set to ``value`` (or deleted: ...)."""
    data = copy.deepcopy(BASE)
    node = data
    for key in path[:-1]:
        node = node[key]
    if value is ...:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return data


MALFORMED = [
    # (what, data, field path in the message, words of the message)
    ("unknown top-level key", changed(("nme",), "x"), "nme", "unknown key"),
    ("unknown instance key", changed(("instances", "gins", "modle"), "x"), "instances.gins.modle", "unknown key"),
    ("unknown time key", changed(("time", "end"), "5 s"), "time.end", "unknown key"),
    ("misspelt required key", changed(("time",), {"strat": "0 s", "stop": "10 s", "step": "1 s"}), "time.strat",
     "unknown key (did you mean 'start'?)"),
    ("misspelt group key", changed(("connections", 1), {"form": "truth", "to": "kf", "variables": {"q0": "ref_q0"}}),
     "connections[1].form", "unknown key (did you mean 'from'?)"),
    ("missing field", changed(("time",), ...), "time", "required"),
    ("missing time step", changed(("time", "step"), ...), "time.step", "required"),
    ("missing group variables", changed(("connections", 1, "variables"), ...), "connections[1].variables",
     "required"),
    ("wrong type: name", changed(("name",), 5), "name", "string"),
    ("wrong type: parameters", changed(("instances", "gins", "parameters"), [1, 2]), "instances.gins.parameters",
     "dictionary"),
    ("wrong type: random seed", changed(("random", "seed"), "x"), "random.seed", "integer"),
    ("bad name", changed(("name",), "a b"), "name", "pattern"),
    ("bad instance name", changed(("instances", "1gins"), {"model": "TrueModel"}), "instances.1gins", "must match"),
    ("model and fmu", changed(("instances", "truth", "fmu"), "x.fmu"), "instances.truth", "exactly one"),
    ("unknown model", changed(("instances", "truth", "model"), "TruModel"), "instances.truth.model",
     "unknown model"),
    ("missing FMU file", changed(("instances", "truth"), {"fmu": "nowhere.fmu"}), "instances.truth.fmu",
     "no FMU file"),
    ("unknown unit", changed(("parameters", "v0_east"), "-1500 ft/sec"), "parameters.v0_east", "unknown unit"),
    ("wrong dimension", changed(("instances", "gins", "parameters", "v0_east"), "-1500 ft"),
     "instances.gins.parameters.v0_east", "'ft' converts to 'm', but the variable is in 'm/s'"),
    ("not a quantity", changed(("parameters", "latitude0"), "north"), "parameters.latitude0", "not '<number>"),
    ("bool for a Real", changed(("parameters", "latitude0"), True), "parameters.latitude0", "expected a number"),
    ("non-finite", changed(("parameters", "latitude0"), math.inf), "parameters.latitude0", "not finite"),
    ("non-finite string", changed(("parameters", "latitude0"), "nan deg"), "parameters.latitude0", "not finite"),
    ("float for an Integer", changed(("instances", "gins", "parameters", "seed"), 1.0),
     "instances.gins.parameters.seed", "integer"),
    ("bool for an Integer", changed(("instances", "kf", "parameters", "case"), True),
     "instances.kf.parameters.case", "integer"),
    ("unit on an Integer", changed(("instances", "gins", "parameters", "seed"), "3 1"),
     "instances.gins.parameters.seed", "integer"),
    ("unknown global parameter", changed(("parameters", "latitude"), "1 deg"), "parameters.latitude",
     "no instance declares"),
    ("unknown instance parameter", changed(("instances", "truth", "parameters"), {"seed": 1}),
     "instances.truth.parameters.seed", "has no parameter"),
    ("output set as parameter", changed(("instances", "gins", "parameters", "tilt"), 0.1),
     "instances.gins.parameters.tilt", "is an output, not a parameter"),
    ("connection syntax", changed(("connections", 0), "gins.latitude => kf.gins_latitude"), "connections[0]",
     "is not 'instance.output -> instance.input'"),
    ("connection item type", changed(("connections", 0), 5), "connections[0]", "string or a mapping"),
    ("missing source instance", changed(("connections", 0), "gns.latitude -> kf.gins_latitude"),
     "connections[0]", "no instance 'gns'"),
    ("missing target instance", changed(("connections", 1, "to"), ["kf", "kf2"]),
     "connections[1].variables.latitude", "no instance 'kf2'"),
    ("missing output", changed(("connections", 0), "gins.latitud -> kf.gins_latitude"), "connections[0]",
     "has no output 'latitud'"),
    ("missing input", changed(("connections", 1, "variables", "v_east"), "ref_v_est"),
     "connections[1].variables.v_east", "has no input 'ref_v_est'"),
    ("input as source", changed(("connections", 0), "kf.gins_latitude -> gins.latitude"), "connections[0]",
     "is an input, not an output"),
    ("output as target", changed(("connections", 0), "gins.latitude -> truth.latitude"), "connections[0]",
     "is an output, not an input"),
    ("parameter as target", changed(("connections", 0), "gins.latitude -> kf.latitude0"), "connections[0]",
     "is a parameter, not an input"),
    ("two connections into one input", changed(("connections", 1, "variables", "latitude"), "gins_latitude"),
     "connections[1].variables.latitude", "already connected"),
    ("connection of another dimension", changed(("connections", 0), "gins.v_north -> kf.gins_latitude"),
     "connections[0]", "connects 'm/s' to 'rad'"),
    ("bad time: stop before start", changed(("time", "stop"), "-1 s"), "time", "must be after start"),
    ("bad time: zero step", changed(("time", "step"), "0 s"), "time", "step must be > 0"),
    ("bad time: fractional steps", changed(("time", "stop"), "10.5 s"), "time", "whole number of steps"),
    ("bad time: unit", changed(("time", "stop"), "10 m"), "time.stop", "converts to 'm', but the variable is in 's'"),
    ("random: unknown parameter", changed(("random", "normal", "gins.gyro_bias_q"), "1 deg/h"),
     "random.normal.gins.gyro_bias_q", "has no parameter"),
    ("random: not instance.parameter", changed(("random", "normal", "gyro_bias_x"), "1 deg/h"),
     "random.normal.gyro_bias_x", "not 'instance.parameter'"),
    ("random: negative sigma", changed(("random", "normal", "gins.accel_bias_x"), "-1 ug"),
     "random.normal.gins.accel_bias_x", ">= 0"),
    ("random: Integer drawn normal", changed(("random", "normal", "gins.seed"), 1), "random.normal.gins.seed",
     "under 'seeds'"),
    ("random: Real drawn as seed", changed(("random", "seeds"), ["gins.latitude0"]), "random.seeds[0]",
     "not an Integer parameter"),
    ("random: negative base seed", changed(("random", "seed"), -1), "random.seed", "greater than or equal"),
]


@pytest.mark.parametrize("what, data, field, words", MALFORMED, ids=[m[0] for m in MALFORMED])
def test_malformed_scenario_is_one_error_naming_the_field(what, data, field, words):
    with pytest.raises(ScenarioError) as info:
        scenario_from_dict(data, source="bad.yaml")
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(f"bad.yaml: {field}: "), message
    assert words in message, message


def test_base_scenario_resolves_globals_overrides_and_connections():
    s = scenario_from_dict(BASE, source="base.yaml")
    assert s.n_steps == 10 and (s.start, s.stop, s.step) == (0.0, 10.0, 1.0)
    # a global parameter reaches every instance that declares it, the filter included
    assert s.instances["kf"].parameters["latitude0"] == s.instances["truth"].parameters["latitude0"] \
        == parse_quantity("36.4 deg", "rad")
    assert "v0_east" not in s.instances["kf"].parameters  # the filter declares no v0_east
    assert s.instances["gins"].parameters["gyro_bias_x"] == parse_quantity("0.01 deg/h", "rad/s")
    assert [str(c) for c in s.connections][:3] == [
        "gins.latitude -> kf.gins_latitude", "truth.latitude -> kf.ref_latitude", "truth.v_east -> kf.ref_v_east"]
    assert {c.input for c in s.connections} == {v.name for v in MODELS["CalibrationFilter"].of_causality("input")}
    assert s.warnings == ()
    resolved = s.resolved_parameters(0)
    assert set(resolved["truth"]) == {v.name for v in MODELS["TrueModel"].of_causality("parameter")}
    drawn = s.drawn(0)
    assert resolved["gins"]["seed"] == drawn["gins", "seed"] != 3  # the draw goes on top
    assert resolved["gins"]["accel_bias_x"] == drawn["gins", "accel_bias_x"] != 0.0


def test_instance_value_overrides_the_global_one():
    data = {"name": "o", "time": {"start": 0, "stop": 1, "step": 1},
            "parameters": {"v0_east": "-1500 ft/s"},
            "instances": {"a": {"model": "TrueModel", "parameters": {"v0_east": "-1000 ft/s"}},
                          "b": {"model": "TrueModel"}}}
    s = scenario_from_dict(data)
    assert s.instances["a"].parameters["v0_east"] == -304.8
    assert s.instances["b"].parameters["v0_east"] == -457.2


def test_yaml_merge_keys_and_numeric_strings(tmp_path):
    path = tmp_path / "m.yaml"
    path.write_text("""
name: merged
time: {start: 0 s, stop: 2 s, step: 1 s}
parameters: &site {latitude0: 36.4 deg, longitude0: 127.4 deg}
instances:
  truth: {model: TrueModel, parameters: {<<: *site, height0: 1e3}}
""")
    s = load_scenario(path)
    assert s.instances["truth"].parameters["height0"] == 1000.0  # YAML 1.1 reads 1e3 as a string
    assert s.instances["truth"].parameters["longitude0"] == parse_quantity("127.4 deg", "rad")


def test_invalid_yaml_names_the_line(tmp_path):
    path = tmp_path / "broken.yaml"
    path.write_text("name: x\ntime: {start: 0 s\n")
    with pytest.raises(ScenarioError, match=r"broken\.yaml: line \d+, column \d+: invalid YAML") as info:
        load_scenario(path)
    assert "\n" not in str(info.value)
    path.write_text("- a list\n")
    with pytest.raises(ScenarioError, match=r"broken\.yaml: \(top level\): expected a mapping"):
        load_scenario(path)


@pytest.mark.parametrize("name", ["paper_true_model", "paper_east_1500"])
def test_shipped_scenarios_load(name):
    s = load_scenario(SCENARIOS / f"{name}.yaml")
    assert s.name == name and s.n_steps == 5000 and s.step == 1.0
    assert s.instances["gins"].parameters["v0_east"] == -457.2
    assert s.instances["truth"].parameters["latitude0"] == parse_quantity("36.4 deg", "rad")


def test_paper_scenario_draws_table1_and_wires_three_cases():
    s = load_scenario(SCENARIOS / "paper_east_1500.yaml")
    sigma = dict(s.random.normal)
    assert list(sigma) == [("gins", n) for n in SENSOR_ERROR_NAMES]
    for name in SENSOR_ERROR_NAMES:  # Table 1, to the last bit of its decimal form
        assert sigma["gins", name] == pytest.approx(getattr(TABLE1_SIGMA, name), rel=1e-15)
    assert s.random.seeds == (("gins", "seed"),)
    assert {n: spec.parameters.get("case") for n, spec in s.instances.items() if spec.model == "CalibrationFilter"} \
        == {"case1": 1, "case2": 2, "case3": 3}
    for case in ("case1", "case2", "case3"):
        feeds = {(c.source, c.output, c.input) for c in s.connections if c.target == case}
        expected = {("gins", v, f"gins_{v}") for v in ("latitude", "longitude", "v_north", "v_east")}
        expected |= {("truth", v, f"ref_{v}") for v in ("latitude", "longitude", "v_north", "v_east",
                                                      "q0", "q1", "q2", "q3", "f_x", "f_y", "f_z")}
        assert feeds == expected


# --------------------------------------------------------------------------- units

def test_injected_velocity_is_exact():
    assert parse_quantity("-1500 ft/s", "m/s") == -457.2
    assert parse_quantity("-1500 ft/s", "m/s") != -1500 * FOOT  # the binary product is one ulp off


@pytest.mark.parametrize("unit", list(DISPLAY_UNITS))
def test_every_display_unit_round_trips(unit):
    si = DISPLAY_UNITS[unit].si
    rng = np.random.default_rng(abs(hash(unit)) % 2**32)
    values = rng.standard_normal(200) * 10.0 ** rng.integers(-12, 8, 200)
    for value in [0.0, -0.0, 1.0, *values]:
        text = format_quantity(float(value), unit)
        assert text.endswith(f" {unit}")
        assert parse_quantity(text, si) == value
        assert math.copysign(1, parse_quantity(text, si)) == math.copysign(1, value)
    # a value written in the unit reads back as written
    assert format_quantity(parse_quantity(f"0.01 {unit}", si), unit) == f"0.01 {unit}"
    assert parse_quantity(f"2 {unit}", si) == pytest.approx(2 * DISPLAY_UNITS[unit].factor, rel=1e-16)


def test_quantity_refusals():
    with pytest.raises(QuantityError, match="unknown unit"):
        parse_quantity("1 furlong", "m")
    with pytest.raises(QuantityError, match="'deg/h' converts to 'rad/s'"):
        parse_quantity("1 deg/h", "rad")
    with pytest.raises(QuantityError, match="32-bit"):
        parse_quantity(2**31, "1", "Integer")
    assert parse_quantity("1e-3", "m") == 0.001 and parse_quantity(7, "1", "Integer") == 7


MICRO_SIGN, GREEK_MU = "\u00b5", "\u03bc"  # µ and μ: two characters that look alike

SPACED = [  # (value with a space, SI unit, exact SI value)
    ("600 s", "s", 600.0), ("0.01 deg/h", "rad/s", None), ("10 ug/sqrt(Hz)", "m/s1.5", None),
    ("-1500 ft/s", "m/s", -457.2), ("1e-3 deg/sqrt(h)", "rad/s0.5", None), ("2.5e-3 s", "s", 0.0025),
    ("1e5 m", "m", 1e5), ("-1.5E+2 arcsec", "rad", None), ("+.5 min", "s", 30.0), ("1. h", "s", 3600.0),
    ("5 %", "1", 0.05), ("0.15 ft/s", "m/s", 0.04572), ("1_000 s", "s", 1000.0), ("2 m/s^2", "m/s2", 2.0),
]


@pytest.mark.parametrize("spaced, si, exact", SPACED)
def test_the_space_between_number_and_unit_is_optional(spaced, si, exact):
    value = parse_quantity(spaced, si)
    assert parse_quantity(spaced.replace(" ", ""), si) == value  # the same double, not merely close
    assert parse_quantity(spaced.replace(" ", "   "), si) == value
    if exact is not None:
        assert value == exact


@pytest.mark.parametrize("unit", [u for u in DISPLAY_UNITS if not u[0].isdigit()])  # "51" is 51, not 5 of unit "1"
def test_every_display_unit_reads_without_a_space(unit):
    si = DISPLAY_UNITS[unit].si
    for number in ("2", "-0.01", "2.5e-3", "1E+5", "7e0"):
        assert parse_quantity(f"{number}{unit}", si) == parse_quantity(f"{number} {unit}", si)


@pytest.mark.parametrize("text, value", [
    ("1e5", 1e5), ("1e-3", 1e-3), ("-2.5E-3", -2.5e-3), ("1e5s", 1e5), ("2.5e-3s", 2.5e-3), ("1e+2 s", 100.0),
    ("1e-3h", 3.6),
])
def test_an_exponent_belongs_to_the_number(text, value):
    assert parse_quantity(text, "s") == value


def test_the_unit_table_spells_micro_u_or_the_micro_sign():
    assert sorted(u for u in DISPLAY_UNITS if u[:1] in ("u", MICRO_SIGN, GREEK_MU)) == \
        ["ug", "ug/sqrt(Hz)", f"{MICRO_SIGN}g", f"{MICRO_SIGN}g/√Hz"]


@pytest.mark.parametrize("rest, si", [("g", "m/s2"), ("g/sqrt(Hz)", "m/s1.5"), ("g/√Hz", "m/s1.5")])
@pytest.mark.parametrize("micro", ["u", MICRO_SIGN, GREEK_MU])
@pytest.mark.parametrize("space", ["", " "])
def test_micro_is_u_the_micro_sign_or_greek_mu(rest, si, micro, space):
    assert parse_quantity(f"10{space}{micro}{rest}", si) == si_value("10", "ug") == si_value("10", "ug/sqrt(Hz)")


def test_micro_spellings_of_an_unknown_unit_stay_unknown():
    for micro in ("u", MICRO_SIGN, GREEK_MU):
        with pytest.raises(QuantityError, match="unknown unit"):
            parse_quantity(f"1 {micro}furlong", "m")
        with pytest.raises(QuantityError, match="unknown unit"):
            parse_quantity(f"1 {micro}s", "s")  # no microsecond in the table


def _refusal(text, si):
    with pytest.raises(QuantityError) as error:
        parse_quantity(text, si)
    return str(error.value)


@pytest.mark.parametrize("unit, si, words", [
    ("furlong", "m", "unknown unit 'furlong'"), ("sec", "s", "did you mean 'arcsec'?"),
    ("ft/sec", "m/s", "unknown unit"), ("deg/hr", "rad/s", "unknown unit"), ("mug", "m/s2", "unknown unit"),
    ("deg/h", "rad", "'deg/h' converts to 'rad/s'"), (f"{MICRO_SIGN}g/sqrt(Hz)", "m/s2", "converts to 'm/s1.5'"),
])
def test_refusals_read_the_same_with_or_without_the_space(unit, si, words):
    spaced = _refusal(f"1 {unit}", si)
    assert words in spaced
    assert _refusal(f"1{unit}", si) == spaced.replace(f"'1 {unit}'", f"'1{unit}'")


@pytest.mark.parametrize("text", ["north", "", "  ", "-", "s 5", "1.5.3 s", "5-3 s", "1e s", "1e", "1e-", "1e5e3",
                                  "1__0 s", "--5 s"])
def test_what_is_no_number_is_refused_saying_the_form(text):
    assert _refusal(text, "s") == f"{shown(text)} is not '<number> [<unit>]'"


@pytest.mark.parametrize("text", ["inf s", "nan deg", "-Infinity", "infs"])
def test_non_finite_numbers_are_refused_with_or_without_unit(text):
    assert _refusal(text, "s" if "deg" not in text else "rad") == f"{text!r} is not finite"


# --------------------------------------------------------------------------- draws

SPEC = RandomSpec(20240613, tuple((("gins", n), getattr(TABLE1_SIGMA, n)) for n in SENSOR_ERROR_NAMES),
                  (("gins", "seed"), ("other", "seed")))


@pytest.mark.parametrize("k", [0, 1, 7, 99])
def test_run_draws_do_not_depend_on_the_number_of_runs(k):
    drawn = draw_parameters(SPEC, k)
    for n in (k + 1, k + 5, 1000):
        rng = np.random.default_rng(np.random.SeedSequence(SPEC.seed).spawn(n)[k])
        normal = rng.standard_normal(len(SPEC.normal)) * SPEC.sigmas
        seeds = rng.integers(0, 2**31 - 1, len(SPEC.seeds))
        assert list(drawn.values()) == [*normal.tolist(), *seeds.tolist()]
    assert list(drawn) == [key for key, _ in SPEC.normal] + list(SPEC.seeds)
    assert draw_parameters(SPEC, k) == drawn
    assert draw_parameters(SPEC, k + 1) != drawn


def test_draw_statistics_match_the_configured_sigma():
    """Σx²/σ² over n runs is χ²(n) per parameter (known zero mean); the mean is N(0, σ²/n).

    Two-sided bounds at a total false-alarm probability of 1e-4 over the 11
    parameters (Bonferroni); the draws are deterministic, the bound is what
    a correct sampler meets.
    """
    n = 4000
    draws = np.array([[draw_parameters(SPEC, k)["gins", name] for name in SENSOR_ERROR_NAMES] for k in range(n)])
    seeds = np.array([[draw_parameters(SPEC, k)[key] for key in SPEC.seeds] for k in range(200)])
    alpha = 1e-4 / (2 * len(SENSOR_ERROR_NAMES))
    low, high = stats.chi2.ppf([alpha / 2, 1 - alpha / 2], n)
    z = stats.norm.ppf(1 - alpha / 2)
    chi2 = (draws ** 2).sum(axis=0) / SPEC.sigmas ** 2
    assert np.all((low < chi2) & (chi2 < high)), chi2 / n
    assert np.all(np.abs(draws.mean(axis=0)) < z * SPEC.sigmas / np.sqrt(n))
    assert seeds.min() >= 0 and seeds.max() < SEED_BOUND and len(np.unique(seeds)) == seeds.size


def test_negative_run_index_is_refused():
    with pytest.raises(ValueError, match="run index"):
        draw_parameters(SPEC, -1)


# --------------------------------------------------------------------------- scenario files are data

@pytest.mark.parametrize("text, where, words", [
    ("name: x\ntime: !!python/object/apply:os.system ['touch MARKER']\n", "time",
     "tag '!!python/object/apply:os.system' is not allowed: scenario files are plain data (line 2, column 7)"),
    ("name: x\ntime: {start: !!python/name:os.getcwd '', stop: 1, step: 1}\n", "time.start",
     "tag '!!python/name:os.getcwd' is not allowed"),
    ("name: !frob x\n", "name", "tag '!frob' is not allowed"),
    ("name: x\ninstances:\n  a: {model: TrueModel}\n  a: {model: GinsPlatform}\n", "instances.a",
     "key given twice (line 3, column 3 and line 4, column 3)"),
    ("name: x\nname: y\n", "name", "key given twice"),
    ("name: x\ntime: {start: 0 s\n", "line 3, column 1", "invalid YAML: expected ',' or '}', but got '<stream end>'"),
    ("", "(top level)", "the file is empty"),
    ("---\n", "(top level)", "the scenario is empty"),
    ("- a\n", "(top level)", "expected a mapping, got list"),
    ("name: x\ntime: {start: 2024-13-45}\n", "(top level)", "invalid YAML value: month must be in 1..12"),
    ("name: " + "[" * 50000 + "]" * 50000 + "\n", "(top level)", "nested too deeply"),
])
def test_scenario_files_are_plain_data(text, where, words, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    path = tmp_path / "data.yaml"
    path.write_text(text)
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert str(info.value).startswith(f"{path}: {where}: ") and words in str(info.value), str(info.value)
    assert "\n" not in str(info.value)
    assert not (tmp_path / "MARKER").exists()  # nothing was executed


def test_aliases_are_data_too(tmp_path):
    """Merge keys work (an explicit key overrides a merged one); recursive and exponential aliases end cleanly."""
    bomb = "".join(f"l{i}: &l{i} [{', '.join([f'*l{i - 1}'] * 9)}]\n" for i in range(1, 10))
    path = tmp_path / "bomb.yaml"
    path.write_text(f"l0: &l0 [x]\n{bomb}name: *l9\n")
    with pytest.raises(ScenarioError, match=r"bomb\.yaml: name: Input should be a valid string \(got \[\[\[\.\.\.\], ") as info:
        load_scenario(path)  # 9^9 list items behind one alias: the message shows a few
    assert len(str(info.value)) < 400
    path.write_text("name: x\ntime: &t [*t]\n")
    with pytest.raises(ScenarioError, match=r": time: Input should be a valid dictionary"):
        load_scenario(path)
    path.write_text("name: merged\ntime: {start: 0 s, stop: 2 s, step: 1 s}\n"
                    "instances:\n  a: &a {model: TrueModel, parameters: {height0: 5 m}}\n"
                    "  b: {<<: *a, parameters: {height0: 7 m}}\n")
    s = load_scenario(path)
    assert s.instances["a"].parameters == {"height0": 5.0} and s.instances["b"].parameters == {"height0": 7.0}


def test_unreadable_files_are_one_line(tmp_path):
    path = tmp_path / "latin1.yaml"
    path.write_bytes("name: caf\xe9\n".encode("latin-1"))
    with pytest.raises(ScenarioError, match=r"latin1\.yaml: \(top level\): not UTF-8 text \(byte 9 is 0xe9\)$"):
        load_scenario(path)
    with pytest.raises(ScenarioError, match=r"nowhere\.yaml: \(top level\): cannot read: No such file"):
        load_scenario(tmp_path / "nowhere.yaml")
    with pytest.raises(ScenarioError, match=r": \(top level\): cannot read: Is a directory"):
        load_scenario(tmp_path)
    big = tmp_path / "big.yaml"
    with open(big, "wb") as f:
        f.truncate(9 * 2**20)
    with pytest.raises(ScenarioError, match=r"big\.yaml: \(top level\): 9437184 bytes is too large"):
        load_scenario(big)


# --------------------------------------------------------------------------- FMU files

@pytest.fixture(scope="module")
def faulty(tmp_path_factory):
    import faulty_fmu

    return faulty_fmu.build(tmp_path_factory.getbasetemp() / "faulty_fmu")


def fmu_scenario(fmu: str, **parameters) -> dict:
    return {"name": "f", "time": {"start": 0, "stop": 2, "step": 1},
            "instances": {"f": {"fmu": fmu, "parameters": parameters}}}


def test_fmu_paths_stay_in_the_scenario_folder_or_the_project_fmu_folder(faulty, tmp_path):
    import shutil

    folder = tmp_path / "scenario"
    (folder / "models").mkdir(parents=True)
    shutil.copy(faulty, folder / "models" / "Faulty.fmu")
    shutil.copy(faulty, tmp_path / "outside.fmu")
    (folder / "link.fmu").symlink_to(tmp_path / "outside.fmu")
    ok = scenario_from_dict(fmu_scenario("models/Faulty.fmu"), base_dir=folder)
    assert ok.instances["f"].interface.fmu == folder / "models" / "Faulty.fmu"
    assert ok.warnings == ("<scenario>: instances.f: input u is not connected; it keeps its start value 0.0",)
    assert scenario_from_dict(fmu_scenario(str(folder / "models" / "Faulty.fmu")), base_dir=folder).instances
    for given in ("../outside.fmu", str(tmp_path / "outside.fmu"), "link.fmu", "models/../../outside.fmu"):
        with pytest.raises(ScenarioError) as info:
            scenario_from_dict(fmu_scenario(given), source="s.yaml", base_dir=folder)
        assert str(info.value) == (f"s.yaml: instances.f.fmu: {given!r} leaves the scenario's folder ({folder}) "
                                   f"and the project's FMU folder ({ROOT / 'fmus' / 'build'}): FMUs must be in one "
                                   f"of them")
    # a caller (not the file) may allow another folder
    allowed = scenario_from_dict(fmu_scenario("../outside.fmu"), base_dir=folder, fmu_dirs=[tmp_path])
    assert allowed.instances["f"].interface.fmu == tmp_path / "outside.fmu"


def test_a_built_in_fmu_from_the_project_folder_keeps_its_required_inputs(built_fmus, tmp_path):
    data = {"name": "f", "time": {"start": 0, "stop": 2, "step": 1},
            "instances": {"kf": {"fmu": str(built_fmus["TrueModel"])}}}
    assert scenario_from_dict(data, base_dir=tmp_path).instances["kf"].interface.identifier == "TrueModel"
    if "CalibrationFilter" in built_fmus:
        data["instances"]["kf"] = {"fmu": str(built_fmus["CalibrationFilter"])}
        with pytest.raises(ScenarioError, match=r"instances\.kf: inputs gins_latitude, gins_longitude, gins_v_north "
                                                r"\(and 12 more\) of CalibrationFilter must be connected"):
            scenario_from_dict(data, base_dir=tmp_path)


def test_files_that_are_not_usable_fmus(faulty, tmp_path):
    (tmp_path / "text.fmu").write_text("not a zip\n")
    with zipfile.ZipFile(tmp_path / "empty.fmu", "w") as z:
        z.writestr("resources/x.txt", "no model description")
    with zipfile.ZipFile(faulty) as source, zipfile.ZipFile(tmp_path / "windows.fmu", "w") as z:
        for item in source.infolist():  # the same FMU without its Linux binary
            if not item.filename.startswith("binaries/linux64"):
                z.writestr(item, source.read(item))
    (tmp_path / "folder.fmu").mkdir()
    for name, words in [("text.fmu", "is not a usable FMU: File is not a zip file"),
                        ("empty.fmu", "is not a usable FMU: \"There is no item named 'modelDescription.xml' in the "
                                      "archive\""),
                        ("windows.fmu", "is not a usable FMU: has no binary for this platform (linux64); it has: "
                                        "win64"),
                        ("folder.fmu", "no FMU file"), ("missing.fmu", "no FMU file")]:
        with pytest.raises(ScenarioError) as info:
            scenario_from_dict(fmu_scenario(name), source="s.yaml", base_dir=tmp_path)
        assert str(info.value).startswith("s.yaml: instances.f.fmu: ") and words in str(info.value), str(info.value)


# --------------------------------------------------------------------------- model checks

@pytest.mark.parametrize("where, value, path, words", [
    (("instances", "kf", "parameters", "max_step"), "0 s", "instances.kf.parameters.max_step",
     "'0 s' is out of range: max_step must be > 0 s (CalibrationFilter declares it)"),
    (("parameters", "max_step"), "-1 s", "parameters.max_step",
     "'-1 s' is out of range: max_step must be > 0 s (GinsPlatform declares it)"),
])
def test_a_value_the_model_refuses_names_the_field_that_sets_it(where, value, path, words):
    """The declared range refuses it, where it is set (a global value is named where it is set)."""
    with pytest.raises(ScenarioError) as info:
        scenario_from_dict(changed(where, value), source="bad.yaml")
    assert str(info.value) == f"bad.yaml: {path}: {words}"


class PickyModel(Model):
    """Refuses a negative ``count`` (a ParameterError naming it) and a product too large (a plain ValueError)."""

    name = "Picky"
    description = "a model with terse refusals"
    variables = (parameter("count", "1", "how many", 1, type="Integer"), parameter("size", "m", "how big", 1.0),
                 output("clock", "1", "time"))

    def __init__(self, parameters=None):
        p = self.with_defaults(parameters)
        if p["count"] < 0:
            raise ParameterError("count", "expected non-negative integer")
        if p["count"] * p["size"] > 10:
            raise ValueError("too much")


def test_a_parameter_error_names_its_field_structurally_and_any_other_refusal_the_instance(monkeypatch):
    monkeypatch.setitem(MODELS, "Picky", PickyModel)
    data = {"name": "p", "time": {"start": 0, "stop": 1, "step": 1},
            "instances": {"p": {"model": "Picky", "parameters": {"size": "2 m", "count": -1}}}}
    with pytest.raises(ScenarioError) as info:
        scenario_from_dict(data, source="p.yaml")
    assert str(info.value) == ("p.yaml: instances.p.parameters.count: the Picky model of instance p refuses "
                               "count = -1: expected non-negative integer")
    data["instances"]["p"]["parameters"] = {"size": "4 m", "count": 3}  # refused together, each alone accepted
    with pytest.raises(ScenarioError) as info:
        scenario_from_dict(data, source="p.yaml")
    assert str(info.value) == "p.yaml: instances.p: the Picky model refuses its parameters: too much"


@pytest.mark.skipif(builtin_interface("GinsPlatform").ranges.get("latitude0") is None,
                    reason="GinsPlatform.latitude0 declares no min/max yet (components patch pending)")
@pytest.mark.parametrize("latitude", ["90.5 deg", "-91 deg", "1e3 deg", "3.2 rad"])
def test_latitude_beyond_90_deg_is_refused_by_the_declared_range(latitude):
    with pytest.raises(ScenarioError) as info:
        scenario_from_dict(changed(("parameters", "latitude0"), latitude), source="bad.yaml")
    assert str(info.value).startswith(f"bad.yaml: parameters.latitude0: {latitude!r} is out of range: latitude0 "
                                      f"must be in [-90 deg, 90 deg] (")


@dataclass(frozen=True)
class RangedVariable(Variable):
    """A declaration with the ``min``/``max`` that components/variables.py does not have (yet)."""

    min: float | None = None
    max: float | None = None


class RangedModel(Model):
    name = "Ranged"
    description = "a model whose parameter declares a range"
    variables = (RangedVariable("latitude0", "parameter", "rad", "site latitude", 0.0, "deg", "Real",
                                -math.pi / 2, math.pi / 2),
                 RangedVariable("count", "parameter", "1", "how many", 1, None, "Integer", 1, None),
                 output("clock", "1", "time"))

    def __init__(self, parameters=None):
        self.p = self.with_defaults(parameters)
        self.t = 0.0

    def do_step(self, t, h):
        self.t = t + h

    def outputs(self):
        return {"clock": self.t}


def test_declared_ranges_are_checked_for_set_and_drawn_values(monkeypatch):
    monkeypatch.setitem(MODELS, "Ranged", RangedModel)
    data = {"name": "r", "time": {"start": 0, "stop": 2, "step": 1}, "instances": {"r": {"model": "Ranged"}}}
    for value in ("90 deg", "-90 deg", "0 rad"):  # the bounds are in range
        data["parameters"] = {"latitude0": value}
        assert scenario_from_dict(data).instances["r"].parameters["latitude0"] == parse_quantity(value, "rad")
    data["parameters"] = {"latitude0": "90.001 deg"}
    with pytest.raises(ScenarioError) as info:
        scenario_from_dict(data, source="r.yaml")
    assert str(info.value) == ("r.yaml: parameters.latitude0: '90.001 deg' is out of range: latitude0 must be in "
                               "[-90 deg, 90 deg] (Ranged declares it)")
    data["parameters"] = {"count": 0}
    with pytest.raises(ScenarioError, match=r"r\.yaml: parameters\.count: 0 is out of range: count must be >= 1 "
                                            r"\(Ranged declares it\)$"):
        scenario_from_dict(data, source="r.yaml")
    from ginscal.orchestrator.cosim import run_scenario

    data["parameters"] = {}
    data["random"] = {"seed": 3, "normal": {"r.latitude0": "1000 deg"}}
    scenario = scenario_from_dict(data)
    drawn = scenario.drawn(0)["r", "latitude0"]
    result = run_scenario(scenario, "direct")
    assert result.status == (f"failed: instance r failed at t = 0 s: parameter latitude0 = {drawn!r} drawn for "
                             f"run 0 must be in [-90 deg, 90 deg] (Ranged declares it)")
    assert len(result.time) == 0


def test_monte_carlo_section(tmp_path):
    paper = Path(__file__).resolve().parent.parent / "scenarios" / "paper_east_1500.yaml"
    s = load_scenario(paper)
    assert (s.monte_carlo.runs, s.monte_carlo.record_every) == (100, 10.0)
    text = paper.read_text()
    for bad, field in (("runs: 0", "monte_carlo.runs"), ("runs: -3", "monte_carlo.runs"),
                       ("record_every: 10 ft", "monte_carlo.record_every"),
                       ("record_every: 0 s", "monte_carlo.record_every"),
                       ("repeats: 4", "monte_carlo")):
        f = tmp_path / "bad.yaml"
        key = bad.split(":")[0]
        f.write_text(text.replace("  runs: 100", f"  {bad}" if key == "runs" else f"  runs: 100\n  {bad}")
                     if key != "record_every" else text.replace("  record_every: 10 s", f"  {bad}"))
        with pytest.raises(ScenarioError) as error:
            load_scenario(f)
        assert field in str(error.value) and "\n" not in str(error.value)
