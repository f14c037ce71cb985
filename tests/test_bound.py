"""The Cramér–Rao bound of a scenario: components entry point, ``ginscal observability``, the MC summary.

docs/design.md §4b. The paper's scenario shortened to 600 s keeps it fast.
"""
import csv
import io
import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from ginscal.components.estimation import calibration_bound as cb, observability as ob
from ginscal.components.physics import ins
from ginscal.components.models.platform import GinsPlatformModel
from ginscal.components.physics.sensors import SENSOR_ERROR_NAMES, TABLE1_SIGMA
from ginscal.components.units import DISPLAY_UNITS, FOOT
from ginscal.orchestrator import cli
from ginscal.orchestrator.montecarlo import run_batch
from ginscal.orchestrator.montecarlo.summary import SUMMARY_CSV
from ginscal.orchestrator.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "scenarios" / "paper_east_1500.yaml"
STOP = 600.0
PRIOR = TABLE1_SIGMA.as_array()


def write_scenario(path: Path, edit=None) -> Path:
    data = yaml.safe_load(PAPER.read_text())
    data["name"] = "bound_test"
    data["time"]["stop"] = f"{STOP:g} s"
    if edit:
        edit(data)
    path.write_text(yaml.safe_dump(data, sort_keys=False, allow_unicode=True))
    return path


@pytest.fixture(scope="module")
def scenario_file(tmp_path_factory) -> Path:
    return write_scenario(tmp_path_factory.mktemp("scenario") / "bound_test.yaml")


@pytest.fixture(scope="module")
def command(scenario_file, tmp_path_factory):
    """``ginscal observability`` on the 600 s scenario: (exit status, OUTDIR, stdout)."""
    out = tmp_path_factory.mktemp("observability") / "out"
    capture = pytest.MonkeyPatch()
    stdout = io.StringIO()
    capture.setattr(sys, "stdout", stdout)
    try:
        status = cli.main(["observability", str(scenario_file), "-o", str(out)])
    finally:
        capture.undo()
    return status, out, stdout.getvalue()


def _gins(**extra) -> dict:
    p = GinsPlatformModel.default_parameters()
    p["velocity_quantum"] = 0.15 * FOOT
    p.update(extra)
    return p


def _conditioning_rtol(bound) -> float:
    """σ without the prior from two factorizations of the whitened stack: its singular values carry an
    absolute error ~ ε s_max, so J⁻¹ agrees to ~ n ε s_max/s_min = n ε √cond(D J D)."""
    return 11 * ob.EPS * math.sqrt(bound.condition)


def _bayesian_rtol(bound) -> float:
    """σ with the prior: an absolute error ε s_max in s moves 1/(s² + 1) by at most ~ 2 ε s_max
    relative (at s = 1), so the two agree to ~ n ε √(λ_max + 1), λ = s² the eigenvalues of D J D."""
    return 11 * ob.EPS * math.sqrt(bound.eigenvalues[-1] + 1.0)


# --- components --------------------------------------------------------------------------------

def test_sigma_over_time_is_the_bound_of_the_samples_up_to_each_time():
    p = _gins()
    site = ins.Site.at(p["latitude0"], p["longitude0"], p["height0"])
    x0 = ins.initial_state(site, p["v0_north"], p["v0_east"])
    _, s = ob.sensitivities(site, x0, 1.0, 400, 1, np.zeros(11))
    r = ob.measurement_noise(p["position_quantum"], p["velocity_quantum"])
    upto = np.arange(401)
    bayes, unbiased = ob.sigma_over_time(s[:, :4], r, PRIOR, upto)
    np.testing.assert_allclose(bayes[0], PRIOR, rtol=1e-15)             # S_0 = 0: the prior alone
    assert np.all(np.isinf(unbiased[:2]))                                # 8 non-zero rows < 11 unknowns
    picked = np.array([2, 50, 150, 400])
    reference = ob.bayesian_sigma(ob.information_factor(s[:, :4], r, PRIOR, upto=picked), PRIOR)
    for k, ref in zip(picked, reference):
        b = ob.crb_from_sensitivities(s[:k + 1, :4], r, PRIOR)
        np.testing.assert_allclose(bayes[k], ref, rtol=_bayesian_rtol(b))
        np.testing.assert_allclose(bayes[k], b.sigma_bayes, rtol=_bayesian_rtol(b))
        if math.isfinite(b.condition):
            np.testing.assert_allclose(unbiased[k], b.sigma, rtol=_conditioning_rtol(b))
        else:
            assert np.all(np.isinf(unbiased[k]))
    # Σ_k V_ik² = 1 to a few ulp: σ with the prior is at most the prior to that round-off
    assert np.all(bayes <= PRIOR * (1.0 + 11 * ob.EPS)) and np.all(unbiased >= bayes)
    assert np.all(np.diff(bayes, axis=0) <= 11 * ob.EPS * bayes[1:])   # information only accumulates


def test_injections_during_the_test_are_those_of_the_platform():
    """Sensitivities with a north injection at 100 s: the GinsPlatform's run and its central differences."""
    steps, theta = 400, np.random.default_rng(3).standard_normal(11) * PRIOR
    p = _gins(velocity_quantum=0.0, position_quantum=0.0, injection1_time=100.0, injection1_v_north=500 * FOOT)
    site = ins.Site.at(p["latitude0"], p["longitude0"], p["height0"])
    schedule = ins.injection_schedule(p)
    x0 = ins.initial_state(site, p["v0_north"], p["v0_east"])

    def platform(values: np.ndarray) -> np.ndarray:
        model = GinsPlatformModel({**p, **dict(zip(SENSOR_ERROR_NAMES, values))})
        rows = [model.x.copy()]
        for k in range(steps):
            model.do_step(float(k), 1.0)
            rows.append(model.x.copy())
        return np.array(rows)

    x, s = ob.scheduled_sensitivities(site, x0, 1.0, steps, 1, theta, schedule)
    ref = platform(theta)
    assert ref[100, 2] - ref[99, 2] > 400 * FOOT                          # the injection, at t = 100 s
    assert np.all(np.abs(x - ref) <= 1e-15 * np.sqrt(steps) * np.abs(ref).max(axis=0))
    for j, name in enumerate(SENSOR_ERROR_NAMES):
        plus, minus = theta.copy(), theta.copy()
        plus[j] += PRIOR[j]
        minus[j] -= PRIOR[j]
        fd = (platform(plus)[:, :4] - platform(minus)[:, :4]) / (2.0 * PRIOR[j])
        scale = np.array([6.37e6, 6.37e6, 1.0, 1.0])                    # position × R [m], velocity [m/s]
        err = np.linalg.norm((fd - s[:, :4, j]) * scale) / np.linalg.norm(s[:, :4, j] * scale)
        assert err <= 1e-6, f"{name}: relative difference {err:.2e}"


def test_a_slot_at_time_zero_is_the_initial_velocity():
    a = cb.report_for(_gins(), 0.0, 120.0, 1.0)
    b = cb.report_for(_gins(v0_east=0.0, injection2_v_east=_gins()["v0_east"]), 0.0, 120.0, 1.0)
    np.testing.assert_array_equal(a.report.sigma_t, b.report.sigma_t)
    np.testing.assert_array_equal(a.unbiased_sigma_t, b.unbiased_sigma_t)
    c = cb.report_for(_gins(injection1_time=60.0, injection1_v_north=100 * FOOT), 0.0, 120.0, 1.0)
    np.testing.assert_array_equal(c.report.sigma_t[:61], a.report.sigma_t[:61])   # the same test until then
    assert not np.array_equal(c.report.sigma_t[61:], a.report.sigma_t[61:])


def test_report_for_takes_the_priors_and_the_sub_steps():
    base = cb.report_for(_gins(), 0.0, 100.0, 1.0)
    wider = cb.report_for(_gins(), 0.0, 100.0, 1.0, prior={"gyro_bias_x": 2 * PRIOR[0], "not_a_sensor": 1.0})
    np.testing.assert_array_equal(wider.report.prior[1:], PRIOR[1:])
    assert wider.report.prior[0] == 2 * PRIOR[0] and wider.report.sigma_t[-1, 0] > base.report.sigma_t[-1, 0]
    np.testing.assert_allclose(wider.unbiased_sigma_t[-1], base.unbiased_sigma_t[-1],
                               rtol=_conditioning_rtol(base.report.bound))   # J itself has no prior
    assert cb.report_for(_gins(max_step=0.25), 0.0, 10.0, 1.0).substeps == 4
    assert base.process_noise == {} and base.budget is None


def test_with_process_noise_the_report_is_the_posterior_bound_of_the_same_test():
    """report_for with a random walk is :func:`posterior_bound` of the test it rebuilds (the same calls, so
    the same bits), above the quantization-only bound, and its budget's total is its final σ."""
    from ginscal.components.estimation import posterior_bound as pcrb

    walk = 1e-6                                   # rad/√s ≈ 0.0034 deg/√h
    noisy = cb.report_for(_gins(gyro_random_walk=walk), 0.0, 100.0, 1.0, budget=True)
    assert noisy.process_noise == {"gyro_random_walk": walk}
    p = _gins(gyro_random_walk=walk)
    site = ins.Site.at(p["latitude0"], p["longitude0"], p["height0"])
    noise = pcrb.NoiseModel.of(p)
    direct = pcrb.posterior_bound(site, ins.initial_state(site, p["v0_north"], p["v0_east"]), 1.0, 100, 1, noise,
                                  PRIOR)
    np.testing.assert_array_equal(noisy.report.sigma_t, direct.sigma)
    np.testing.assert_array_equal(noisy.budget.total, direct.sigma[-1])
    quiet = cb.report_for(_gins(), 0.0, 100.0, 1.0)
    # more noise never lowers the bound; the two paths agree to ~1e-10 at equal noise (test_posterior_bound)
    assert np.all(noisy.report.sigma_t[-1] >= quiet.report.sigma_t[-1] * (1 - 1e-9))
    np.testing.assert_allclose(noisy.report.bound.sigma_bayes, direct.sigma[-1], rtol=11 * ob.EPS)
    assert np.all(noisy.unbiased_sigma_t[-1] >= noisy.report.sigma_t[-1])   # the prior only adds information


@pytest.mark.parametrize("parameters, prior, message", [
    ({"latitude0": 0.6}, None, "lack longitude0"),
    (_gins(position_quantum=0.0), None, "position_quantum must be > 0"),
    (_gins(accel_random_walk=-1.0), None, "accel_random_walk must be finite and >= 0"),
    (_gins(gyro_bias_instability=1e-9, gyro_bias_correlation_time=0.0), None, "gyro_bias_correlation_time must"),
    (_gins(), {"accel_bias_x": 0.0}, "accel_bias_x must be > 0"),
])
def test_report_for_refuses_what_has_no_bound(parameters, prior, message):
    with pytest.raises(ValueError, match=message):
        cb.report_for(parameters, 0.0, 10.0, 1.0, prior=prior)


# --- ginscal observability ----------------------------------------------------------------------

def test_the_table_is_the_components_computation(command, scenario_file):
    status, out, stdout = command
    assert status == 0
    data = json.loads((out / "observability.json").read_text())
    [entry] = data["bounds"]
    assert entry["source"] == "gins" and entry["estimators"] == ["case1", "case2", "case3", "batch"]
    scenario = load_scenario(scenario_file)
    gins = scenario.resolved_parameters(0)["gins"]
    prior = {n: scenario.resolved_parameters(0)["case1"][f"prior_{n}"] for n in SENSOR_ERROR_NAMES}
    expected = cb.report_for(gins, 0.0, STOP, 1.0, prior)
    rows = {row["parameter"]: row for row in entry["parameters"]}
    assert list(rows) == list(SENSOR_ERROR_NAMES)
    for i, name in enumerate(SENSOR_ERROR_NAMES):
        row, factor = rows[name], DISPLAY_UNITS[rows[name]["unit"]].factor
        assert row["crb_sigma_si"] == expected.report.sigma_t[-1, i]
        assert row["crb_sigma"] == expected.report.sigma_t[-1, i] / factor
        assert row["prior_si"] == PRIOR[i]
        for key, f in (("t_10pct_s", 0.1), ("t_1pct_s", 0.01)):
            t = expected.report.time_to_fraction(f)[i]
            assert row[key] == (None if math.isnan(t) else t)
            t = expected.unbiased_time_to_fraction(f)[i]
            assert row[f"unbiased_{key}"] == (None if math.isnan(t) else t)
        assert f"| {name} | {row['unit']} | {row['prior']:.4g} | {row['crb_sigma']:.4g} |" in stdout
    np.testing.assert_array_equal(entry["correlation"], expected.report.bound.correlation)
    assert entry["condition_number"] == expected.report.bound.condition
    assert f"condition number {expected.report.bound.condition:.3g}" in stdout
    # independently: the scenario's test built by hand, its bound from the SVD of the whitened stack
    site = ins.Site.at(36.4 * math.pi / 180, 127.4 * math.pi / 180, 0.0)
    _, s = ob.sensitivities(site, ins.initial_state(site, 0.0, -1500 * FOOT), 1.0, int(STOP), 1, np.zeros(11))
    hand = ob.crb_from_sensitivities(s[:, :4], ob.measurement_noise(velocity_quantum=0.15 * FOOT), PRIOR)
    np.testing.assert_allclose([rows[n]["crb_sigma_si"] for n in SENSOR_ERROR_NAMES], hand.sigma_bayes,
                               rtol=_bayesian_rtol(hand))


def test_the_bound_is_below_the_prior_and_only_falls(command):
    _, out, _ = command
    [entry] = json.loads((out / "observability.json").read_text())["bounds"]
    for row in entry["parameters"]:
        assert row["crb_over_prior"] <= 1.0 and row["crb_sigma_si"] <= row["prior_si"]
        assert row["unbiased_sigma_si"] is None or row["unbiased_sigma_si"] >= row["crb_sigma_si"]
    over = entry["over_time"]
    assert over["duration_s"] == [float(k) for k in range(int(STOP) + 1)]          # 601 ≤ 1000: every sample
    for name, row in zip(SENSOR_ERROR_NAMES, entry["parameters"]):
        sigma = np.array(over["crb_sigma_si"][name])
        assert sigma[0] == row["prior_si"] and sigma[-1] == row["crb_sigma_si"]
        assert np.all(np.diff(sigma) <= 11 * ob.EPS * sigma[1:])                 # information only accumulates
        reached = np.flatnonzero(sigma <= 0.1 * row["prior_si"])
        assert row["t_10pct_s"] == (over["duration_s"][reached[0]] if reached.size else None)


def test_the_csv_md_and_figures_are_written(command):
    _, out, stdout = command
    entry = json.loads((out / "observability.json").read_text())["bounds"][0]
    with open(out / "observability.csv", newline="", encoding="utf-8") as f:
        table = list(csv.DictReader(f))
    assert [r["parameter"] for r in table] == list(SENSOR_ERROR_NAMES)
    for r, row in zip(table, entry["parameters"]):
        assert float(r["crb_sigma"]) == row["crb_sigma"] and r["unit"] == row["unit"]
        assert (r["t_1pct_s"] == "") == (row["t_1pct_s"] is None)
    md = (out / "observability.md").read_text()
    assert "| gyro_bias_x | deg/h |" in md and "## Correlation matrix" in md
    for name in ("observability_crb.png", "observability_correlation.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    weakest = entry["weakest"][0]["direction"]
    assert weakest in stdout and "Weakest directions" in stdout and "Largest correlations" in stdout
    assert "wrote observability.json, observability.csv, observability.md" in stdout


NOISY_SETS = ("parameters.gyro_random_walk=0.001 deg/sqrt(h)", "parameters.accel_random_walk=10 ug/sqrt(Hz)",
              "parameters.gyro_bias_instability=0.003 deg/h")


@pytest.fixture(scope="module")
def noisy_command(tmp_path_factory):
    """``ginscal observability`` of the 600 s scenario at navigation grade with gyro bias instability."""
    path = write_scenario(tmp_path_factory.mktemp("noisy") / "bound_test.yaml")
    out = tmp_path_factory.mktemp("observability_noisy") / "out"
    capture = pytest.MonkeyPatch()
    stdout = io.StringIO()
    capture.setattr(sys, "stdout", stdout)
    try:
        status = cli.main(["observability", str(path), "-o", str(out)]
                          + [a for s in NOISY_SETS for a in ("--set", s)])
    finally:
        capture.undo()
    return status, out, stdout.getvalue(), load_scenario(path, sets=NOISY_SETS)


def test_with_noise_observability_prints_the_posterior_bound_and_its_error_budget(noisy_command):
    status, out, stdout, scenario = noisy_command
    assert status == 0 and "Posterior Cramér–Rao bound" in stdout and "Error budget" in stdout
    assert "gyro_random_walk = 0.001 " in stdout and "gyro_bias_instability = 0.003 " in stdout
    gins = scenario.resolved_parameters(0)["gins"]
    prior = {n: scenario.resolved_parameters(0)["case1"][f"prior_{n}"] for n in SENSOR_ERROR_NAMES}
    expected = cb.report_for(gins, 0.0, STOP, 1.0, prior, budget=True)
    [entry] = json.loads((out / "observability.json").read_text())["bounds"]
    assert [row["crb_sigma_si"] for row in entry["parameters"]] == expected.report.sigma_t[-1].tolist()
    budget = entry["error_budget"]
    assert budget["all_sigma_si"] == expected.budget.total.tolist() == expected.report.sigma_t[-1].tolist()
    assert budget["sigma_si"]["accel BI"] == [None] * 11           # not in this scenario's noise
    with open(out / "observability_budget.csv", newline="", encoding="utf-8") as f:
        table = list(csv.DictReader(f))
    assert [r["parameter"] for r in table] == list(SENSOR_ERROR_NAMES)
    for i, r in enumerate(table):
        alone = [float(r[s]) for s in ("quantization", "ARW", "VRW", "gyro BI")]
        # adding a noise source never lowers the bound: all ≥ each source alone (to round-off)
        assert float(r["all"]) >= max(alone) * (1 - 1e-9)
        assert r["accel BI"] == "" and r["limiting"] == expected.budget.limiting[i]
        assert f"| {r['parameter']} | {r['unit']} |" in stdout and r["limiting"] in stdout
    assert (out / "observability_budget.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def _no_estimator(data):
    data["instances"] = {k: v for k, v in data["instances"].items() if k in ("gins", "truth")}
    data["connections"] = []
    data.pop("random")  # its draws take their σ from case3's priors


def _no_position_noise(data):
    data["instances"]["gins"].setdefault("parameters", {})["position_quantum"] = "0 rad"


@pytest.mark.parametrize("edit, message", [(_no_estimator, "no instance estimates another's parameters"),
                                           (_no_position_noise, "instance gins (model GinsPlatform): position_quantum must be > 0")])
def test_a_scenario_without_a_bound_exits_2_with_one_line(edit, message, tmp_path, capsys):
    path = write_scenario(tmp_path / "s.yaml", edit)
    assert cli.main(["observability", str(path), "-o", str(tmp_path / "out")]) == 2
    errors = [line for line in capsys.readouterr().err.splitlines() if line.startswith("ginscal: error:")]
    assert len(errors) == 1 and message in errors[0]
    assert not (tmp_path / "out").exists()


# --- the Monte Carlo summary -----------------------------------------------------------------------

def test_the_summary_crb_is_that_of_observability(command, scenario_file, tmp_path):
    _, out, _ = command
    [entry] = json.loads((out / "observability.json").read_text())["bounds"]
    crb = {row["parameter"]: row for row in entry["parameters"]}
    batch = tmp_path / "batch"
    result = run_batch(load_scenario(scenario_file), batch, 2, workers=0, backend="direct", figures=False)
    assert result.finished == [0, 1]
    with open(batch / SUMMARY_CSV, newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    assert {r["instance"] for r in rows} == {"case1", "case2", "case3", "batch"}
    for r in (r for r in rows if r["parameter"] != "all"):  # "all": the full-NEES row of each estimator
        assert float(r["crb_sigma"]) == crb[r["parameter"]]["crb_sigma"]
        assert float(r["crb_over_prior"]) == crb[r["parameter"]]["crb_sigma"] / float(r["prior_sigma"])
        assert float(r["rms_over_crb"]) == float(r["rms_error"]) / float(r["crb_sigma"])
    assert "| CRB σ | CRB/prior | RMS/CRB |" in (batch / "summary.md").read_text()


def test_observability_takes_set_overrides(tmp_path):
    """`--set` reaches the observability command like `run`: a shorter test gives a larger bound."""
    import json
    import subprocess
    import sys

    def crb(stop, out):
        done = subprocess.run([sys.executable, "-m", "ginscal", "observability", str(PAPER), "-o", str(out),
                               "--no-figures", "--set", f"time.stop={stop} s"], capture_output=True, text=True)
        assert done.returncode == 0, done.stderr
        return json.loads((out / "observability.json").read_text())

    short, long_ = crb(300, tmp_path / "a"), crb(600, tmp_path / "b")
    assert (short["time"]["stop_s"], long_["time"]["stop_s"]) == (300.0, 600.0)
    sigma = [[p["crb_sigma_si"] for p in r["bounds"][0]["parameters"]] for r in (short, long_)]
    assert all(b <= a for a, b in zip(*sigma)) and any(b < 0.5 * a for a, b in zip(*sigma))
