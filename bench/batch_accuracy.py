"""Study: the Cramér–Rao bound of the paper's test and the batch estimator against it (not a test).

::

    .venv/bin/python bench/batch_accuracy.py [--runs 20] [--steps 5000] [--seed 0] [--cancellation]

On the paper's test (36.4° N, 127.4° E, −1500 ft/s east, 1 s steps, Table 1
prior, q_v = 0.15 ft/s, q_p = 2π/2³² rad; docs/design.md §1, §3):

1. the bound (docs/design.md §4b) — :func:`~ginscal.components.estimation.observability.observability_report`:
   CRB σ/prior per parameter at the end, time to 10 % and 1 % of the prior, the
   condition number of D J D, the weakest direction, the largest correlation,
   and the wall time of the computation;
2. ``--runs`` Monte Carlo runs of the batch estimator (docs/design.md §4a): θ drawn
   from Table 1, the GINS simulated by ``ins.integrate`` with θ, independent
   uniform quantization noise of width q on its 4 outputs (seeded), the
   estimate from θ = 0. Per parameter: RMS error / prior, CRB / prior
   (Bayesian, at θ = 0), RMS / CRB, mean reported σ / CRB and NEES (mean
   e_i²/σ_i²) with its 95 % χ² interval; the full 11-dimensional NEES
   (mean eᵀC⁻¹e) with its interval; iterations and wall time per estimate;
3. with ``--cancellation``: whether h_k(θ) = x_k(θ) − x_k(0), a difference of
   two integrated trajectories (L ≈ 0.64 rad against δL ~ 1e-7 rad), loses
   accuracy: max |h_k(εθ) − ε S_k θ| in noise σ for ε = 1 … 1e-8. The part that
   falls as ε² is the model's nonlinearity; the floor that does not is the
   round-off of the two integrations and of the difference.
"""
from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.stats import chi2

from ginscal.components.estimation import batch, observability as ob
from ginscal.components.physics import ins
from ginscal.components.physics.parameters import PAPER_LATITUDE, PAPER_LONGITUDE, PAPER_V0_EAST
from ginscal.components.physics.sensors import SENSOR_ERROR_NAMES, TABLE1_SIGMA, SensorErrors

SITE = ins.Site.at(PAPER_LATITUDE, PAPER_LONGITUDE, 0.0)
X0 = ins.initial_state(SITE, 0.0, PAPER_V0_EAST)
PRIOR = TABLE1_SIGMA.as_array()


def bound(steps: int) -> ob.ObservabilityReport:
    t = time.perf_counter()
    rep = ob.observability_report(SITE, X0, 1.0, steps)
    print(rep.table())
    print(f"wall time of the bound (sensitivities, σ(t) at every second, eigen-analysis): "
          f"{time.perf_counter() - t:.2f} s\n")
    return rep


def monte_carlo(rep: ob.ObservabilityReport, runs: int, steps: int, seed: int) -> None:
    t = time.perf_counter()
    cal = batch.BatchCalibration(SITE, X0, 1.0, steps)
    print(f"batch set-up (truth and its sensitivities, once): {time.perf_counter() - t:.2f} s")
    errors, sigmas, nees, iterations, walls, converged = [], [], [], [], [], 0
    for run in range(runs):
        rng = np.random.default_rng(seed + run)
        theta = rng.standard_normal(11) * PRIOR
        z = batch.synthetic_record(SITE, X0, 1.0, steps, 1, theta, rng=rng, truth=cal.truth)
        t = time.perf_counter()
        res = cal.estimate(z)
        walls.append(time.perf_counter() - t)
        e = res.theta - theta
        errors.append(e)
        sigmas.append(res.sigma)
        nees.append(float(e @ np.linalg.solve(res.covariance, e)))
        iterations.append(res.iterations)
        converged += res.converged
    e, s = np.array(errors), np.array(sigmas)
    crb = rep.bound.sigma_bayes
    rms = np.sqrt(np.mean(e**2, axis=0))
    nees_i = np.mean(e**2 / s**2, axis=0)
    lo, hi = chi2.ppf([0.025, 0.975], runs) / runs
    lo11, hi11 = chi2.ppf([0.025, 0.975], 11 * runs) / runs
    print(f"\nbatch estimator, {runs} runs of {steps} s (θ ~ Table 1, quantization noise; seeds {seed}…{seed + runs - 1})")
    print(f"{'parameter':<18} {'RMS/prior':>10} {'CRB/prior':>10} {'RMS/CRB':>8} {'σ/CRB':>7} {'NEES':>6}")
    for i, name in enumerate(SENSOR_ERROR_NAMES):
        inside = "" if lo <= nees_i[i] <= hi else "  outside"
        print(f"{name:<18} {rms[i] / PRIOR[i]:>10.3g} {crb[i] / PRIOR[i]:>10.3g} {rms[i] / crb[i]:>8.3f} "
              f"{np.mean(s[:, i]) / crb[i]:>7.3f} {nees_i[i]:>6.2f}{inside}")
    print(f"per-parameter NEES 95 % interval for {runs} runs: [{lo:.2f}, {hi:.2f}]; "
          f"RMS/CRB is known to ±{100 / np.sqrt(2 * runs):.0f} % (1σ) from {runs} runs")
    print(f"full NEES (11 dof): mean {np.mean(nees):.2f}, 95 % interval [{lo11:.2f}, {hi11:.2f}]")
    print(f"converged {converged}/{runs}; iterations {min(iterations)}–{max(iterations)} "
          f"(median {int(np.median(iterations))}); wall time per estimate median {np.median(walls):.2f} s "
          f"(range {min(walls):.2f}–{max(walls):.2f} s)")


def cancellation(steps: int, seed: int) -> None:
    truth, s = ob.sensitivities(SITE, X0, 1.0, steps, 1, np.zeros(11))
    noise = np.sqrt(ob.measurement_noise())
    theta = np.random.default_rng(seed).standard_normal(11) * PRIOR
    linear = s[:, :4] @ theta
    print(f"\nmax over {steps} s of |h_k(εθ) − ε S_k θ| / noise σ, rows [L, l, V_N, V_E] (θ a Table 1 draw)")
    for eps in (1.0, 1e-1, 1e-2, 1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8):
        x = ins.integrate(X0, 1.0, steps, SITE, SensorErrors.from_array(eps * theta))
        d = np.abs(batch.output_difference(x, truth) - eps * linear).max(axis=0) / noise
        print(f"  ε = {eps:<6g} " + "  ".join(f"{v:9.2e}" for v in d))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--steps", type=int, default=5000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cancellation", action="store_true")
    args = ap.parse_args(argv)
    rep = bound(args.steps)
    if args.runs:
        monte_carlo(rep, args.runs, args.steps, args.seed)
    if args.cancellation:
        cancellation(args.steps, args.seed)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
