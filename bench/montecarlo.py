"""Benchmark of the paper's Monte Carlo batch (not a test).

::

    .venv/bin/python bench/montecarlo.py [--runs 100] [--stop 5000] [--workers 1 2]
                                         [--backends fmu direct] [--breakdown-steps 1000] [--keep DIR]

Runs the batch of ``scenarios/paper_east_1500.yaml`` (GINS, true model and the
three filter cases side by side; by default 100 runs × 5000 s at 1 s)
through :func:`ginscal.orchestrator.montecarlo.batch.run_batch` — exactly what
``ginscal mc`` does: LocalCluster start-up, tasks, run files, summary — once
per backend and worker count, in one invocation, and prints the wall times,
the ratios FMU/direct and 1 worker/2 workers against the targets, and
whether every configuration wrote byte-identical run files.

Columns: ``total`` the whole call, ``loop`` the run loop (no start-up, no
summary), ``s per run`` a run's wall time inside its worker, ``batch layer``
= total − (time inside the workers) / workers: cluster start-up, task
scheduling, run files, summary and figures, and idle workers at the end.

Then a per-step breakdown: one run in this process per backend, with every
instance's ``set_inputs``, ``do_step`` and ``get_outputs`` timed (thread CPU
time, so that other processes on the machine do not inflate it). FMU minus
direct for the same instance and phase is the FMI overhead (fmpy ctypes
call, pythonfmu's per-variable getters and setters, the slave's copies).
"""
from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "scenarios" / "paper_east_1500.yaml"
TARGETS = {"fmu_2_workers_s": 60.0, "fmu_over_direct": 1.25, "one_over_two_workers": 1.8}


def load_average() -> str:
    return " ".join(Path("/proc/loadavg").read_text().split()[:3])


def batch(scenario, backend: str, workers: int, runs: int, out: Path) -> dict:
    """One whole batch into ``out``: wall times [s] of everything, of the run loop, and of the
    runs inside their workers (summed); the rest is start-up, scheduling, files and summary."""
    from ginscal.orchestrator.montecarlo import BatchProgress, run_batch

    started = time.perf_counter()
    with open(os.devnull, "w") as quiet:
        result = run_batch(scenario, out, runs, workers=workers, backend=backend,
                           progress=BatchProgress(runs, 0, quiet))
    total = time.perf_counter() - started
    assert result.finished == list(range(runs)), result.failed
    return {"total": total, "runs": result.wall_time, "in_workers": sum(result.run_seconds.values())}


def run_bytes(out: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted((out / "runs").iterdir())}


class Timer:
    """Wraps a bound method; accumulates its thread CPU time [ns] and call count."""

    def __init__(self, method):
        self.method, self.ns, self.calls = method, 0, 0

    def __call__(self, *args):
        t = time.thread_time_ns()
        self.method(*args)
        self.ns += time.thread_time_ns() - t
        self.calls += 1


def breakdown(scenario, backend: str) -> tuple[dict, float, float]:
    """µs per step of each instance's phases for one run; also the run's wall and thread CPU time [s]."""
    from ginscal.orchestrator.cosim import Master

    with Master(scenario, backend) as master:
        master.run(0)  # warm-up: imports, first-call costs
        timers = {}
        for instance in master.instances:
            for phase in ("set_inputs", "do_step", "get_outputs"):
                timer = timers[instance.name, phase] = Timer(getattr(instance, phase))
                setattr(instance, phase, timer)
        cpu = time.thread_time()
        result = master.run(1)
        cpu = time.thread_time() - cpu
    steps = scenario.n_steps
    return {k: t.ns / 1e3 / steps for k, t in timers.items()}, result.wall_time, cpu


def print_breakdown(scenario, tables: dict) -> None:
    names = list(scenario.instances)
    backends = list(tables)
    print(f"\nPer-step breakdown, thread CPU time [µs per 1 s step], one run of {scenario.n_steps} steps:")
    header = f"{'instance':10s} {'phase':12s}" + "".join(f"{b:>10s}" for b in backends)
    if len(backends) == 2:
        header += f"{'FMI overhead':>14s}"
    print(header)
    totals = {b: 0.0 for b in backends}
    for name in names:
        for phase in ("set_inputs", "do_step", "get_outputs"):
            values = [tables[b][0].get((name, phase), 0.0) for b in backends]
            for b, v in zip(backends, values):
                totals[b] += v
            line = f"{name:10s} {phase:12s}" + "".join(f"{v:10.1f}" for v in values)
            if len(backends) == 2:
                line += f"{values[0] - values[1]:14.1f}"
            print(line)
    print(f"{'all':10s} {'':12s}" + "".join(f"{totals[b]:10.1f}" for b in backends))
    for b in backends:
        _, wall, cpu = tables[b]
        print(f"{b}: one run {wall:.2f} s wall, {cpu:.2f} s CPU "
              f"({1e6 * cpu / scenario.n_steps:.0f} µs per step incl. the master)")


def machine() -> str:
    lscpu = subprocess.run(["lscpu"], capture_output=True, text=True).stdout.splitlines()
    keep = ("Architecture", "Model name", "CPU(s):", "Thread(s) per core", "Core(s) per socket", "L2", "L3")
    return "\n".join(line for line in lscpu if line.startswith(keep))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=100)
    parser.add_argument("--stop", type=float, default=None, help="shorten the runs to this stop time [s]")
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--backends", nargs="+", default=["fmu", "direct"], choices=["fmu", "direct"])
    parser.add_argument("--no-batches", action="store_true", help="only the per-step breakdown")
    parser.add_argument("--keep", type=Path, help="keep the batch folders under this folder")
    args = parser.parse_args(argv)

    from ginscal.fmus.build import ensure_built
    from ginscal.orchestrator.scenario import load_scenario

    ensure_built()
    scenario = load_scenario(PAPER)
    if args.stop is not None:
        scenario = scenario.with_time(stop=args.stop)
    print(f"ginscal Monte Carlo benchmark, {time.strftime('%Y-%m-%d %H:%M:%S %Z')}, nproc {os.cpu_count()}, "
          f"load average {load_average()}")
    print(machine())
    print(f"scenario {scenario.name}: {len(scenario.instances)} instances, {scenario.n_steps} steps of "
          f"{scenario.step:g} s; {args.runs} runs per batch")
    walls, files = {}, {}
    if not args.no_batches:
        root = Path(tempfile.mkdtemp(prefix="ginscal-bench-")) if args.keep is None else args.keep
        print(f"\n{'backend':8s} {'workers':>7s} {'total [s]':>10s} {'loop [s]':>9s} {'s per run':>10s} "
              f"{'batch layer [s]':>16s}  load average")
        for backend in args.backends:
            for workers in args.workers:
                out = root / f"{backend}-{workers}"
                shutil.rmtree(out, ignore_errors=True)
                ensure_built()  # the components may have changed since the last configuration
                w = walls[backend, workers] = batch(scenario, backend, workers, args.runs, out)
                files[backend, workers] = run_bytes(out)
                print(f"{backend:8s} {workers:7d} {w['total']:10.1f} {w['runs']:9.1f} "
                      f"{w['in_workers'] / args.runs:10.2f} {w['total'] - w['in_workers'] / workers:16.1f}"
                      f"  {load_average()}", flush=True)
        if args.keep is None:
            shutil.rmtree(root, ignore_errors=True)
        first = next(iter(files.values()))
        print("run files byte-identical across all configurations:",
              all(f == first for f in files.values()))
        print("\nratios (total wall time):")
        for workers in args.workers:
            if ("fmu", workers) in walls and ("direct", workers) in walls:
                r = walls["fmu", workers]["total"] / walls["direct", workers]["total"]
                print(f"  FMU / direct, {workers} worker(s): {r:.2f}  (target <= {TARGETS['fmu_over_direct']})")
        for backend in args.backends:
            if (backend, 1) in walls and (backend, 2) in walls:
                r = walls[backend, 1]["total"] / walls[backend, 2]["total"]
                print(f"  1 worker / 2 workers, {backend}: {r:.2f}  (target >= {TARGETS['one_over_two_workers']})")
        if ("fmu", 2) in walls:
            print(f"  FMU, 2 workers: {walls['fmu', 2]['total']:.1f} s  (target <= {TARGETS['fmu_2_workers_s']:g} s"
                  f" for 100 runs x 5000 s)")
    tables = {b: breakdown(scenario, b) for b in args.backends}
    print_breakdown(scenario, tables)
    return 0


if __name__ == "__main__":
    sys.exit(main())
