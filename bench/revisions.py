"""This checkout's runs against another checkout's, interleaved on the same machine (not a test).

::

    git worktree add ../before REV && (cd ../before && ./setup.sh)     # the other revision, its own .venv
    .venv/bin/python bench/revisions.py ../before [--rounds 3] [--runs 5] [--backends fmu direct record]

A 2-core virtual machine's speed drifts by ±10 % from one minute to the next,
more than a change is allowed to cost (docs/performance.md), so two Monte
Carlo batches measured one after the other do not compare two revisions.
This does: for each round and backend, a process of the other checkout
then one of this checkout (each with its own ``.venv``) builds a master of
the paper's scenario, makes two warm-up runs (the first calls of the
kernels; on the record backend the gain sequences), then times ``--runs``
runs of the 5000-s test in thread CPU time. Prints, per backend, the median
run of each checkout and their ratio (this / other).
"""
from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = "scenarios/paper_east_1500.yaml"

RUNS = r'''
import json, sys, time
from ginscal.orchestrator.cosim.records import make_master
from ginscal.orchestrator.scenario import load_scenario
with make_master(load_scenario(sys.argv[1]), sys.argv[2]) as master:
    master.run(0)
    master.run(1)
    times = []
    for run in range(2, 2 + int(sys.argv[3])):
        cpu = time.thread_time()
        master.run(run)
        times.append(time.thread_time() - cpu)
print(json.dumps(times))
'''


def timed_runs(checkout: Path, backend: str, runs: int) -> list[float]:
    """Thread CPU seconds of ``runs`` runs of the paper's test on one master, in a process of ``checkout``."""
    python = checkout / ".venv" / "bin" / "python"
    if not python.exists():
        raise SystemExit(f"revisions: {python} not found: run ./setup.sh in {checkout} first")
    done = subprocess.run([str(python), "-c", RUNS, SCENARIO, backend, str(runs)], cwd=checkout,
                          capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise SystemExit(f"revisions: the run in {checkout} failed:\n{done.stderr[-2000:]}")
    times: list[float] = json.loads(done.stdout.splitlines()[-1])
    return times


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("other", type=Path, help="the other checkout (with its own .venv)")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--runs", type=int, default=5, help="timed runs per process")
    parser.add_argument("--backends", nargs="+", default=["fmu", "direct", "record"])
    args = parser.parse_args(argv)
    other = args.other.resolve()
    times: dict[tuple[str, Path], list[float]] = {}
    for round_ in range(1, args.rounds + 1):
        for backend in args.backends:
            for checkout in (other, ROOT):
                times.setdefault((backend, checkout), []).extend(timed_runs(checkout, backend, args.runs))
                print(f"round {round_}/{args.rounds}, {backend}, {checkout}: done", file=sys.stderr, flush=True)
    print(f"the paper's 5000-s run, thread CPU, median of {args.rounds * args.runs} runs per checkout")
    print(f"{'backend':8s} {'other [s]':>10s} {'this [s]':>10s} {'this / other':>13s}")
    for backend in args.backends:
        before = statistics.median(times[backend, other])
        after = statistics.median(times[backend, ROOT])
        print(f"{backend:8s} {before:10.3f} {after:10.3f} {after / before:13.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
