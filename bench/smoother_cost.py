"""Cost and consistency of the iterated smoother (docs/design.md §4c) against BatchCalibration (§4a).

    .venv/bin/python bench/smoother_cost.py cost [STEPS] [RUNS]
    .venv/bin/python bench/smoother_cost.py mc STEPS RUNS [BASE]
    .venv/bin/python bench/smoother_cost.py model [STEPS] [RUNS]
    .venv/bin/python bench/smoother_cost.py fit [STEPS] [RUNS]

``cost``: seconds per run (median of RUNS, default 3) on the paper's test of STEPS
seconds (default 5000), θ ~ Table 1: the smoother without process noise (the problem
of §4a) and at navigation grade (ARW 0.001 deg/√h, VRW 10 µg/√Hz), and the batch
MAP on the same records; construction (the truth, the batch's first sensitivity pass)
is timed apart.

``model``: seconds per run (median of RUNS, default 2) of the ``batch`` instance's model
(:class:`~ginscal.components.models.analyses.BatchCalibrationModel`, what ``ginscal run`` and
``ginscal mc`` call) on the paper's test of STEPS seconds (default 5000): without process noise
(BatchCalibration), at navigation grade (ARW 0.001 deg/√h, VRW 10 µg/√Hz) and with that plus bias
instability (0.003 deg/h, 10 µg, τ 3600 s) (the iterated smoother). The records are made here step
by step (ins.step, white noise and Gauss–Markov biases per the shared convention, dithered quanta:
an independent generator, not the GinsPlatform's code); the first run of each row includes the
construction of the estimator (cached for the others).

``fit``: the smoother's cost J at its MAP over RUNS records (default 20) of a STEPS-s test
(default 1000) made as ``model`` makes them, at navigation grade and with bias instability: mean and
standard deviation of J/(m(N+1)) against the 99.9 % interval the goodness-of-fit test
(orchestrator/results/fit.py) applies, and the spread a sum of m(N+1) squared whitened uniforms
(√(0.8/(m(N+1)))) or Gaussians (√(2/(m(N+1)))) would have.

``mc``: RUNS records of the GinsPlatform with navigation-grade white noise (seeds
7000 + 1000 BASE + run, θ from default_rng(2025 + BASE)), both estimators on each: mean full NEES
(11 dof) with its 95 % χ² interval, and RMS error / mean σ per parameter.
"""
import math
import sys
import time
from pathlib import Path

import numpy as np
from scipy.stats import chi2

from ginscal.components.estimation import batch
from ginscal.components.models.platform import GinsPlatformModel, TrueModelModel
from ginscal.components.physics.sensors import SENSOR_ERROR_NAMES, SENSOR_ERROR_SHORT_NAMES, TABLE1_SIGMA
from ginscal.components.estimation.smoother import IteratedSmoother, NoiseModel

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
from noisy_records import gauss_markov_outputs  # noqa: E402  (the tests' independent GINS with noise)

ARW = 0.001 * math.pi / 180.0 / 60.0
VRW = 10e-6 * 9.80665
NAV = NoiseModel(gyro_random_walk=ARW, accel_random_walk=VRW)
PRIOR = TABLE1_SIGMA.as_array()


def record(theta, seed, steps, truth, walks):
    p = {**dict(zip(SENSOR_ERROR_NAMES, theta.tolist())), "seed": seed,
         "gyro_random_walk": walks[0], "accel_random_walk": walks[1]}
    g = GinsPlatformModel(p).simulate(0.0, 1.0, steps, np.empty((steps, 0)))
    return batch.measurement_record(g[:, :4], truth[:, :4])


def setup(steps):
    tm = TrueModelModel()
    x0 = tm.x.copy()                                   # before simulate(), which leaves the model at t_N
    truth = tm.simulate(0.0, 1.0, steps, np.empty((steps, 0)))
    return tm.site, x0, truth


def cost(steps, runs):
    site, x0, truth = setup(steps)
    t = time.perf_counter(); cal = batch.BatchCalibration(site, x0, 1.0, steps); t_cal = time.perf_counter() - t
    t = time.perf_counter(); quiet = IteratedSmoother(site, x0, 1.0, steps); t_q = time.perf_counter() - t
    nav = IteratedSmoother(site, x0, 1.0, steps, noise=NAV)
    rng = np.random.default_rng(11)
    rows = {"batch, no noise": [], "smoother, no noise": [], "batch, nav grade": [], "smoother, nav grade": []}
    its = {k: [] for k in rows}
    for run in range(runs):
        theta = rng.standard_normal(11) * PRIOR
        for label, walks in (("no noise", (0.0, 0.0)), ("nav grade", (ARW, VRW))):
            z = record(theta, 100 + run, steps, truth, walks)
            for name, est in (("batch", cal), ("smoother", quiet if walks[0] == 0.0 else nav)):
                t = time.perf_counter(); res = est.estimate(z); dt = time.perf_counter() - t
                rows[f"{name}, {label}"].append(dt); its[f"{name}, {label}"].append(res.iterations)
    print(f"{steps}-s test, {runs} runs; construction: batch {t_cal:.2f} s, smoother {t_q:.2f} s")
    for k, v in rows.items():
        print(f"  {k:22s} median {np.median(v):6.2f} s/run  (min {min(v):.2f}, max {max(v):.2f}; "
              f"iterations {its[k]})")


def mc(steps, runs, base=0):
    site, x0, truth = setup(steps)
    sm = IteratedSmoother(site, x0, 1.0, steps, noise=NAV)
    cal = batch.BatchCalibration(site, x0, 1.0, steps)
    rng = np.random.default_rng(2025 + base)
    out = {"smoother": ([], [], []), "batch": ([], [], [])}
    t0 = time.perf_counter()
    for run in range(runs):
        theta = rng.standard_normal(11) * PRIOR
        z = record(theta, 7000 + 1000 * base + run, steps, truth, (ARW, VRW))
        for name, est in (("smoother", sm), ("batch", cal)):
            res = est.estimate(z)
            e = res.theta - theta
            out[name][0].append(e); out[name][1].append(res.sigma)
            out[name][2].append(float(e @ np.linalg.solve(res.covariance, e)))
    lo, hi = chi2.ppf(0.025, 11 * runs) / runs, chi2.ppf(0.975, 11 * runs) / runs
    print(f"{steps}-s test, {runs} runs, ARW 0.001 deg/√h, VRW 10 µg/√Hz ({time.perf_counter() - t0:.0f} s)")
    print(f"  95 % interval of the mean full NEES: [{lo:.2f}, {hi:.2f}]")
    print("  " + " " * 10 + " ".join(f"{n:>7s}" for n in SENSOR_ERROR_SHORT_NAMES))
    for name, (e, s, f) in out.items():
        e, s = np.array(e), np.array(s)
        ratio = np.sqrt((e ** 2).mean(axis=0)) / s.mean(axis=0)
        print(f"  {name:9s} " + " ".join(f"{r:7.3g}" for r in ratio) + f"   RMS/σ; mean NEES {np.mean(f):.4g}")
    np.savez(f"/tmp/smoother_mc_{steps}_{runs}_{base}.npz", **{f"{k}_{i}": np.array(v[i]) for k, v in out.items()
                                                              for i in range(3)})


GYRO_BI = 0.003 * math.pi / 180.0 / 3600.0
ACCEL_BI = 10e-6 * 9.80665


def noisy_record(site, x0, theta, steps, walks, instability, rng):
    """GINS outputs (N+1, 4) with white noise (walks: N_g, N_a) and Gauss–Markov biases (instability: σ_g, σ_a;
    τ = 3600 s), dithered quanta: the smoother tests' independent generator (tests/noisy_records.py)."""
    noise = NoiseModel(gyro_random_walk=walks[0], accel_random_walk=walks[1], gyro_bias_instability=instability[0],
                       accel_bias_instability=instability[1])
    return gauss_markov_outputs(theta, noise, steps, site, x0, rng)


def model(steps, runs):
    from ginscal.components.models.analyses import BatchCalibrationModel

    site, x0, truth = setup(steps)
    time_grid = np.arange(steps + 1, dtype=float)
    rng = np.random.default_rng(17)
    cases = (("no process noise", {}, (0.0, 0.0), (0.0, 0.0)),
             ("nav grade", {"gyro_random_walk": ARW, "accel_random_walk": VRW}, (ARW, VRW), (0.0, 0.0)),
             ("nav grade + BI", {"gyro_random_walk": ARW, "accel_random_walk": VRW, "gyro_bias_instability": GYRO_BI,
                                 "accel_bias_instability": ACCEL_BI}, (ARW, VRW), (GYRO_BI, ACCEL_BI)))
    print(f"BatchCalibrationModel.analyse on the {steps}-s paper test, {runs} runs per row")
    for label, params, walks, instability in cases:
        analysis = BatchCalibrationModel(params)
        seconds, out = [], []
        for run in range(runs):
            theta = rng.standard_normal(11) * PRIOR
            g = noisy_record(site, x0, theta, steps, walks, instability, rng)
            inputs = {**{f"gins_{n}": g[:, i] for i, n in enumerate(batch.MEASUREMENT_NAMES)},
                      **{f"ref_{n}": truth[:, i] for i, n in enumerate(batch.MEASUREMENT_NAMES)}}
            t = time.perf_counter(); res = analysis.analyse(time_grid, inputs); seconds.append(time.perf_counter() - t)
            out.append(res)
        kind = type(analysis.estimator(1.0, steps)).__name__
        print(f"  {label:17s} ({kind}): median {np.median(seconds):6.2f} s/run (min {min(seconds):.2f}, "
              f"max {max(seconds):.2f}); iterations {[int(r['iterations']) for r in out]}, "
              f"cost/4(N+1) {[round(r['cost'] / (4 * (steps + 1)), 4) for r in out]}")


def fit(steps, runs):
    from ginscal.orchestrator.results.fit import UNIFORM_SQUARE_VARIANCE, interval

    site, x0, truth = setup(steps)
    dof = 4 * (steps + 1)
    low, high = interval(dof, "gaussian")
    print(f"J/(4(N+1)) of the smoother at its MAP, {steps}-s test, {runs} runs; fit.py's 99.9 % interval "
          f"[{low:.4f}, {high:.4f}]; spread of one run: uniform {math.sqrt(UNIFORM_SQUARE_VARIANCE / dof):.4f}, "
          f"Gaussian {math.sqrt(2.0 / dof):.4f}")
    for label, noise, instability in (
            ("nav grade", NAV, (0.0, 0.0)),
            ("nav grade + BI", NoiseModel(gyro_random_walk=ARW, accel_random_walk=VRW, gyro_bias_instability=GYRO_BI,
                                          accel_bias_instability=ACCEL_BI), (GYRO_BI, ACCEL_BI))):
        sm = IteratedSmoother(site, x0, 1.0, steps, noise=noise)
        rng = np.random.default_rng(2026)
        values, nees = [], []
        for run in range(runs):
            theta = rng.standard_normal(11) * PRIOR
            g = noisy_record(site, x0, theta, steps, (ARW, VRW), instability, rng)
            res = sm.estimate(batch.measurement_record(g, truth[:, :4]))
            values.append(res.cost / dof)
            e = res.theta - theta
            nees.append(float(e @ np.linalg.solve(res.covariance, e)))
        v = np.array(values)
        lo, hi = chi2.ppf(0.0005, 11 * runs) / runs, chi2.ppf(0.9995, 11 * runs) / runs
        print(f"  {label:15s} mean {v.mean():.4f} ± {v.std(ddof=1) / math.sqrt(runs):.4f} (s.e.), sd {v.std(ddof=1):.4f}, "
              f"min {v.min():.4f}, max {v.max():.4f}, outside {int(np.sum((v < low) | (v > high)))}; "
              f"mean full NEES {np.mean(nees):.2f} (99.9 % [{lo:.2f}, {hi:.2f}])")


if __name__ == "__main__":
    mode = sys.argv[1]
    if mode == "cost":
        cost(int(sys.argv[2]) if len(sys.argv) > 2 else 5000, int(sys.argv[3]) if len(sys.argv) > 3 else 3)
    elif mode == "fit":
        fit(int(sys.argv[2]) if len(sys.argv) > 2 else 1000, int(sys.argv[3]) if len(sys.argv) > 3 else 20)
    elif mode == "model":
        model(int(sys.argv[2]) if len(sys.argv) > 2 else 5000, int(sys.argv[3]) if len(sys.argv) > 3 else 2)
    else:
        mc(int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4]) if len(sys.argv) > 4 else 0)
