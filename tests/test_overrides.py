"""``--set PATH=VALUE``: every instance parameter is reachable by its path, unknown paths are refused.

:func:`ginscal.orchestrator.scenario.overrides.apply_overrides` works on the
parsed file, before it is validated; the resolved scenario is read back.
"""
from pathlib import Path

import pytest

from ginscal.orchestrator.scenario import ScenarioError, load_scenario, scenario_from_dict
from ginscal.orchestrator.scenario.overrides import apply_overrides, parse_set
from ginscal.orchestrator.scenario.quantities import parse_quantity
from ginscal.orchestrator.scenario.yaml_data import read_yaml_file

PAPER = Path(__file__).resolve().parent.parent / "scenarios" / "paper_east_1500.yaml"


def _a_new_value(variable):
    """A value the model accepts that differs from its default (Integers keep theirs: case, seed, counts)."""
    if variable.type == "Integer":
        return int(variable.start)
    return float(variable.start) * 0.75 + 1e-3 if variable.name != "latitude0" else 0.5


@pytest.mark.parametrize("form", ["full", "shorthand"])
def test_set_reaches_every_parameter_of_every_instance(form):
    data = read_yaml_file(PAPER)
    base = scenario_from_dict(data, source=str(PAPER), base_dir=PAPER.parent)
    for name, spec in base.instances.items():
        sets = {}
        for variable in spec.interface.of_causality("parameter"):
            path = (f"instances.{name}.parameters.{variable.name}" if form == "full"
                    else f"{name}.{variable.name}")
            sets[path] = _a_new_value(variable)
        resolved = scenario_from_dict(apply_overrides(data, sets, str(PAPER)), source=str(PAPER),
                                      base_dir=PAPER.parent)
        for variable in spec.interface.of_causality("parameter"):
            assert resolved.instances[name].parameters[variable.name] == _a_new_value(variable), \
                (name, variable.name)
        others = [n for n in base.instances if n != name]
        for other in others:  # an override of one instance leaves the others as the file says
            assert resolved.instances[other].parameters == base.instances[other].parameters


def test_set_strings_carry_units_and_reach_time_parameters_and_draws():
    sets = ["gins.v0_east=-500 ft/s", "time.stop=300 s", "parameters.latitude0=10 deg",
            "random.normal.gins.gyro_bias_x=0.02 deg/h", "random.seed=7", "monte_carlo.runs=3"]
    s = load_scenario(PAPER, sets=sets)
    assert s.instances["gins"].parameters["v0_east"] == parse_quantity("-500 ft/s", "m/s")
    assert s.instances["truth"].parameters["v0_east"] == parse_quantity("-1500 ft/s", "m/s")  # only gins
    assert s.stop == 300.0 and s.n_steps == 300
    assert s.instances["truth"].parameters["latitude0"] == parse_quantity("10 deg", "rad")
    assert dict(s.random.normal)["gins", "gyro_bias_x"] == parse_quantity("0.02 deg/h", "rad/s")
    assert s.random.seed == 7 and s.monte_carlo.runs == 3


def test_overrides_apply_in_order_and_leave_the_data_untouched():
    data = read_yaml_file(PAPER)
    before = repr(data)
    out = apply_overrides(data, ["time.stop=300 s", "time.stop=600 s"])
    assert out["time"]["stop"] == "600 s" and repr(data) == before


@pytest.mark.parametrize("text, hint", [
    ("gins.v0_eas=-500 ft/s", "did you mean 'v0_east'?"),
    ("instances.gins.parameters.gyro_bias_q=1", "did you mean 'gyro_bias_"),
    ("tme.stop=300 s", "did you mean 'time'?"),
    ("time.stpo=300 s", "did you mean 'stop'?"),
    ("parameters.latitud0=10 deg", "did you mean 'latitude0'?"),
    ("random.normal.gins.gyro_bias_w=1 deg/h", "did you mean 'gins.gyro_bias_"),
    ("case4.case=1", "did you mean 'case"),
])
def test_unknown_paths_are_refused_in_one_line_with_did_you_mean(text, hint):
    with pytest.raises(ScenarioError) as error:
        load_scenario(PAPER, sets=[text])
    message = str(error.value)
    assert "\n" not in message and message.startswith(f"{PAPER}: --set ")
    assert hint in message


@pytest.mark.parametrize("text", ["gins.v0_east", "=3", "gins.v0_east="])
def test_malformed_sets_are_refused(text):
    with pytest.raises(ScenarioError, match="--set"):
        parse_set(text)


def test_a_set_value_is_checked_like_the_files_own():
    with pytest.raises(ScenarioError, match=r"instances\.gins\.parameters\.v0_east: .*unit"):
        load_scenario(PAPER, sets=["gins.v0_east=-500 deg"])


def test_setting_a_schedule_replaces_the_injection_parameters_of_its_mapping():
    s = load_scenario(PAPER, sets=["parameters.injections=[{time: 0 s, v_north: -500 ft/s}, "
                                   "{time: 100 s, v_east: 200 ft/s}]"])
    for name in ("gins", "truth"):
        p = s.instances[name].parameters
        assert p["v0_east"] == 0.0 and p["v0_north"] == parse_quantity("-500 ft/s", "m/s")
        assert (p["injection1_time"], p["injection1_v_east"]) == (100.0, parse_quantity("200 ft/s", "m/s"))


def test_set_values_without_a_space_are_the_spaced_ones():
    tight = load_scenario(PAPER, sets=["time.stop=600s", "gins.v0_east=-500ft/s", "parameters.latitude0=10deg",
                                       "random.normal.gins.gyro_bias_x=0.02deg/h",
                                       "gins.gyro_random_walk=1e-3deg/sqrt(h)",
                                       "gins.accel_random_walk=10\u00b5g/sqrt(Hz)"])
    spaced = load_scenario(PAPER, sets=["time.stop=600 s", "gins.v0_east=-500 ft/s", "parameters.latitude0=10 deg",
                                        "random.normal.gins.gyro_bias_x=0.02 deg/h",
                                        "gins.gyro_random_walk=1e-3 deg/sqrt(h)",
                                        "gins.accel_random_walk=10 ug/sqrt(Hz)"])
    assert tight.stop == spaced.stop == 600.0 and tight.n_steps == 600
    for name, spec in spaced.instances.items():
        assert tight.instances[name].parameters == spec.parameters, name
    assert tight.random == spaced.random
    assert tight.instances["gins"].parameters["v0_east"] == parse_quantity("-500 ft/s", "m/s")


@pytest.mark.parametrize("unit", ["sec", "furlong"])
def test_a_set_unknown_unit_is_refused_alike_with_or_without_the_space(unit):
    def refusal(value):
        with pytest.raises(ScenarioError) as error:
            load_scenario(PAPER, sets=[f"time.stop={value}"])
        return str(error.value)
    spaced = refusal(f"600 {unit}")
    assert f"time.stop: unknown unit '{unit}'" in spaced and "\n" not in spaced
    assert refusal(f"600{unit}") == spaced.replace(f"'600 {unit}'", f"'600{unit}'")
