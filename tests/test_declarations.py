"""One source of truth for every variable: ranges, start values and the Table 1 σ come from the declarations."""
import math
import re

import pytest
from fmpy import read_model_description

from ginscal.components import MODELS
from ginscal.components.units import DISPLAY_UNITS, si_value
from ginscal.components.variables import POSITIVE, ParameterError
from ginscal.orchestrator.scenario.interfaces import builtin_interface, fmu_interface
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
