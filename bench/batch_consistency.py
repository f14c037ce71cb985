"""Consistency of the batch estimator on synthetic records of the paper's test (no co-simulation).

    .venv/bin/python bench/batch_consistency.py SCALE RUNS [gauss]

Draws θ from SCALE × Table 1 (the prior likewise), simulates the GINS with
ins.integrate plus uniform output noise of the GINS's quanta (or Gaussian noise
of the same variance with ``gauss``), estimates with BatchCalibration and
prints the per-parameter NEES and the full NEES over RUNS runs (docs/results.md).
"""
import sys, numpy as np, time
from ginscal.components.physics import ins
from ginscal.components.estimation import batch
from ginscal.components.physics.sensors import TABLE1_SIGMA
from ginscal.components.physics.parameters import PAPER_LATITUDE, PAPER_LONGITUDE, PAPER_V0_EAST
scale=float(sys.argv[1]); runs=int(sys.argv[2]); gauss = len(sys.argv)>3 and sys.argv[3]=="gauss"
site=ins.Site.at(PAPER_LATITUDE, PAPER_LONGITUDE, 0.0)
x0=ins.initial_state(site, 0.0, PAPER_V0_EAST)
prior=TABLE1_SIGMA.as_array()*scale
est=batch.BatchCalibration(site, x0, 1.0, 5000, 1, prior_sigma=prior)
rng=np.random.default_rng(99)
E=[];S=[];F=[]
t0=time.time()
for k in range(runs):
    th=prior*rng.standard_normal(11)
    if gauss:
        z=batch.synthetic_record(site,x0,1.0,5000,1,th,rng=None,truth=est.truth)
        from ginscal.components.physics.sensors import POSITION_QUANTUM, VELOCITY_QUANTUM
        w=np.array([POSITION_QUANTUM]*2+[VELOCITY_QUANTUM]*2)/np.sqrt(12)
        z=z+rng.standard_normal(z.shape)*w
    else:
        z=batch.synthetic_record(site,x0,1.0,5000,1,th,rng=rng,truth=est.truth)
    r=est.estimate(z)
    e=r.theta-th
    E.append(e/r.sigma); F.append(e@np.linalg.solve(r.covariance,e))
E=np.array(E)
print(f"scale {scale} runs {runs} gauss={gauss} wall {time.time()-t0:.0f}s")
print("per-param NEES", np.round((E**2).mean(0),3)); print("full", np.mean(F))
