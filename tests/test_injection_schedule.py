"""The ``injections:`` syntax of a scenario (docs/design.md §3): onto v0 and the FMI slots, with units.

A single injection at t = 0 is the plain scenario bit for bit (run on the FMU
backend); a later one lands in a slot and moves the run at that time; more
entries than slots are refused in one line.
"""
from pathlib import Path

import numpy as np
import pytest

from ginscal.orchestrator.cosim import run_scenario
from ginscal.orchestrator.scenario import ScenarioError, load_scenario, scenario_from_dict
from ginscal.orchestrator.scenario.quantities import parse_quantity
from ginscal.orchestrator.scenario.yaml_data import read_yaml_file

PAPER = Path(__file__).resolve().parent.parent / "scenarios" / "paper_east_1500.yaml"


def ft_s(value):
    """``value`` ft/s in m/s, as the scenario reads it (decimal-exact)."""
    return parse_quantity(f"{value} ft/s", "m/s")


def _with_schedule(schedule, stop="60 s", where=("parameters",)):
    data = read_yaml_file(PAPER)
    data["time"]["stop"] = stop
    del data["parameters"]["v0_north"], data["parameters"]["v0_east"]
    node = data
    for key in where:
        node = node.setdefault(key, {})
    node["injections"] = schedule
    return scenario_from_dict(data, source=str(PAPER), base_dir=PAPER.parent)


def test_one_injection_at_t0_is_the_plain_scenario_bit_for_bit():
    plain = load_scenario(PAPER, sets=["time.stop=60 s"])
    scheduled = _with_schedule([{"time": "0 s", "v_east": "-1500 ft/s"}])
    assert scheduled.resolved_parameters(2) == plain.resolved_parameters(2)
    a, b = run_scenario(plain, "fmu", run_index=2), run_scenario(scheduled, "fmu", run_index=2)
    assert a.ok and b.ok and a.columns == b.columns
    # bit for bit (the batch analysis columns are NaN before the final row)
    assert np.array_equal(a.time, b.time) and np.array_equal(a.values, b.values, equal_nan=True)


def test_later_injections_fill_the_slots_in_order_and_reach_both_models():
    s = _with_schedule([{"time": "0 s", "v_east": "-1500 ft/s"}, {"time": "30 s", "v_north": "-1500 ft/s"},
                        {"time": "45 s", "v_north": "100 ft/s", "v_east": "200 ft/s"}])
    for name in ("gins", "truth"):
        p = s.instances[name].parameters
        assert p["v0_east"] == ft_s(-1500) and p["v0_north"] == 0.0
        assert (p["injection1_time"], p["injection1_v_north"], p["injection1_v_east"]) == (30.0, ft_s(-1500), 0.0)
        assert (p["injection2_time"], p["injection2_v_north"], p["injection2_v_east"]) == (45.0, ft_s(100), ft_s(200))
        assert p["injection3_v_north"] == p["injection3_v_east"] == p["injection4_v_east"] == 0.0
    run = run_scenario(s, "direct")
    v_north = run.values[:, run.columns.index("truth.v_north")]
    jump = np.diff(v_north)
    # the north injection shows as a step of -1500 ft/s at t = 30 s, on top of the smooth Schuler response
    assert jump[29] - jump[28] == pytest.approx(ft_s(-1500), rel=1e-6)


def test_no_entry_at_t0_means_no_initial_velocity_error():
    s = _with_schedule([{"time": "10 s", "v_east": "-1500 ft/s"}], where=("instances", "gins", "parameters"))
    p = s.instances["gins"].parameters
    assert p["v0_east"] == 0.0 and p["injection1_time"] == 10.0 and p["injection1_v_east"] == ft_s(-1500)


@pytest.mark.parametrize("schedule, field, message", [
    ([{"time": f"{10 * k} s", "v_east": "1 ft/s"} for k in range(6)], "parameters.injections",
     "5 injections after the one at t = 0, but GinsPlatform has 4 slots"),
    ([{"time": "10 s", "v_est": "1 ft/s"}], "parameters.injections[0].v_est", "did you mean 'v_east'?"),
    ([{"v_east": "1 ft/s"}], "parameters.injections[0].time", "required field missing"),
    ([{"time": "10 deg", "v_east": "1 ft/s"}], "parameters.injections[0].time", "unit 'deg'"),
    ([{"time": "-10 s", "v_east": "1 ft/s"}], "parameters.injections[0].time", "out of range"),
])
def test_bad_schedules_are_one_line(schedule, field, message):
    with pytest.raises(ScenarioError) as error:
        _with_schedule(schedule)
    text = str(error.value)
    assert "\n" not in text and f": {field}: " in text and message in text, text


def test_a_schedule_and_the_parameters_it_sets_together_are_refused():
    data = read_yaml_file(PAPER)
    data["parameters"]["injections"] = [{"time": "0 s", "v_east": "-1 ft/s"}]
    with pytest.raises(ScenarioError, match=r"parameters\.v0_north: v0_north is set by 'injections' too"):
        scenario_from_dict(data, source=str(PAPER), base_dir=PAPER.parent)
