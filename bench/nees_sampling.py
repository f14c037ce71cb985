"""Is a per-parameter NEES miss of the batch estimator chance or a defect? (not a test)

    .venv/bin/python bench/nees_sampling.py [--runs 1000] [--block 100] [--seed SEED]

The batch estimator's error is linear in the GINS's output noise to four
digits on the paper's test (its σ/prior ≈ 1e-6…1e-4): e ≈ P Aᵀ w, A the
whitened sensitivities at θ = 0, w the whitened output noise (docs/design.md
§4a). That noise is uniform per sample and drawn from ``PCG64(gins.seed)`` in
the documented order (docs/design.md §3; without sensor white noise: v_N,
v_E, L, l per output sample, t = 0 first). So the per-parameter NEES of any
block of runs of ``scenarios/paper_east_1500.yaml`` can be computed in
seconds from the scenario's own seeds, without co-simulation.

The script first co-simulates run 0 (direct backend) and checks that its
residual z − h(θ) equals the regenerated noise; then prints the
per-parameter NEES of every block of ``--block`` runs among the first
``--runs``, how many of the 11 are inside the block's 95 % interval, the NEES
over all runs against the interval of that many runs, and the probability
that an exactly consistent estimator with the batch's correlation has at
least 10 of 11 inside (:func:`ginscal.orchestrator.montecarlo.nees.inside_count_chances`).
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from ginscal.components.estimation import batch
from ginscal.components.physics import ins
from ginscal.components.estimation.observability import N_MEAS, scheduled_sensitivities, whitened_sensitivities
from ginscal.components.physics.sensors import SENSOR_ERROR_NAMES, OutputQuantizer, noise_generator
from ginscal.orchestrator.cosim.master import Master
from ginscal.orchestrator.montecarlo.metrics import nees_bounds
from ginscal.orchestrator.montecarlo.nees import inside_count_chances
from ginscal.orchestrator.scenario import load_scenario
from ginscal.orchestrator.scenario.draws import draw_parameters

PAPER = Path(__file__).resolve().parent.parent / "scenarios" / "paper_east_1500.yaml"
OUTPUTS = ("latitude", "longitude", "v_north", "v_east")
QUANTIZER_ORDER = [2, 3, 0, 1]
"""Columns of the GINS's noise draws (v_N, v_E, L, l) in measurement order (L, l, V_N, V_E)."""


def whitened_noise(seed: int, quanta: tuple[float, float], samples: int) -> np.ndarray:
    """The GINS's output noise of ``samples`` output samples, whitened (÷ q/√12), (samples · 4,)."""
    qp, qv = quanta
    quantizer = OutputQuantizer((qv, qv, qp, qp), noise_generator(seed))
    u = np.array([quantizer.sample() for _ in range(samples)])[:, QUANTIZER_ORDER]
    return (u / (np.array([qp, qp, qv, qv]) / np.sqrt(12.0))).ravel()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=1000)
    parser.add_argument("--block", type=int, default=100)
    parser.add_argument("--seed", type=int, help="random.seed of the scenario (default: the file's)")
    args = parser.parse_args()
    scenario = load_scenario(PAPER, sets=[f"random.seed={args.seed}"] if args.seed is not None else ())
    record = Master(scenario, "direct").run(0)
    p = record.parameters["batch"]
    site = ins.Site.at(p["latitude0"], p["longitude0"], p["height0"])
    h = float(record.time[1] - record.time[0])
    quanta = (p["position_quantum"], p["velocity_quantum"])
    est = batch.BatchCalibration(site, ins.initial_state(site, p["v0_north"], p["v0_east"]), h,
                                 len(record.time) - 1, ins.substep_count(h, p["max_step"]), *quanta,
                                 [p[f"prior_{n}"] for n in SENSOR_ERROR_NAMES])
    samples = est.steps + 1

    # the check: run 0's residual at its true θ is the regenerated noise
    z = batch.measurement_record(*({n: record.column(f"{who}.{n}") for n in OUTPUTS} for who in ("gins", "truth")))
    theta = np.array([record.parameters["gins"][n] for n in SENSOR_ERROR_NAMES])
    x, _ = scheduled_sensitivities(est.site, est.x0, est.h, est.steps, est.substeps, theta, est.injections)
    residual = ((z - est.predicted(x)) * est.whiten).ravel()
    mismatch = np.abs(residual - whitened_noise(record.parameters["gins"]["seed"], quanta, samples)).max()
    print(f"run 0: co-simulated residual − regenerated noise, max {mismatch:.2g} (whitened units)")
    if mismatch > 1e-3:
        raise SystemExit("the regenerated noise is not the GINS's: the analysis below would not apply")

    a = whitened_sensitivities(est._at_zero[2][:, :N_MEAS], est.r_diag, est.prior).reshape(-1, len(theta))
    cov = np.linalg.inv(a.T @ a + np.eye(len(theta)))
    sigma = np.sqrt(np.diag(cov))
    gain = cov @ a.T / sigma[:, None]                                  # w ↦ e/σ
    scaled = np.array([gain @ whitened_noise(draw_parameters(scenario.random, k)[("gins", "seed")], quanta, samples)
                       for k in range(args.runs)])
    lo, hi = nees_bounds(args.block)
    print(f"seed {scenario.random.seed}: per-parameter NEES of blocks of {args.block} runs, "
          f"95 % interval [{lo:.3f}, {hi:.3f}]")
    short = [n.replace("mass_unbalance_", "mu_").replace("gyro_bias_", "gyro_b_").replace("accel_bias_", "acc_b_")
             .replace("accel_scale_", "acc_s_") for n in SENSOR_ERROR_NAMES]
    print("runs        inside  " + " ".join(f"{n:>10}" for n in short))
    for start in range(0, args.runs - args.block + 1, args.block):
        nees = np.mean(scaled[start:start + args.block] ** 2, axis=0)
        inside = int(np.count_nonzero((nees >= lo) & (nees <= hi)))
        print(f"{start:4d}-{start + args.block - 1:<4d}  {inside:2d}/11  " + " ".join(f"{v:10.3f}" for v in nees))
    all_lo, all_hi = nees_bounds(args.runs)
    nees = np.mean(scaled ** 2, axis=0)
    inside = int(np.count_nonzero((nees >= all_lo) & (nees <= all_hi)))
    print(f"all {args.runs} runs: {inside}/11 inside [{all_lo:.3f}, {all_hi:.3f}]: "
          + " ".join(f"{v:.3f}" for v in nees))
    corr = cov / np.outer(sigma, sigma)
    chances = inside_count_chances(corr, args.block, (lo, hi), draws=20000)
    print(f"an exactly consistent estimator with this correlation has >= 10 of 11 inside in "
          f"{100 * (1 - chances[9]):.1f} % of {args.block}-run batches, all 11 in {100 * (1 - chances[10]):.1f} %")


if __name__ == "__main__":
    main()
