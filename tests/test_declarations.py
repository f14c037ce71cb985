"""One source of truth for every variable: ranges, start values and the Table 1 σ come from the declarations."""
import math
import re
from pathlib import Path

import pytest
import yaml
from fmpy import read_model_description

from ginscal.components import MODELS
from ginscal.components.physics.sensors import SENSOR_ERROR_NAMES, TABLE1_SIGMA
from ginscal.components.units import DISPLAY_UNITS, si_value
from ginscal.components.variables import POSITIVE, ParameterError
from ginscal.orchestrator.scenario.interfaces import builtin_interface, fmu_interface
from ginscal.orchestrator.scenario import ScenarioError, load_scenario, scenario_from_dict
from ginscal.orchestrator.scenario.quantities import format_quantity, parse_quantity

PARAMETERS = [(m, v) for m in MODELS.values() for v in m.of_causality("parameter")]
NOT_DECIMAL = {"position_quantum": 2.0 * math.pi / 2**32}
"""Defaults that are no decimal number in any unit (a 32-bit binary angle), with their value."""


def _written(v) -> str:
    """The default as a user writes it: in the display unit, fewest digits that give it back."""
    unit = v.display_unit if v.display_unit in DISPLAY_UNITS else v.unit
    return format_quantity(float(v.start), unit)


@pytest.mark.parametrize("model, v", [(m, v) for m, v in PARAMETERS if v.type == "Real"],
                         ids=lambda x: getattr(x, "name", ""))
def test_every_real_default_is_the_parsed_value_of_a_decimal_in_its_display_unit(model, v):
    """-1500 ft/s is declared −457.2 m/s, not −457.20000000000005 (= -1500.0000000000002 ft/s)."""
    if v.name in NOT_DECIMAL:
        assert v.start == NOT_DECIMAL[v.name]
        return
    text = _written(v)
    digits = len(re.sub(r"[^0-9]", "", text.split()[0]).strip("0"))
    assert digits <= 12, f"{model.name}.{v.name} default {v.start!r} is {text}: not a decimal as written"
    assert parse_quantity(text, v.unit) == v.start


def test_si_value_is_the_decimal_exact_product_and_takes_no_float():
    assert si_value("-1500", "ft/s") == -457.2 != -1500 * 0.3048
    assert si_value("0.15", "ft/s") == 0.04572 != 0.15 * 0.3048
    assert parse_quantity("-1500 ft/s", "m/s") == si_value("-1500", "ft/s")
    with pytest.raises(TypeError):
        si_value(0.15, "ft/s")


def test_the_fmu_xml_declares_exactly_the_defaults_and_ranges(built_fmus):
    """A third-party master reads the same start, min and max as the orchestrator and the constructor."""
    for name, path in built_fmus.items():
        md = {sv.name: sv for sv in read_model_description(str(path)).modelVariables}
        for v in MODELS[name].of_causality("parameter"):
            sv = md[v.name]
            assert (float(sv.start) if v.type == "Real" else int(sv.start)) == v.start, v.name
            for bound in ("min", "max"):
                declared = getattr(v, bound)
                written = getattr(sv, bound)
                assert (written is None) == (declared is None), (name, v.name, bound)
                if declared is not None:
                    assert float(written) == declared, (name, v.name, bound)
        fmu_ranges = fmu_interface(path).ranges
        assert fmu_ranges == {k: r for k, r in builtin_interface(name).ranges.items() if k in fmu_ranges}
        assert set(fmu_ranges) == set(builtin_interface(name).ranges)


@pytest.mark.parametrize("model, v", [(m, v) for m, v in PARAMETERS if v.min is not None or v.max is not None],
                         ids=lambda x: getattr(x, "name", ""))
def test_every_model_refuses_exactly_what_its_declaration_excludes(model, v):
    """The constructor's one check (check_declared) and the declared bounds agree, at the bound and just past it."""
    for bound, outside in ((v.min, -1), (v.max, +1)):
        if bound is None:
            continue
        past = (bound + outside) if v.type == "Integer" else \
            (0.0 if bound == POSITIVE else math.nextafter(bound, outside * math.inf))
        model({v.name: bound})  # the bound itself is allowed (FMI min/max are inclusive)
        with pytest.raises(ParameterError) as info:
            model({v.name: past})
        assert info.value.name == v.name and str(info.value).startswith(f"{v.name} must be ")
        assert builtin_interface(model.name).range_violation(v.name, past) is not None
        assert builtin_interface(model.name).range_violation(v.name, bound) is None


# --------------------------------------------------------------------------- Table 1 in one place

PAPER = Path(__file__).resolve().parent.parent / "scenarios" / "paper_east_1500.yaml"


def _paper(normal=None, **case3):
    data = yaml.safe_load(PAPER.read_text())
    if normal is not None:
        data["random"]["normal"] = normal
    data["instances"]["case3"]["parameters"].update(case3)
    return data


def test_the_paper_draws_each_sensor_error_with_the_filter_prior_and_writes_no_sigma():
    raw = yaml.safe_load(PAPER.read_text())["random"]["normal"]
    assert raw == {"gins.*": "case3.prior_*"}
    sigma = dict(load_scenario(PAPER).random.normal)
    prior = MODELS["CalibrationFilter"].default_parameters()
    assert list(sigma) == [("gins", n) for n in SENSOR_ERROR_NAMES]  # declaration order: the draw order
    for n in SENSOR_ERROR_NAMES:
        assert sigma["gins", n] == getattr(TABLE1_SIGMA, n) == prior[f"prior_{n}"]
    assert getattr(TABLE1_SIGMA, "accel_bias_x") == parse_quantity("100 µg", "m/s2")  # Table 1, decimal-exact


def test_an_explicit_entry_overrides_the_pattern_in_its_place_of_the_draw_order():
    both = scenario_from_dict(_paper({"gins.*": "case3.prior_*", "gins.gyro_bias_x": "1 deg/h"}), source="p.yaml")
    pattern = scenario_from_dict(_paper({"gins.*": "case3.prior_*"}), source="p.yaml")
    assert [k for k, _ in both.random.normal] == [k for k, _ in pattern.random.normal]
    assert dict(both.random.normal)["gins", "gyro_bias_x"] == parse_quantity("1 deg/h", "rad/s")


def test_a_referenced_sigma_is_the_value_the_scenario_gives_the_parameter():
    s = scenario_from_dict(_paper({"gins.*": "case3.prior_*"}, prior_gyro_bias_x="0.5 deg/h"), source="p.yaml")
    assert dict(s.random.normal)["gins", "gyro_bias_x"] == parse_quantity("0.5 deg/h", "rad/s")
    s = scenario_from_dict(_paper({"gins.accel_bias_y": "case1.prior_accel_bias_y"}), source="p.yaml")
    assert s.random.normal == ((("gins", "accel_bias_y"), TABLE1_SIGMA.accel_bias_y),)


@pytest.mark.parametrize("normal, field, words", [
    ({"gins.gyro_bias_x": "case3.prior_accel_bias_x"}, "gins.gyro_bias_x", "is in 'm/s2', but gyro_bias_x"),
    ({"gins.gyro_bias_x": "case9.prior_gyro_bias_x"}, "gins.gyro_bias_x", "no instance 'case9'"),
    ({"gins.*": "case3.nothing_*"}, "gins.*", "case3 declares no parameter nothing_P"),
    ({"gins.*": "0.1 deg/h"}, "gins.*", "takes a pattern 'instance.prefix*'"),
])
def test_a_bad_reference_is_one_line_naming_the_entry(normal, field, words):
    with pytest.raises(ScenarioError) as info:
        scenario_from_dict(_paper(normal), source="p.yaml")
    assert str(info.value).startswith(f"p.yaml: random.normal.{field}: ") and words in str(info.value), \
        str(info.value)
