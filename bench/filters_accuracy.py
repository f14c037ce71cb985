"""Accuracy and consistency of the filter cases on the paper's test (docs/design.md §4, §6).

Drives GinsPlatformModel, TrueModelModel and one CalibrationFilterModel per
case in-process, in the Jacobi order of the orchestrator (inputs at t from
the outputs at t, then every model steps t → t + h), for ``--runs`` Table 1
draws of the 11 sensor errors. Prints, per case and parameter, the final
RMS error / prior σ, the mean filter σ / prior σ and the mean NEES e²/σ²,
then the full 11-dimensional NEES eᵀ P⁻¹ e over the sensor-error block, with
their 95 % χ² intervals for the number of runs, and the median cost of one
filter step per case.

``--scale S`` scales the draws and the filters' priors by S with the same
noise, model and Jacobian: the products of errors that a single EKF pass
linearizes shrink by S against the linear terms (docs/results.md, "Case 3:
which approximation").

Usage::

    .venv/bin/python bench/filters_accuracy.py --runs 20 [--stop 5000] [--cases 1 2 3] [--scale S]
"""
from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.stats import chi2

from ginscal.components.models.calibration_filter import CalibrationFilterModel
from ginscal.components.physics.sensors import POSITION_QUANTUM
from ginscal.components.models.platform import GinsPlatformModel, TrueModelModel
from ginscal.components.physics.sensors import SENSOR_ERROR_NAMES, TABLE1_SIGMA, VELOCITY_QUANTUM

MEASURED = ("latitude", "longitude", "v_north", "v_east")
REFERENCE = MEASURED + ("q0", "q1", "q2", "q3", "f_x", "f_y", "f_z")
PRIOR = np.array([getattr(TABLE1_SIGMA, n) for n in SENSOR_ERROR_NAMES])


def run(index: int, cases, steps: int, h: float, base_seed: int, scale: float = 1.0):
    """One Monte Carlo run: per case the final error (11,), P of the sensor errors (11, 11), step costs [s]."""
    rng = np.random.default_rng([base_seed, index])
    theta = rng.normal(size=11) * PRIOR * scale
    gins_parameters = {**dict(zip(SENSOR_ERROR_NAMES, theta.tolist())), "seed": index,
                       "velocity_quantum": VELOCITY_QUANTUM, "position_quantum": POSITION_QUANTUM}
    gins, truth = GinsPlatformModel(gins_parameters), TrueModelModel()
    filters = [CalibrationFilterModel(
        {"case": c, "velocity_quantum": VELOCITY_QUANTUM, "position_quantum": POSITION_QUANTUM,
         **{f"prior_{n}": float(p * scale) for n, p in zip(SENSOR_ERROR_NAMES, PRIOR)}})
        for c in cases]
    cost = np.empty((len(cases), steps))
    for k in range(steps):
        t = k * h
        g, r = gins.outputs(), truth.outputs()
        inputs = {**{f"gins_{n}": g[n] for n in MEASURED}, **{f"ref_{n}": r[n] for n in REFERENCE}}
        for i, f in enumerate(filters):
            f.set_inputs(inputs)
            t0 = time.perf_counter()
            f.do_step(t, h)
            cost[i, k] = time.perf_counter() - t0
        gins.do_step(t, h)
        truth.do_step(t, h)
    out = []
    for f in filters:
        n = f.n_nav
        out.append((f.x[n:] - theta, f.P[n:, n:].copy()))
    return out, cost


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=20)
    parser.add_argument("--stop", type=float, default=5000.0, help="test length [s]")
    parser.add_argument("--step", type=float, default=1.0, help="communication step [s]")
    parser.add_argument("--cases", type=int, nargs="+", default=[1, 2, 3])
    parser.add_argument("--scale", type=float, default=1.0,
                        help="draws and filter priors = scale × Table 1 (the ratios below are to this prior)")
    parser.add_argument("--seed", type=int, default=2024, help="base seed of the draws")
    a = parser.parse_args(argv)
    steps = int(round(a.stop / a.step))
    errors = {c: [] for c in a.cases}
    covariances = {c: [] for c in a.cases}
    costs = {c: [] for c in a.cases}
    t0 = time.perf_counter()
    for i in range(a.runs):
        result, cost = run(i, a.cases, steps, a.step, a.seed, a.scale)
        for c, (e, p), row in zip(a.cases, result, cost):
            errors[c].append(e)
            covariances[c].append(p)
            costs[c].append(row)
    wall = time.perf_counter() - t0
    n = a.runs
    lo1, hi1 = chi2.ppf([0.025, 0.975], n) / n
    lo11, hi11 = chi2.ppf([0.025, 0.975], 11 * n) / n
    print(f"# {n} runs, {a.stop:g} s at {a.step:g} s, {a.scale:g} x Table 1 draws (base seed {a.seed}), velocity quantum "
          f"{VELOCITY_QUANTUM / 0.3048:g} ft/s, position quantum 2pi/2^32 rad; wall {wall:.0f} s")
    print(f"# per-parameter mean NEES 95 % interval [{lo1:.2f}, {hi1:.2f}]; "
          f"full 11-dim mean NEES interval [{lo11:.2f}, {hi11:.2f}]")
    for c in a.cases:
        e = np.array(errors[c])
        p = np.array(covariances[c])
        sigma = np.sqrt(np.diagonal(p, axis1=1, axis2=2))
        rms = np.sqrt(np.mean(e ** 2, axis=0))
        nees = np.mean((e / sigma) ** 2, axis=0)
        full = np.array([ei @ np.linalg.solve(pi, ei) for ei, pi in zip(e, p)])
        cost = np.concatenate(costs[c]) * 1e6
        print(f"\n## case {c}: full NEES mean {full.mean():.4g} (median {np.median(full):.4g}); "
              f"step cost median {np.median(cost):.0f} µs (p90 {np.percentile(cost, 90):.0f} µs)")
        print("| parameter | RMS/prior | mean σ/prior | RMS/mean σ | NEES |")
        print("|---|---|---|---|---|")
        for j, name in enumerate(SENSOR_ERROR_NAMES):
            print(f"| {name} | {rms[j] / (a.scale * PRIOR[j]):.3g} | {sigma[:, j].mean() / (a.scale * PRIOR[j]):.3g} | "
                  f"{rms[j] / sigma[:, j].mean():.3g} | {nees[j]:.3g} |")


if __name__ == "__main__":
    main()
