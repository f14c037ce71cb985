"""Post-run analyses (the batch estimator as a scenario instance), the shared-noise warning, the full NEES."""
import csv
import json
import math
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
import yaml

from ginscal.components import MODELS
from ginscal.components.estimation import batch, observability
from ginscal.components.physics import ins
from ginscal.components.models.analyses import BatchCalibrationModel, uniform_step
from ginscal.components.models.platform import TrueModelModel
from ginscal.components.physics.sensors import CORRELATION_NAMES, CORRELATION_PAIRS, SENSOR_ERROR_NAMES
from ginscal.orchestrator.cosim import run_scenario
from ginscal.orchestrator.montecarlo.curves import BatchCurves, Pair
from ginscal.orchestrator.montecarlo.metrics import nees_bounds
from ginscal.orchestrator.montecarlo.nees import BLOCK, covariance_nees, full_nees
from ginscal.orchestrator.scenario import load_scenario, scenario_from_dict
from ginscal.orchestrator.scenario.quantities import from_si

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "scenarios" / "paper_east_1500.yaml"
STOP = 600.0
"""Seconds of the shortened paper test (the suite stays fast)."""


def ginscal(*args):
    return subprocess.run([sys.executable, "-m", "ginscal", *map(str, args)], capture_output=True, text=True,
                          timeout=300)


def short_paper(tmp_path: Path, edit=None) -> Path:
    data = yaml.safe_load(PAPER.read_text())
    data["time"]["stop"] = f"{STOP:g} s"
    if edit:
        edit(data)
    path = tmp_path / "paper_short.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False, allow_unicode=True))
    return path


@pytest.fixture(scope="module")
def short_run():
    """The paper's test shortened to 600 s, run once on the direct backend."""
    return run_scenario(load_scenario(PAPER).with_time(stop=STOP), backend="direct")


def test_analysis_columns_hold_the_result_in_the_last_row_only(short_run):
    r = short_run
    assert r.ok, r.status
    columns = [c for c in r.columns if c.startswith("batch.")]
    assert columns == [f"batch.{v.name}" for v in BatchCalibrationModel.of_causality("output")]
    block = r.values[:, [r.columns.index(c) for c in columns]]
    assert np.isnan(block[:-1]).all() and np.isfinite(block[-1]).all()
    assert r.column("batch.converged")[-1] == 1.0 and 1 <= r.column("batch.iterations")[-1] <= 20
    other = [i for i, c in enumerate(r.columns) if not c.startswith("batch.")]
    assert np.isfinite(r.values[:, other]).all()


def test_batch_result_equals_batch_calibration_run_directly_on_the_recorded_signals(short_run):
    r = short_run
    p = r.parameters["batch"]
    site = ins.Site.at(p["latitude0"], p["longitude0"], p["height0"])
    z = batch.measurement_record({n: r.column(f"gins.{n}") for n in batch.MEASUREMENT_NAMES},
                                 {n: r.column(f"truth.{n}") for n in batch.MEASUREMENT_NAMES})
    direct = batch.BatchCalibration(site, ins.initial_state(site, p["v0_north"], p["v0_east"]), 1.0, len(z) - 1,
                                    1, p["position_quantum"], p["velocity_quantum"],
                                    [p[f"prior_{n}"] for n in SENSOR_ERROR_NAMES]).estimate(z)
    for i, n in enumerate(SENSOR_ERROR_NAMES):
        assert r.column(f"batch.est_{n}")[-1] == direct.theta[i]
        assert r.column(f"batch.sigma_{n}")[-1] == direct.sigma[i]
    (a, b), name = CORRELATION_PAIRS[7], CORRELATION_NAMES[7]
    assert r.column(f"batch.{name}")[-1] == pytest.approx(
        direct.covariance[a, b] / (direct.sigma[a] * direct.sigma[b]), rel=1e-12)
    assert r.column("batch.cost")[-1] == direct.cost


def test_trajectory_of_the_batch_takes_the_injection_schedule_as_the_true_model_does():
    params = {"injection1_time": 7.0, "injection1_v_north": 3.0, "injection2_time": 12.0, "injection2_v_east": -2.0}
    model = TrueModelModel(params)
    recorded = [model.x.copy()]
    for k in range(20):
        model.do_step(float(k), 1.0)
        recorded.append(model.x.copy())
    analysis = BatchCalibrationModel(params)
    x, s = observability.scheduled_sensitivities(analysis.site, analysis.x0, 1.0, 20, 1, np.zeros(11), analysis.schedule)
    np.testing.assert_array_equal(x, np.array(recorded))
    assert x[7, 2] - x[6, 2] > 2.9  # the jump is there (and S ignores it: an additive constant)
    _, s_plain = observability.sensitivities(analysis.site, analysis.x0, 1.0, 6, 1, np.zeros(11))
    np.testing.assert_array_equal(s[:7], s_plain)


def test_analysis_refuses_a_non_uniform_time_grid_in_one_line():
    with pytest.raises(ValueError, match="not uniform") as error:
        uniform_step(np.array([0.0, 1.0, 2.5, 3.0]))
    assert "\n" not in str(error.value)
    assert uniform_step(10.0 + np.arange(5) * 0.5) == 0.5


def test_analyses_are_in_the_model_registry_but_are_not_fmus():
    from ginscal.fmus.build import select_models

    assert MODELS["BatchCalibration"].kind == "analysis"
    assert {m.kind for n, m in MODELS.items() if n != "BatchCalibration"} == {"cosim"}
    assert "BatchCalibration" not in select_models()


def test_estimator_noise_differing_from_the_gins_noise_warns_naming_both_values():
    data = yaml.safe_load(PAPER.read_text())
    assert load_scenario(PAPER).warnings == ()
    data["instances"]["case1"]["parameters"]["position_quantum"] = "0.01 arcsec"
    data["instances"]["batch"]["parameters"] = {"velocity_quantum": "0.3 ft/s"}
    warnings = scenario_from_dict(data, source="p.yaml").warnings
    assert len(warnings) == 2, warnings
    pq = "case1.position_quantum = 0.01 arcsec differs from gins.position_quantum = "
    assert warnings[0].startswith(f"p.yaml: instances.case1: {pq}")
    assert warnings[0].endswith("(the estimator's noise model must be the simulation's)")
    assert "batch.velocity_quantum = 0.3 ft/s differs from gins.velocity_quantum = 0.15 ft/s" in warnings[1]


def test_an_analysis_cannot_feed_an_input():
    from ginscal.orchestrator.scenario import ScenarioError

    data = yaml.safe_load(PAPER.read_text())
    data["connections"].append("batch.est_gyro_bias_x -> case1.gins_latitude")
    with pytest.raises(ScenarioError, match="batch is an analysis"):
        scenario_from_dict(data, source="p.yaml")


def test_run_cli_writes_the_batch_rows_and_explains_the_sigmas(tmp_path, short_run):
    out = tmp_path / "out"
    child = ginscal("run", short_paper(tmp_path), "--backend", "direct", "-o", out)
    assert child.returncode == 0, child.stderr
    summary = json.loads((out / "summary.json").read_text())
    final = summary["final"]
    with open(out / "estimates.csv", newline="") as f:
        rows = [r for r in csv.DictReader(f) if r["instance"] == "batch"]
    assert [r["parameter"] for r in rows] == list(SENSOR_ERROR_NAMES)
    for r in rows:
        si = final[f"batch.est_{r['parameter']}"]["value"]
        assert si == short_run.column(f"batch.est_{r['parameter']}")[-1]
        assert float(r["estimate"]) == from_si(si, r["unit"])
    assert final["batch.est_gyro_bias_x"]["value"] is not None and final["batch.converged"]["value"] == 1.0
    head = child.stdout.splitlines()[:2]
    assert head[0].startswith("σ of case1, case2, case3 (CalibrationFilter): "), head
    assert head[1].startswith("σ of batch (BatchCalibration): posterior"), head


def test_export_ssp_leaves_the_analyses_out_with_a_note(built_fmus, tmp_path):
    out = tmp_path / "system.ssp"
    child = ginscal("export-ssp", short_paper(tmp_path), "-o", out)
    assert child.returncode == 0, child.stderr
    assert "batch left out" in child.stdout
    ssd = zipfile.ZipFile(out).read("SystemStructure.ssd").decode()
    assert 'name="case3"' in ssd and 'name="batch"' not in ssd


# --------------------------------------------------------------------------- the full NEES

def test_covariance_nees_is_e_transpose_p_inverse_e():
    rng = np.random.default_rng(4)
    n = 5
    a = rng.standard_normal((n, n))
    p = a @ a.T + n * np.eye(n)
    sigma = np.sqrt(np.diag(p))
    c = p / np.outer(sigma, sigma)
    e = rng.standard_normal(n)
    assert covariance_nees(e, sigma, c) == pytest.approx(e @ np.linalg.inv(p) @ e, rel=1e-12)
    both = covariance_nees(np.stack([e, np.full(n, np.nan)]), np.stack([sigma, sigma]), np.stack([c, c]))
    assert both[0] == pytest.approx(e @ np.linalg.inv(p) @ e, rel=1e-12) and math.isnan(both[1])


NAMES = ("a", "b", "c")


def _three_parameter_curves(seed: int, runs: int, steps: int) -> BatchCurves:
    """An estimator "est" of a, b, c with random errors, σ and correlations (one pair named in reverse order)."""
    rng = np.random.default_rng(seed)
    pairs = tuple(Pair("est", "M", n, "src", "1", 1.0, n) for n in NAMES)
    errors = {("est", n): rng.standard_normal((runs, steps)) for n in NAMES}
    sigmas = {("est", n): rng.uniform(0.5, 2.0, (runs, steps)) for n in NAMES}
    correlations = {("est", "a", "b"): rng.uniform(-0.5, 0.5, (runs, steps)),
                    ("est", "c", "a"): rng.uniform(-0.3, 0.3, (runs, steps)),
                    ("est", "b", "c"): rng.uniform(-0.3, 0.3, (runs, steps))}
    return BatchCurves(np.arange(runs), {}, np.arange(steps, dtype=float), pairs, errors, sigmas, correlations)


def test_full_nees_of_a_batch_equals_the_hand_computation_for_each_run():
    names, runs, steps = NAMES, 3, 4
    curves = _three_parameter_curves(5, runs, steps)
    errors, sigmas, correlations = curves.errors, curves.sigmas, curves.correlations
    (f,) = full_nees(curves)
    for r in range(runs):
        for t in range(steps):
            c = np.eye(3)
            c[0, 1] = c[1, 0] = correlations["est", "a", "b"][r, t]
            c[0, 2] = c[2, 0] = correlations["est", "c", "a"][r, t]
            c[1, 2] = c[2, 1] = correlations["est", "b", "c"][r, t]
            s = np.array([sigmas["est", n][r, t] for n in names])
            e = np.array([errors["est", n][r, t] for n in names])
            assert f.per_run[r, t] == pytest.approx(e @ np.linalg.inv(np.outer(s, s) * c) @ e, rel=1e-10)
    np.testing.assert_allclose(f.mean, f.per_run.mean(axis=0), rtol=1e-15)
    assert f.bounds == nees_bounds(runs, 3)
    del correlations["est", "b", "c"]  # an incomplete set of correlations: no full NEES
    assert full_nees(curves) == []


def test_full_nees_in_blocks_of_times_equals_the_whole_stack_at_once():
    runs, steps = 4, BLOCK + 5
    curves = _three_parameter_curves(6, runs, steps)
    curves.correlations["est", "a", "b"][1, BLOCK + 2] = 1.5  # not a correlation matrix: not positive definite
    curves.errors["est", "c"][2, 3] = np.nan                 # no estimate
    (f,) = full_nees(curves)
    c = np.broadcast_to(np.eye(3), (runs, steps, 3, 3)).copy()
    for (i, j), key in (((0, 1), ("a", "b")), ((0, 2), ("c", "a")), ((1, 2), ("b", "c"))):
        c[..., i, j] = c[..., j, i] = curves.correlations[("est", *key)]
    whole = covariance_nees(np.stack([curves.errors["est", n] for n in NAMES], axis=-1),
                            np.stack([curves.sigmas["est", n] for n in NAMES], axis=-1), c)
    assert np.array_equal(f.per_run, whole, equal_nan=True)   # the same numbers, to the bit
    assert np.isnan(f.per_run[1, BLOCK + 2]) and np.isnan(f.per_run[2, 3])
    assert np.count_nonzero(np.isnan(f.per_run)) == 2


def test_mc_summary_has_the_batch_rows_the_full_nees_and_its_figure(tmp_path):
    out = tmp_path / "mc"
    child = ginscal("mc", short_paper(tmp_path), "--runs", "2", "--workers", "0", "--backend", "direct",
                    "-o", out)
    assert child.returncode == 0, child.stderr
    with open(out / "summary.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["parameter"] for r in rows if r["instance"] == "batch"] == [*SENSOR_ERROR_NAMES, "all"]
    full = {r["instance"]: r for r in rows if r["parameter"] == "all"}
    assert set(full) == {"case1", "case2", "case3", "batch"}
    lo, hi = nees_bounds(2, 11)
    assert float(full["batch"]["nees_lower_95"]) == lo and float(full["batch"]["nees_upper_95"]) == hi
    assert float(full["batch"]["nees"]) > 0
    md = (out / "summary.md").read_text()
    assert "## batch (BatchCalibration)" in md and "## Full NEES" in md
    assert (out / "fig_nees.png").stat().st_size > 10_000


# --------------------------------------------------------------------------- ginscal calibrate

def _estimates(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _write_csv(path: Path, header: list[str], columns: list[np.ndarray]) -> Path:
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(header)
        writer.writerows(zip(*(map(repr, c.tolist()) for c in columns)))
    return path


@pytest.fixture(scope="module")
def recorded_run(tmp_path_factory):
    """``ginscal run`` of the 600 s paper test: (scenario file, output folder)."""
    tmp = tmp_path_factory.mktemp("calibrate")
    scenario = short_paper(tmp)
    out = tmp / "run"
    child = ginscal("run", scenario, "--backend", "direct", "-o", out)
    assert child.returncode == 0, child.stderr
    return scenario, out


def test_calibrate_a_record_of_a_run_gives_the_estimates_of_the_run(recorded_run, tmp_path):
    from ginscal.orchestrator.results import read_signals

    scenario, run_out = recorded_run
    signals = read_signals(run_out / "signals.parquet")
    names = ("latitude", "longitude", "v_north", "v_east")
    si_csv = _write_csv(tmp_path / "gins.csv", ["time", *names],
                        [signals.time, *(signals.column(f"gins.{n}") for n in names)])
    deg = np.degrees
    unit_csv = _write_csv(tmp_path / "gins_units.csv",
                          ["time [s]", "latitude [deg]", "longitude [deg]", "v_north [ft/s]", "v_east [ft/s]"],
                          [signals.time, deg(signals.column("gins.latitude")), deg(signals.column("gins.longitude")),
                           signals.column("gins.v_north") / 0.3048, signals.column("gins.v_east") / 0.3048])
    expected = _estimates(run_out / "estimates.csv")
    assert {r["instance"] for r in expected} == {"case1", "case2", "case3", "batch"}
    for record in (run_out / "signals.parquet", si_csv):
        out = tmp_path / f"cal_{record.suffix[1:]}"
        child = ginscal("calibrate", scenario, "--gins", record, "--backend", "direct", "-o", out)
        assert child.returncode == 0, child.stderr
        got = _estimates(out / "estimates.csv")  # no true values given: no true, error columns (nothing invented)
        assert "true" not in got[0] and "error" not in got[0]
        keep = ("instance", "parameter", "unit", "estimate", "sigma")
        assert [{k: r[k] for k in keep} for r in got] == [{k: r[k] for k in keep} for r in expected]
    out = tmp_path / "cal_units"
    child = ginscal("calibrate", scenario, "--gins", unit_csv, "--backend", "direct", "-o", out)
    assert child.returncode == 0, child.stderr
    # deg and ft/s round trips change the inputs by an ulp; a wrong factor would move the estimates by σ's
    for got, want in zip(_estimates(out / "estimates.csv"), expected):
        assert abs(float(got["estimate"]) - float(want["estimate"])) <= 1e-4 * float(want["sigma"])


@pytest.mark.parametrize("edit, message", [
    (lambda c: c.pop("v_east"), "no column 'v_east'"),
    (lambda c: c["latitude"].__setitem__(5, np.nan), "non-finite value at row 5"),
    (lambda c: [c.__setitem__(k, v[:-1]) for k, v in list(c.items())], "600 rows, the scenario's time grid has 601"),
    (lambda c: c["time"].__setitem__(3, 3.5), "time 3.5 s at row 3"),
])
def test_calibrate_refuses_a_record_that_does_not_fit_in_one_line(recorded_run, tmp_path, edit, message):
    from ginscal.orchestrator.results import read_signals

    scenario, run_out = recorded_run
    signals = read_signals(run_out / "signals.parquet")
    columns = {"time": signals.time.copy(),
               **{n: signals.column(f"gins.{n}").copy() for n in ("latitude", "longitude", "v_north", "v_east")}}
    edit(columns)
    record = _write_csv(tmp_path / "bad.csv", list(columns), list(columns.values()))
    child = ginscal("calibrate", scenario, "--gins", record, "--backend", "direct", "-o", tmp_path / "out")
    assert child.returncode == 2
    assert len(child.stderr.splitlines()) == 1 and message in child.stderr, child.stderr
    assert not (tmp_path / "out").exists()


def test_rerun_shows_the_batch_estimate_and_sigma_at_the_end_in_each_filter_view(tmp_path, monkeypatch):
    from test_rerun import read_rrd, series

    from ginscal.orchestrator.viz.options import RerunOptions
    from ginscal.orchestrator.viz.sink import RerunSink

    monkeypatch.setenv("CI", "1")  # no Rerun analytics
    path = tmp_path / "run.rrd"
    result = run_scenario(load_scenario(PAPER).with_time(stop=60.0), "direct",
                          sinks=[RerunSink(RerunOptions(save=path, flush_interval=0.0))])
    rrd = read_rrd(path)
    est, sigma = result.column("batch.est_accel_bias_y")[-1], result.column("batch.sigma_accel_bias_y")[-1]
    ug = from_si(1.0, "ug")
    for case in ("case1", "case2", "case3"):
        t, values = series(rrd, f"/filters/{case}/sensor/accel_bias_y/batch")
        assert list(t) == [60.0]
        np.testing.assert_allclose(values[0], [est * ug, (est + sigma) * ug, (est - sigma) * ug], rtol=1e-12)


def test_the_batch_of_a_test_is_reused_across_runs_and_gives_the_bits_of_a_new_one(monkeypatch):
    """Two records of one test: the second analysis reuses the first's BatchCalibration (no new truth
    integration) and its outputs are bit for bit those of a BatchCalibration built anew for each run."""
    from ginscal.components.models import analyses

    monkeypatch.setattr(analyses, "_BATCHES", type(analyses._BATCHES)())
    model = BatchCalibrationModel({"v0_east": -400.0})
    site, steps = model.site, 300
    time = np.arange(steps + 1, dtype=float)
    truth = ins.integrate(model.x0, 1.0, steps, site, ins.SensorErrors(), 1)[:, :4]
    rng = np.random.default_rng(21)
    records = []
    for scale in (1.0, -2.0):
        theta = scale * np.array([getattr(batch.TABLE1_SIGMA, n) for n in SENSOR_ERROR_NAMES])
        gins = ins.integrate(model.x0, 1.0, steps, site, ins.SensorErrors.from_array(theta), 1)[:, :4]
        gins = gins + rng.uniform(-0.5, 0.5, gins.shape) * np.array([1e-9, 1e-9, 0.05, 0.05])
        records.append({**{f"gins_{n}": gins[:, i] for i, n in enumerate(batch.MEASUREMENT_NAMES)},
                        **{f"ref_{n}": truth[:, i] for i, n in enumerate(batch.MEASUREMENT_NAMES)}})
    built = []
    original = analyses.BatchCalibration
    monkeypatch.setattr(analyses, "BatchCalibration", lambda *a: built.append(a) or original(*a))
    cached = [model.analyse(time, record) for record in records]
    assert len(built) == 1 and len(analyses._BATCHES) == 1
    p = model.p
    for record, out in zip(records, cached):
        z = batch.measurement_record({n: record[f"gins_{n}"] for n in batch.MEASUREMENT_NAMES},
                                     {n: record[f"ref_{n}"] for n in batch.MEASUREMENT_NAMES})
        fresh = original(*built[0]).estimate(z)
        assert [out[f"est_{n}"] for n in SENSOR_ERROR_NAMES] == fresh.theta.tolist()
        assert [out[f"sigma_{n}"] for n in SENSOR_ERROR_NAMES] == fresh.sigma.tolist()
        assert out["cost"] == fresh.cost and out["iterations"] == fresh.iterations
    assert cached[0]["est_gyro_bias_z"] != cached[1]["est_gyro_bias_z"]
    # other arguments (down to the sign of a zero) get a batch of their own; at most BATCH_CACHE_SIZE are kept
    args = dict(site=site, x0=model.x0, h=1.0, steps=steps, substeps=1, position_quantum=p["position_quantum"],
                velocity_quantum=p["velocity_quantum"], prior_sigma=[p[f"prior_{n}"] for n in SENSOR_ERROR_NAMES],
                tolerance=p["tolerance"], max_iterations=p["max_iterations"], injections=())
    first = analyses.shared_batch(**args)
    assert analyses.shared_batch(**args) is first and len(built) == 1
    assert model.x0[2] == 0.0  # V_N
    x0 = model.x0.copy()
    x0[2] = -0.0
    other = analyses.shared_batch(**{**args, "x0": x0})
    third = analyses.shared_batch(**{**args, "steps": steps - 1})
    assert len({id(first), id(other), id(third)}) == 3 and len(built) == 3
    assert len(analyses._BATCHES) == analyses.BATCH_CACHE_SIZE == 2
    assert analyses.shared_batch(**args) is not first  # the least recently used went first
