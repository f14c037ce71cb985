"""Draws besides zero-mean normals (docs/design.md §6): a normal with a mean, uniform, fixed, with units.

The new kinds come after the normal and seed draws of run k, so adding them
leaves those bit for bit; the resolved scenario of a run records the values.
"""
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy import stats

from ginscal.orchestrator.cosim import run_scenario
from ginscal.orchestrator.results.files import write_results
from ginscal.orchestrator.scenario import ScenarioError, load_scenario
from ginscal.orchestrator.scenario.quantities import parse_quantity

PAPER = Path(__file__).resolve().parent.parent / "scenarios" / "paper_east_1500.yaml"


def _paper(*sets):
    return load_scenario(PAPER, sets=list(sets))


def test_uniform_and_fixed_leave_the_normal_and_seed_draws_bit_for_bit():
    plain = _paper()
    more = _paper("random.uniform={truth.latitude0: [10 deg, 20 deg]}", "random.fixed={case1.prior_accel_bias_x: 50 ug}")
    for k in (0, 3, 17):
        a, b = plain.drawn(k), more.drawn(k)
        assert {key: b[key] for key in a} == a
        assert set(b) - set(a) == {("truth", "latitude0"), ("case1", "prior_accel_bias_x")}


def test_a_normal_with_a_mean_is_the_zero_mean_draw_shifted():
    plain = _paper()
    shifted = _paper("random.normal.gins.gyro_bias_z={mean: 0.5 deg/h, sigma: 0.1 deg/h}")
    assert dict(shifted.random.means) == {("gins", "gyro_bias_z"): parse_quantity("0.5 deg/h", "rad/s")}
    for k in range(5):
        a, b = plain.drawn(k), shifted.drawn(k)
        assert b["gins", "gyro_bias_z"] == a["gins", "gyro_bias_z"] + parse_quantity("0.5 deg/h", "rad/s")
        assert {key: v for key, v in b.items() if key != ("gins", "gyro_bias_z")} == \
            {key: v for key, v in a.items() if key != ("gins", "gyro_bias_z")}


def test_uniform_draws_are_uniform_in_their_bounds_in_si():
    s = _paper("random.uniform.gins.height0={low: -1 ft, high: 3 ft}")
    values = np.array([s.drawn(k)["gins", "height0"] for k in range(2000)]) / parse_quantity("1 ft", "m")
    assert values.min() >= -1.0 and values.max() < 3.0
    assert stats.kstest(values, stats.uniform(-1.0, 4.0).cdf).pvalue > 1e-3


def test_fixed_is_the_same_in_every_run_and_the_resolved_scenario_records_the_values(tmp_path):
    s = _paper("time.stop=30 s", "random.fixed.gins.velocity_quantum=0.1 ft/s",
               "random.uniform.gins.height0=[100 ft, 200 ft]")
    assert {s.drawn(k)["gins", "velocity_quantum"] for k in range(4)} == {parse_quantity("0.1 ft/s", "m/s")}
    result = run_scenario(s, "direct", run_index=4)
    write_results(result, tmp_path)
    text = (tmp_path / "scenario.resolved.yaml").read_text()
    resolved = yaml.safe_load(text)["instances"]["gins"]["parameters"]
    assert parse_quantity(resolved["velocity_quantum"], "m/s") == s.drawn(4)["gins", "velocity_quantum"]
    assert parse_quantity(resolved["height0"], "m") == s.drawn(4)["gins", "height0"]
    assert result.parameters["gins"]["height0"] == s.drawn(4)["gins", "height0"]
    assert "# drawn fixed" in text and "# drawn, uniform in [" in text


@pytest.mark.parametrize("sets, field, message", [
    (["random.uniform.gins.height0=[3 ft, 1 ft]"], "random.uniform.gins.height0", "high must be >= low"),
    (["random.uniform.gins.height0={low: 1 ft, hihg: 2 ft}"], "random.uniform.gins.height0.hihg",
     "did you mean 'high'?"),
    (["random.normal.gins.gyro_bias_x={mean: 1 deg/h}"], "random.normal.gins.gyro_bias_x.sigma", "required field"),
    (["random.uniform.gins.gyro_bias_x=[1 deg/h, 2 deg/h]"], "random.uniform.gins.gyro_bias_x", "drawn twice"),
    (["random.fixed.gins.gyro_bias_x=1 deg/h"], "random.fixed.gins.gyro_bias_x", "drawn twice"),
    (["random.uniform.gins.seed=[1, 2]"], "random.uniform.gins.seed", "Integer parameter"),
    (["random.fixed.gins.height0=1 deg"], "random.fixed.gins.height0", "unit 'deg'"),
])
def test_bad_draws_are_one_line_naming_the_field(sets, field, message):
    with pytest.raises(ScenarioError) as error:
        _paper(*sets)
    text = str(error.value)
    assert "\n" not in text and f": {field}: " in text and message in text, text
