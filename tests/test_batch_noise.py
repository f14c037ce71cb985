"""The batch instance under process noise: the MAP of θ jointly with the noise path (docs/design.md §4a).

With every process noise at 0 the ``batch`` instance (BatchCalibrationModel) is
BatchCalibration, the θ-only MAP; with a random walk or a bias instability > 0 it is
the iterated Kalman smoother (docs/design.md §4c), whose σ, cost and fit are tested
here through the model, the run and the CLI.

Sizes (≈ 40–60 s on 2 cores): the zero-noise comparison on one 1500-s synthetic record;
the bit-for-bit model checks on a 300-s record; the Monte Carlo on RUNS = 20 records of a
1000-s test at navigation grade (the GinsPlatform's own white noise) and with bias
instability (records made step by step, the GinsPlatform of this branch has none); the
run, fit and CLI checks on the paper's test shortened to 600 s (``ginscal mc``: 300 s).
"""
import json
import math
import warnings
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy.stats import chi2, norm

from noisy_records import ARW, PRIOR, SITE, VRW, X0, gauss_markov_outputs

from ginscal.components.estimation import batch
from ginscal.components.estimation.batch import BatchCalibration
from ginscal.components.estimation.smoother import IteratedSmoother, NoiseModel
from ginscal.components.models.analyses import BatchCalibrationModel
from ginscal.components.models.platform import GinsPlatformModel, TrueModelModel
from ginscal.components.physics.sensors import (CORRELATION_NAMES, CORRELATION_PAIRS, POSITION_QUANTUM,
                                                SENSOR_ERROR_NAMES, VELOCITY_QUANTUM)
from ginscal.orchestrator import cli
from ginscal.orchestrator.cosim import run_scenario
from ginscal.orchestrator.montecarlo import run_batch
from ginscal.orchestrator.montecarlo.nees import covariance_nees
from ginscal.orchestrator.results import fit
from ginscal.orchestrator.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "scenarios" / "paper_east_1500.yaml"
EPS = np.finfo(float).eps
GYRO_BI = 0.003 * math.pi / 180.0 / 3600.0            # 0.003 deg/h
ACCEL_BI = 10e-6 * 9.80665                            # 10 µg
NAV = {"gyro_random_walk": ARW, "accel_random_walk": VRW}
NAV_BI = {**NAV, "gyro_bias_instability": GYRO_BI, "accel_bias_instability": ACCEL_BI}
MC_STEPS, RUNS = 1000, 20
STOP = 600.0
MEASURED = ("latitude", "longitude", "v_north", "v_east")


def truth_of(steps):
    return TrueModelModel().simulate(0.0, 1.0, steps, np.empty((steps, 0)))


def inputs_of(gins, truth):
    """The batch instance's inputs (gins_*, ref_*) from GINS and truth outputs (N+1, ≥ 4)."""
    return {**{f"gins_{n}": gins[:, i] for i, n in enumerate(MEASURED)},
            **{f"ref_{n}": truth[:, i] for i, n in enumerate(MEASURED)}}


def gauss_markov_gins(theta, params, steps, rng):
    """GINS outputs (N+1, 4) with the noise of ``params`` (SI), made independently of the GinsPlatform
    (tests/noisy_records.py)."""
    return gauss_markov_outputs(theta, NoiseModel.of({**NoiseModel()._asdict(), **params}), steps, SITE, X0, rng)


def platform_gins(theta, seed, steps, params):
    """GINS outputs of the project's GinsPlatform (its own white-noise draws, seeded)."""
    p = {**dict(zip(SENSOR_ERROR_NAMES, theta.tolist())), "seed": seed, **params}
    return GinsPlatformModel(p).simulate(0.0, 1.0, steps, np.empty((steps, 0)))[:, :4]


def covariance_of(out):
    """P (11, 11) from the instance's sigma_* and corr_* outputs."""
    sigma = np.array([out[f"sigma_{n}"] for n in SENSOR_ERROR_NAMES])
    c = np.eye(len(sigma))
    for (i, j), name in zip(CORRELATION_PAIRS, CORRELATION_NAMES):
        c[i, j] = c[j, i] = out[name]
    return sigma, c


# --------------------------------------------------------------------------- which estimator, and its bits

def test_without_process_noise_the_instance_is_batch_calibration_and_the_smoother_reaches_its_estimates():
    """At zero process noise J of §4c is §4a's cost: the instance keeps BatchCalibration (the smoother costs
    3–4 × as much per run, docs/design.md §4a) and the smoother, given the same record, reaches its fixed
    point: |θ̂_s − θ̂_b| < 1e-3 σ, both at their default tolerance of 1e-3 σ (each takes its last Gauss–Newton
    step, so each is far closer to the MAP; measured 4e-5 σ apart; a tighter batch tolerance stops on
    round-off, not converged). σ: two square-root factors of the same information at points < 1e-3 σ apart; S changes ±5 % per prior σ
    (docs/design.md §4b), so 2 · 0.05 · 1e-3 · max σ/σ_prior, plus a few ε √cond per sample over √K."""
    steps = 1500
    model = BatchCalibrationModel()
    assert not model.process_noise and isinstance(model.estimator(1.0, steps), BatchCalibration)
    rng = np.random.default_rng(314)
    theta = rng.standard_normal(11) * PRIOR
    truth = truth_of(steps)
    z = batch.synthetic_record(SITE, X0, 1.0, steps, 1, theta, rng=rng, truth=truth)
    gins = truth[:, :4] + z
    out = model.analyse(np.arange(steps + 1.0), inputs_of(gins, truth))
    est = np.array([out[f"est_{n}"] for n in SENSOR_ERROR_NAMES])
    sigma, c = covariance_of(out)
    res = IteratedSmoother(SITE, X0, 1.0, steps).estimate(batch.measurement_record(gins, truth[:, :4]))
    assert res.converged and out["converged"] == 1.0
    assert np.all(np.abs(res.theta - est) < 1e-3 * sigma), (res.theta - est) / sigma
    normalized = c * np.outer(sigma / PRIOR, sigma / PRIOR)
    rtol = 2 * 0.05 * 1e-3 * np.max(sigma / PRIOR) + 10 * EPS * math.sqrt(np.linalg.cond(normalized)) \
        * math.sqrt(steps + 1)
    np.testing.assert_allclose(res.sigma, sigma, rtol=rtol)
    # the same minimum of the same cost: J differs by the O((1e-3)²) of a step below the tolerance
    assert abs(res.cost - out["cost"]) <= 1e-3 * out["cost"]


def test_with_process_noise_the_instance_is_the_smoother_bit_for_bit_and_subtracts_the_floor_mean():
    """The outputs are the IteratedSmoother's of the scenario's noise on GINS − true, bit for bit; in floor
    mode z − (−q/2); the estimator is built once per test and shared."""
    steps = 300
    rng = np.random.default_rng(8)
    theta = rng.standard_normal(11) * PRIOR
    truth = truth_of(steps)
    gins = gauss_markov_gins(theta, NAV_BI, steps, rng)
    time = np.arange(steps + 1.0)
    z = batch.measurement_record(gins, truth[:, :4])
    for mode in (0, 2):
        model = BatchCalibrationModel({**NAV_BI, "quantization_mode": mode})
        assert model.process_noise and isinstance(model.estimator(1.0, steps), IteratedSmoother)
        assert model.estimator(1.0, steps) is BatchCalibrationModel({**NAV_BI, "quantization_mode": mode}) \
            .estimator(1.0, steps)
        out = model.analyse(time, inputs_of(gins, truth))
        direct = IteratedSmoother(SITE, X0, 1.0, steps, noise=NoiseModel(**NAV_BI, quantization_mode=mode)) \
            .estimate(z - model.noise.measurement_mean())
        assert direct.converged and out["converged"] == 1.0
        for i, n in enumerate(SENSOR_ERROR_NAMES):
            assert out[f"est_{n}"] == direct.theta[i] and out[f"sigma_{n}"] == direct.sigma[i]
        assert out["cost"] == direct.cost and out["iterations"] == direct.iterations
        if mode == 2:
            np.testing.assert_array_equal(model.noise.measurement_mean(),
                                          -0.5 * np.array([POSITION_QUANTUM, POSITION_QUANTUM, VELOCITY_QUANTUM,
                                                           VELOCITY_QUANTUM]))
        else:
            np.testing.assert_array_equal(model.noise.measurement_mean(), np.zeros(4))


def test_sigma_meaning_names_the_estimator_of_the_scenarios_noise():
    assert BatchCalibrationModel.sigma_meaning_of({}) == BatchCalibrationModel.sigma_meaning
    assert BatchCalibrationModel.sigma_meaning_of({"gyro_random_walk": 0.0}) == BatchCalibrationModel.sigma_meaning
    arw = BatchCalibrationModel.sigma_meaning_of({"gyro_random_walk": ARW, "unrelated": 1.0})
    assert "iterated Kalman smoother" in arw and "(ARW and the output quantization" in arw
    both = BatchCalibrationModel.sigma_meaning_of(NAV_BI)
    assert "ARW, VRW, gyro bias instability, accelerometer bias instability" in both


# --------------------------------------------------------------------------- Monte Carlo: NEES and the cost

@pytest.fixture(scope="module", params=["nav grade", "nav grade + bias instability"])
def montecarlo(request):
    """RUNS records of a 1000-s test, θ ~ Table 1, the instance's outputs on each (full NEES from its σ and
    correlation outputs, J/(m(N+1)) from its cost)."""
    params = NAV if request.param == "nav grade" else NAV_BI
    truth = truth_of(MC_STEPS)
    model = BatchCalibrationModel(params)
    rng = np.random.default_rng(2027 if params is NAV else 2028)
    time = np.arange(MC_STEPS + 1.0)
    nees, cost, converged = [], [], []
    for run in range(RUNS):
        theta = rng.standard_normal(11) * PRIOR
        gins = (platform_gins(theta, 9000 + run, MC_STEPS, params) if params is NAV
                else gauss_markov_gins(theta, params, MC_STEPS, rng))
        out = model.analyse(time, inputs_of(gins, truth))
        est = np.array([out[f"est_{n}"] for n in SENSOR_ERROR_NAMES])
        sigma, c = covariance_of(out)
        nees.append(float(covariance_nees(est - theta, sigma, c)))
        cost.append(out["cost"] / (4 * (MC_STEPS + 1)))
        converged.append(out["converged"] == 1.0)
    return request.param, np.array(nees), np.array(cost), np.array(converged)


def test_full_nees_of_the_smoother_is_inside_its_chi2_interval(montecarlo):
    """Σ_runs NEES ~ χ²(11 RUNS) if the smoother's covariance is right: the mean over runs lies in
    [χ²_0.0005, χ²_0.9995](11 RUNS)/RUNS (99.9 %; RUNS = 20: [7.87, 14.78])."""
    label, nees, _, converged = montecarlo
    lo, hi = chi2.ppf(0.0005, 11 * RUNS) / RUNS, chi2.ppf(0.9995, 11 * RUNS) / RUNS
    print(f"{label}: mean full NEES {nees.mean():.2f} in [{lo:.2f}, {hi:.2f}] (runs {nees.round(1)})")
    assert converged.all()
    assert lo <= nees.mean() <= hi


def test_cost_at_the_map_has_m_times_n_plus_1_degrees_of_freedom(montecarlo):
    """J at the MAP of the linearized model is the sum of the forward filter's m(N+1) squared normalized
    innovations, each of mean 1 and variance between 0.8 (uniform quantization alone) and 2 (Gaussian):
    the mean of J/(m(N+1)) over RUNS runs is within 1 ± z_0.9995 √(2/(RUNS m(N+1))) (the wider, 99.9 %;
    ±0.016 here), and every run is inside fit.py's 99.9 % interval."""
    label, _, cost, _ = montecarlo
    dof = 4 * (MC_STEPS + 1)
    half = norm.ppf(0.9995) * math.sqrt(2.0 / (RUNS * dof))
    low, high = fit.interval(dof, "gaussian")
    print(f"{label}: J/(m(N+1)) mean {cost.mean():.4f} (1 ± {half:.4f}), sd {cost.std(ddof=1):.4f} "
          f"(uniform {math.sqrt(0.8 / dof):.4f}, Gaussian {math.sqrt(2 / dof):.4f}), fit interval "
          f"[{low:.4f}, {high:.4f}]")
    assert abs(cost.mean() - 1.0) <= half
    assert np.all((low <= cost) & (cost <= high))


# --------------------------------------------------------------------------- a run, its fit, the CLI

def write_scenario(path: Path, stop: float = STOP, gins=None, **parameters) -> Path:
    data = yaml.safe_load(PAPER.read_text())
    data["name"] = path.stem
    data["time"]["stop"] = f"{stop:g} s"
    data["parameters"].update(parameters)
    if gins:
        data["instances"]["gins"]["parameters"] = gins
    path.write_text(yaml.safe_dump(data, sort_keys=False, allow_unicode=True))
    return path


NAV_TEXT = {"gyro_random_walk": "0.001 deg/sqrt(h)", "accel_random_walk": "10 ug/sqrt(Hz)"}


def test_a_noisy_run_fits_and_one_with_thirty_times_the_noise_does_not(tmp_path):
    """End to end on the direct backend: with the estimators' noise the scenario's, the batch cost is tested
    against χ²(m(N+1)) and fits; a GINS with 30 × the ARW and VRW the estimators assume (tactical against
    navigation grade) leaves every statistic ≈ 30 × its dof: a misfit named by the batch's cost, in one line."""
    good = run_scenario(load_scenario(write_scenario(tmp_path / "nav.yaml", **NAV_TEXT)), backend="direct")
    assert fit.judge(good, "nav.yaml") is None and good.status == "ok"
    row = {f.instance: f for f in good.fits}["batch"]
    assert (row.statistic, row.dof, row.noise, row.verdict) == ("cost", 4 * len(good.time), "gaussian", "fits")
    assert (row.low, row.high) == fit.interval(row.dof, "gaussian")
    noisy = write_scenario(tmp_path / "tactical.yaml", gins={"gyro_random_walk": "0.03 deg/sqrt(h)",
                                                             "accel_random_walk": "300 ug/sqrt(Hz)"}, **NAV_TEXT)
    bad = run_scenario(load_scenario(noisy), backend="direct")
    decisive = fit.judge(bad, "tactical.yaml")
    assert decisive is not None and decisive.instance == "batch" and decisive.normalized > 10.0
    assert bad.status == "misfit" and all(f.verdict == "misfit" for f in bad.fits)
    message = bad.failure.message
    assert "\n" not in message and message.startswith("tactical.yaml does not fit the scenario's model: "
                                                      "normalized cost")


def test_run_cli_with_noise_says_what_each_sigma_means_and_warns_nothing(tmp_path, capsys):
    """`ginscal run --set 'parameters.gyro_random_walk=…'`: the σ lines first (filters, then the batch as the
    smoother under ARW), no warning line and no RuntimeWarning, the batch's fit in summary.json."""
    scenario = write_scenario(tmp_path / "short.yaml")
    out = tmp_path / "out"
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        status = cli.main(["run", str(scenario), "--backend", "direct", "-o", str(out),
                           "--set", "parameters.gyro_random_walk=0.001 deg/sqrt(h)"])
    captured = capsys.readouterr()
    assert status == 0, captured.err
    assert [w for w in caught if issubclass(w.category, RuntimeWarning)] == []
    assert "warning" not in captured.err
    head = captured.out.splitlines()[:3]
    assert head[0].startswith("σ of case1, case2, case3 (CalibrationFilter): "), head
    assert head[1] == f"σ of batch (BatchCalibration): {BatchCalibrationModel.sigma_meaning_of({'gyro_random_walk': ARW})}."
    assert head[2] == ""
    summary = json.loads((out / "summary.json").read_text())
    row = {r["instance"]: r for r in summary["fit"]}["batch"]
    assert row["noise"] == "gaussian" and row["verdict"] == "fits" and row["dof"] == 4 * (int(STOP) + 1)


def test_mc_workers_with_noise_run_the_smoother_without_any_runtime_warning(tmp_path):
    """The worker's code path (``--workers 0``: in this process) on the record backend with navigation-grade
    noise: every RuntimeWarning is an error here, and both runs finish and fit."""
    scenario = load_scenario(write_scenario(tmp_path / "mc.yaml", stop=300.0, **NAV_TEXT))
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        result = run_batch(scenario, tmp_path / "mc", 2, workers=0, backend="record", figures=False)
    assert result.finished == [0, 1] and not result.failed
