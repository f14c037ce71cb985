"""Cost of one batch estimate (BatchCalibration.estimate) on the paper's test, against a git revision.

    OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/batch_cost.py [RECORDS] [--base REV] [--scale S]

Draws RECORDS (default 10) synthetic records of the paper's test (5000 s at 1 s,
θ from S × Table 1, default S = 1, the prior Table 1; the GINS's quantization noise), estimates each with this
checkout's components/estimation/batch.py and with the one of REV (default main; loaded
from ``git show REV:components/estimation/batch.py`` against this checkout's other
components), three repeats alternating the two, and prints the median and
minimum thread CPU time per estimate, the iterations, the sensitivity passes
and max_i |θ̂_i − θ̂_i(REV)| / σ_i per record (docs/performance.md).
"""
import argparse, subprocess, sys, time, types
import numpy as np
from ginscal.components.estimation import batch
from ginscal.components.physics import ins
from ginscal.components.physics.sensors import TABLE1_SIGMA
from ginscal.components.physics.parameters import PAPER_LATITUDE, PAPER_LONGITUDE, PAPER_V0_EAST

parser = argparse.ArgumentParser()
parser.add_argument("records", nargs="?", type=int, default=10)
parser.add_argument("--base", default="main")
parser.add_argument("--scale", type=float, default=1.0)
args = parser.parse_args()
source = subprocess.run(["git", "show", f"{args.base}:components/estimation/batch.py"], capture_output=True, text=True,
                        check=True).stdout
base = types.ModuleType("ginscal.components._batch_base")
base.__package__ = "ginscal.components"
sys.modules[base.__name__] = base
exec(compile(source, f"{args.base}:components/estimation/batch.py", "exec"), base.__dict__)

site = ins.Site.at(PAPER_LATITUDE, PAPER_LONGITUDE, 0.0)
x0 = ins.initial_state(site, 0.0, PAPER_V0_EAST)
steps, prior = 5000, TABLE1_SIGMA.as_array()
new, old = batch.BatchCalibration(site, x0, 1.0, steps), base.BatchCalibration(site, x0, 1.0, steps)
rng = np.random.default_rng(7)
records = [batch.synthetic_record(site, x0, 1.0, steps, 1, args.scale * prior * rng.standard_normal(11), rng=rng, truth=new.truth)
           for _ in range(args.records)]
new.estimate(records[0]), old.estimate(records[0])
times = {"base": [], "new": []}
for repeat in range(3):
    for z in records:
        for name, cal in (("base", old), ("new", new)):
            t = time.thread_time()
            res = cal.estimate(z)
            times[name].append(time.thread_time() - t)
            if repeat == 0:
                times.setdefault(name + "_res", []).append(res)
for name in ("base", "new"):
    t = np.array(times[name]) * 1e3
    r = times[name + "_res"]
    print(f"{name:4s}: median {np.median(t):.1f} ms, min {t.min():.1f} ms per estimate; iterations "
          f"{[x.iterations for x in r]}; passes {[getattr(x, 'passes', x.iterations) for x in r]}; "
          f"converged {all(x.converged for x in r)}")
diff = [np.max(np.abs(a.theta - b.theta) / b.sigma) for a, b in zip(times["new_res"], times["base_res"])]
print("max_i |θ̂_i − θ̂_i(base)| / σ_i per record:", np.array(diff).round(6))
print("max |σ − σ(base)| / σ:", max(np.max(np.abs(a.sigma - b.sigma) / b.sigma)
                                   for a, b in zip(times["new_res"], times["base_res"])))
