"""Monte Carlo figures: featured parameters from the models' declarations, readable titles, visible curves."""
from pathlib import Path

import numpy as np
import pytest
import yaml

from ginscal.components.physics.sensors import SENSOR_ERROR_NAMES
from ginscal.components.units import DISPLAY_UNITS
from ginscal.orchestrator.montecarlo.curves import Pair
from ginscal.orchestrator.montecarlo.figures import (DecadeFormatter, featured_parameters, parameter_figure,
                                                     replace_curves)
from ginscal.orchestrator.scenario import scenario_from_dict

PAPER = Path(__file__).resolve().parent.parent / "scenarios" / "paper_east_1500.yaml"
PAIRS = tuple(Pair(f"case{k}", "CalibrationFilter", n, "gins", "1", np.nan, n)
              for k in (1, 2, 3) for n in SENSOR_ERROR_NAMES)


def _paper(**parameters):
    data = yaml.safe_load(PAPER.read_text())
    data["parameters"].update(parameters)
    return scenario_from_dict(data, source="p.yaml")


@pytest.mark.parametrize("parameters, featured", [
    ({}, ["gyro_bias_x", "accel_bias_y"]),  # the paper's east injection: its Fig. 1 and 2
    ({"v0_east": "0 ft/s", "v0_north": "-1500 ft/s"}, ["gyro_bias_y", "accel_bias_x"]),
    ({"v0_east": "0 ft/s", "injection2_time": "100 s", "injection2_v_north": "10 ft/s"},
     ["gyro_bias_y", "accel_bias_x"]),
    ({"v0_north": "5 ft/s"}, ["gyro_bias_x", "accel_bias_y", "gyro_bias_y", "accel_bias_x"]),
    ({"v0_east": "0 ft/s"}, []),  # nothing injected: only the grid figure
])
def test_featured_parameters_follow_the_injection_axis(parameters, featured):
    assert featured_parameters(_paper(**parameters), PAIRS) == featured
    assert featured_parameters(_paper(**parameters), [p for p in PAIRS if p.parameter != "accel_bias_y"]) == \
        [n for n in featured if n != "accel_bias_y"]  # only estimated parameters


def test_a_parameter_figure_keeps_its_title_and_its_coinciding_curves_visible():
    time = np.arange(0.0, 5001.0, 10.0)
    same = (np.exp(-time / 1000.0) * 50e-6 * 9.80665, np.full(time.shape, 40e-6 * 9.80665))
    curves = {f"case{k}": same for k in (1, 2, 3)}  # three cases exactly on top of each other
    long_title = "Bias of the y (east) accelerometer (accel_bias_y): estimation error, second half"
    fig = parameter_figure(time, curves, DISPLAY_UNITS["µg"].factor, "µg", long_title, 100)
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    ax = fig.axes[0]
    box, frame = ax.title.get_window_extent(renderer), fig.bbox
    assert frame.x0 <= box.x0 and box.x1 <= frame.x1 and box.y1 <= frame.y1  # not clipped
    assert ax.get_ylabel().startswith("[µg]")
    lines = ax.get_lines()
    assert len(lines) == 6
    styles = {(line.get_color(), line.get_marker(), line.get_linestyle()) for line in lines}
    assert len(styles) == 6  # every curve its own look
    marked = [tuple(np.asarray(line.get_xdata())[slice(*line.get_markevery()[:1], None, line.get_markevery()[1])])
              for line in lines]
    assert all(len(m) >= 5 for m in marked)
    assert len({m[0] for m in marked}) == 6  # markers at different times: none hidden under another
    assert np.allclose(lines[0].get_ydata(), same[0] / DISPLAY_UNITS["µg"].factor)


def test_a_figure_given_other_curves_equals_one_drawn_afresh_with_them():
    time = np.arange(0.0, 5001.0, 10.0)
    curves = {f"case{k}": (np.exp(-time / (500.0 * k)) * 1e-3 + 1e-7, np.full(time.shape, 2e-5 * k),
                           np.exp(-time / 400.0) * 1e-3 + 1e-8) for k in (1, 2, 3)}
    late = time >= 2500.0
    second = {label: tuple(c[late] for c in curve) for label, curve in curves.items()}
    reused = parameter_figure(time, curves, 1.0, "1", "x", 100)
    replace_curves(reused.axes[0], time[late], second, 1.0)
    fresh = parameter_figure(time[late], second, 1.0, "1", "x", 100)
    for fig in (reused, fresh):
        fig.canvas.draw()
    a, b = reused.axes[0], fresh.axes[0]
    assert a.get_xlim() == b.get_xlim() and a.get_ylim() == b.get_ylim()
    assert len(a.get_lines()) == len(b.get_lines()) == 7
    for x, y in zip(a.get_lines(), b.get_lines()):
        assert np.array_equal(x.get_xdata(), y.get_xdata()) and np.array_equal(x.get_ydata(), y.get_ydata())
        assert (x.get_label(), x.get_color(), x.get_linestyle(), x.get_marker(), x.get_markevery()) == \
            (y.get_label(), y.get_color(), y.get_linestyle(), y.get_marker(), y.get_markevery())
    assert [t.get_text() for t in a.get_legend().get_texts()] == [t.get_text() for t in b.get_legend().get_texts()]
    assert [t.get_text() for t in a.get_yticklabels()] == [t.get_text() for t in b.get_yticklabels()]


def test_log_axis_labels_decades_in_plain_text_with_superscripts():
    from matplotlib.ticker import LogFormatterSciNotation
    mine = DecadeFormatter()
    assert [mine(x) for x in (1e-12, 1e-3, 1.0, 10.0, 1e10)] == ["10⁻¹²", "10⁻³", "10⁰", "10¹", "10¹⁰"]
    assert mine(2e-3) == LogFormatterSciNotation()(2e-3)  # not a decade: as matplotlib's
