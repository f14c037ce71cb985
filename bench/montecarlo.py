"""Benchmark of the paper's Monte Carlo against the targets of the performance issue (not a test).

::

    .venv/bin/python bench/montecarlo.py [--runs 100] [--stop 5000 s] [--workers 1 2]
        [--backends fmu direct record] [--skip batches,linearity,memory,first-step,no-numba,breakdown]
        [--linearity-runs 4 12] [--linearity-repeats 3] [--no-numba-stop 300] [--first-step-repeats 3]
        [--breakdown-steps 1000] [--record-rtol 1e-10] [--scenario PATH] [--json PATH] [--keep DIR]

One invocation, on ``scenarios/paper_east_1500.yaml`` (section 1: or ``--scenario``) with all its
estimators (the GINS, the true model, filter cases 1, 2, 3 and the batch
estimator; by default 100 runs × 5000 s at 1 s), measures:

1. **batches** — the wall time of the whole batch through
   :func:`ginscal.orchestrator.montecarlo.batch.run_batch`, exactly what
   ``ginscal mc`` does (LocalCluster start-up, tasks, run files, summary and
   figures), for every backend × worker count; the ratios 1 worker / 2
   workers; whether the fmu and direct configurations wrote byte-identical
   run files and summary.csv; for the record backend, the largest relative
   difference of its summary.csv numbers and of its run files' numbers from
   the others'. A backend that the ``ginscal mc`` command line does not
   offer in this checkout is reported as not available and skipped.
2. **linearity** — per backend on 2 workers, the marginal wall-time cost of
   ``--linearity-runs`` (4 → 12 runs at the full duration) and of the
   duration (half → full, e.g. 2500 → 5000 s, set by the override
   ``time.stop`` as ``ginscal mc --set`` does, 12 runs), each as seconds
   per run-second; medians over ``--linearity-repeats`` batches. Linear
   means the two marginals of the time spent inside the workers (the runs'
   cost) agree (within :data:`LINEARITY_TOLERANCE`); the same ratio of the
   wall time is printed too, but it also holds the batch's own costs that
   grow with the duration and not with the runs (the summary's Cramér–Rao
   curves and figures, the record backend's truth record per worker).
3. **memory** — the peak resident memory (``VmHWM`` of ``/proc/PID/status``,
   sampled every 0.1 s) of every Dask worker process (the child processes
   of this one that the LocalCluster spawns) during the 12-run batch of
   section 2 and the 100-run 2-worker batch of section 1: ≤ 400 MB, and flat
   in the number of runs.
4. **first step** — a fresh Python process (FMUs unpacked anew into its own
   temporary folders, the compiled-code cache warmed by ``ginscal
   build-fmus``) builds the fmu-backend master and runs: time from the start
   of the instantiation to the first completed co-simulation step (all
   instances, the compiled kernels' first load included).
5. **no numba** — a process with ``GINSCAL_NO_NUMBA=1`` (the FMUs' numpy
   reference, components/compiled.py) and one without run the paper's
   scenario for ``--no-numba-stop`` s on the fmu backend; largest relative
   difference of every recorded column, against the tolerances of
   tests/test_kernels.py (:data:`NO_NUMBA_PARTS`).
6. **breakdown** (optional, ``--breakdown-steps N``, 0 skips it) — one run
   of N steps in this process per backend (fmu, direct), every instance's
   ``set_inputs``, ``do_step`` and ``get_outputs`` timed in thread CPU time;
   FMU minus direct is the FMI overhead.

It ends with a table of every figure against its target ("met" / "not
met"; wall-time targets only apply at the paper's size, 100 runs × 5000 s),
also written as JSON with ``--json``. ``--skip`` leaves sections out;
``--runs`` and ``--stop`` shrink the batches for a smoke check.
"""
from __future__ import annotations

import argparse
import csv
import hashlib
import json
import math
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "scenarios" / "paper_east_1500.yaml"
SECTIONS = ("batches", "linearity", "memory", "first-step", "no-numba", "breakdown")
WALL_TARGETS = {"fmu": 25.0, "direct": 15.0, "record": 8.0}
"""Wall time [s] of the paper's 100-run batch on 2 workers, per backend (issue 13)."""
ONE_OVER_TWO_WORKERS = 1.8
LINEARITY_TOLERANCE = 0.15
"""The two marginal costs per run-second agree when their ratio is within 1 ± this."""
MEMORY_TARGET_MB = 400.0
MEMORY_FLAT_TOLERANCE = 0.10
"""Flat in runs: the peak of the large batch at most this fraction above the small batch's."""
FIRST_STEP_TARGET_S = 1.0
NO_NUMBA_PARTS = ("co-simulation", "analysis")
"""The recorded columns of the co-simulation and of the post-run analyses (the batch estimator).

Without numba an FMU runs the numpy reference, which makes its products with
BLAS; the compiled kernels make them with the loops of components/linalg.py.
Each product is within its rounding bound either way (tests/test_linalg.py),
and a kernel is the reference with the loops' products bit for bit
(tests/test_kernels.py); the difference of the two whole runs is that
rounding carried through the filters, reported here, not asserted. What is
asserted: the FMU without numba gives the bits of the direct backend without
numba (the same numpy reference, the same BLAS environment)."""


# --------------------------------------------------------------------------- helpers

def load_average() -> str:
    return " ".join(Path("/proc/loadavg").read_text().split()[:3])


def machine() -> str:
    lscpu = subprocess.run(["lscpu"], capture_output=True, text=True).stdout.splitlines()
    keep = ("Architecture", "Model name", "CPU(s):", "Thread(s) per core", "Core(s) per socket", "L2", "L3")
    return "\n".join(line for line in lscpu if line.startswith(keep))


def git_head() -> str:
    head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True, text=True)
    dirty = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain", "--untracked-files=no"],
                           capture_output=True, text=True).stdout.strip()
    return head.stdout.strip() + (" (modified)" if dirty else "")


def scenario_at(stop: str, path: Path = PAPER):
    """The scenario (default the paper's) with ``time.stop`` overridden as ``ginscal mc --set time.stop=STOP`` does."""
    from ginscal.orchestrator.scenario import load_scenario

    return load_scenario(path, sets=[f"time.stop={stop}"])


def backend_offered(backend: str) -> bool:
    """Whether ``ginscal mc --backend BACKEND`` is accepted by this checkout's command line."""
    from ginscal.orchestrator.cli import mc

    parser = argparse.ArgumentParser()
    mc.add_arguments(parser)
    action = next(a for a in parser._actions if "--backend" in a.option_strings)
    return backend in (action.choices or ())


def relative_difference(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """|a − b| / max(|a|, |b|) elementwise; 0 where both are equal (zeros and equal infinities
    included), NaN against a number counts as 1."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    with np.errstate(invalid="ignore", divide="ignore"):
        d = np.abs(a - b) / np.maximum(np.abs(a), np.abs(b))
    d[(a == b) | (np.isnan(a) & np.isnan(b))] = 0.0
    d[np.isnan(a) != np.isnan(b)] = 1.0
    return d


def worst(d: np.ndarray) -> float:
    return float(np.max(d)) if d.size else 0.0


class MemorySampler:
    """Peak resident memory [MB] of every worker process spawned under this process while active.

    Reads ``VmHWM`` (the kernel's own high-water mark of resident memory) of
    each Python child process every ``interval`` s; the last reading before a
    worker exits is its peak to within what it allocated in its last interval.
    """

    def __init__(self, interval: float = 0.1):
        import psutil

        self.interval, self.me, self.peaks = interval, psutil.Process(), {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._sample, daemon=True)

    def _sample(self) -> None:
        import psutil

        while not self._stop.is_set():
            for child in self.me.children(recursive=True):
                try:
                    cmd = " ".join(child.cmdline())
                    if "python" not in cmd or "resource_tracker" in cmd or "forkserver" in cmd:
                        continue
                    for line in Path(f"/proc/{child.pid}/status").read_text().splitlines():
                        if line.startswith("VmHWM:"):
                            mb = int(line.split()[1]) / 1024
                            self.peaks[child.pid] = max(self.peaks.get(child.pid, 0.0), mb)
                except (psutil.Error, OSError, ValueError):
                    continue
            self._stop.wait(self.interval)

    def __enter__(self) -> "MemorySampler":
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()


def run_batch_timed(scenario, backend: str, workers: int, runs: int, out: Path) -> dict:
    """One whole batch into ``out`` (what ``ginscal mc`` runs): wall times [s] and workers' peak memory [MB]."""
    from ginscal.fmus.build import ensure_built
    from ginscal.orchestrator.montecarlo import BatchProgress, run_batch

    shutil.rmtree(out, ignore_errors=True)
    ensure_built()  # the components may have changed since the last configuration
    with open(os.devnull, "w") as quiet, MemorySampler() as memory:
        started = time.perf_counter()
        result = run_batch(scenario, out, runs, workers=workers, backend=backend,
                           progress=BatchProgress(runs, 0, quiet))
        total = time.perf_counter() - started
    if result.finished != list(range(runs)):
        raise RuntimeError(f"{backend}, {workers} workers: runs failed: {result.failed}")
    in_workers = sum(result.run_seconds.values())
    return {"backend": backend, "workers": workers, "runs": runs, "stop_s": scenario.stop,
            "total_s": total, "loop_s": result.wall_time, "in_workers_s": in_workers,
            "per_run_s": in_workers / runs, "batch_layer_s": total - in_workers / workers,
            "worker_peak_mb": sorted(memory.peaks.values(), reverse=True)[:workers],
            "load_average": load_average()}


def file_digests(out: Path) -> dict[str, str]:
    """SHA-256 of every run file and of summary.csv."""
    files = sorted((out / "runs").glob("*.parquet")) + [out / "summary.csv"]
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in files if p.exists()}


def summary_numbers(path: Path) -> tuple[list, np.ndarray]:
    """The row keys (instance, parameter) and the numeric cells of summary.csv, shape (rows, columns)."""
    with open(path, newline="", encoding="utf-8") as f:
        rows = list(csv.reader(f))
    header, body = rows[0], rows[1:]
    numeric = [j for j, name in enumerate(header) if name not in
               ("instance", "model", "parameter", "source", "unit", "nees_consistent")]
    keys = [(r[0], r[2]) for r in body]
    values = np.array([[float(r[j]) if r[j] not in ("", "n/a") else math.nan for j in numeric] for r in body])
    return keys, values


def compare_batches(a: Path, b: Path) -> dict:
    """Largest relative difference of summary.csv numbers and of the run files' numbers, b against a."""
    from ginscal.orchestrator.results.signals import read_signals

    keys_a, sum_a = summary_numbers(a / "summary.csv")
    keys_b, sum_b = summary_numbers(b / "summary.csv")
    index_b = {k: i for i, k in enumerate(keys_b)}
    common = [(i, index_b[k]) for i, k in enumerate(keys_a) if k in index_b]
    summary = worst(relative_difference(sum_a[[i for i, _ in common]], sum_b[[j for _, j in common]]))
    runs, columns_missing = 0.0, set()
    for path in sorted((a / "runs").glob("*.parquet")):
        ra, rb = read_signals(path), read_signals(b / "runs" / path.name)
        where = {c: j for j, c in enumerate(rb.columns)}
        columns_missing |= {c for c in ra.columns if c not in where}
        pairs = [(i, where[c]) for i, c in enumerate(ra.columns) if c in where]
        if ra.values.shape[0] != rb.values.shape[0]:
            runs = 1.0
            continue
        runs = max(runs, worst(relative_difference(ra.values[:, [i for i, _ in pairs]],
                                                   rb.values[:, [j for _, j in pairs]])))
    return {"summary_rel": summary, "runs_rel": runs, "summary_rows_compared": len(common),
            "summary_rows_missing": len(keys_a) - len(common), "columns_missing": sorted(columns_missing)}


# --------------------------------------------------------------------------- sections

def section_batches(args, scenario, backends: list[str], root: Path) -> dict:
    print(f"\n== 1. Batches: {args.runs} runs × {scenario.stop:g} s, backends {', '.join(backends)}, "
          f"workers {' '.join(map(str, args.workers))}")
    print(f"{'backend':8s} {'workers':>7s} {'total [s]':>10s} {'loop [s]':>9s} {'s per run':>10s} "
          f"{'batch layer [s]':>16s} {'worker peak RSS [MB]':>22s}  load average")
    walls, digests, folders = {}, {}, {}
    for backend in backends:
        for workers in args.workers:
            out = folders[backend, workers] = root / f"{backend}-{workers}"
            w = walls[backend, workers] = run_batch_timed(scenario, backend, workers, args.runs, out)
            digests[backend, workers] = file_digests(out)
            print(f"{backend:8s} {workers:7d} {w['total_s']:10.1f} {w['loop_s']:9.1f} {w['per_run_s']:10.2f} "
                  f"{w['batch_layer_s']:16.1f} {' '.join(f'{m:.0f}' for m in w['worker_peak_mb']):>22s}"
                  f"  {w['load_average']}", flush=True)
    result = {"configurations": list(walls.values())}
    same = [k for k in digests if k[0] in ("fmu", "direct")]
    if len(same) > 1:
        first = digests[same[0]]
        result["fmu_direct_identical"] = all(digests[k] == first for k in same)
        print(f"run files and summary.csv byte-identical across {', '.join(f'{b}/{w}' for b, w in same)}: "
              f"{result['fmu_direct_identical']}")
    record = [k for k in digests if k[0] == "record"]
    if len(record) > 1:
        result["record_identical_across_workers"] = all(digests[k] == digests[record[0]] for k in record)
        print(f"record backend: files byte-identical across worker counts: "
              f"{result['record_identical_across_workers']}")
    if record and same:
        c = result["record_vs_others"] = compare_batches(folders[same[0]], folders[record[0]])
        print(f"record vs {same[0][0]}: max relative difference, summary.csv numbers {c['summary_rel']:.3g} "
              f"({c['summary_rows_compared']} rows), run files {c['runs_rel']:.3g}"
              + (f"; columns missing in record: {', '.join(c['columns_missing'])}" if c["columns_missing"] else ""))
    ratios = {}
    for backend in backends:
        if (backend, 1) in walls and (backend, 2) in walls:
            r = ratios[backend] = walls[backend, 1]["total_s"] / walls[backend, 2]["total_s"]
            print(f"1 worker / 2 workers, {backend}: {r:.2f}  (target >= {ONE_OVER_TWO_WORKERS})")
    for backend in backends:
        if (backend, 2) in walls:
            print(f"{backend}, 2 workers: {walls[backend, 2]['total_s']:.1f} s  (target <= "
                  f"{WALL_TARGETS[backend]:g} s for 100 runs × 5000 s)")
    result["one_over_two"] = ratios
    return result


def section_linearity(args, stop: float, backends: list[str], root: Path) -> dict:
    few, many = args.linearity_runs
    half = stop / 2
    print(f"\n== 2. Linearity, 2 workers, median of {args.linearity_repeats}: {few} → {many} runs at {stop:g} s, "
          f"{half:g} → {stop:g} s with {many} runs (marginal wall time per run-second)")
    full, short = scenario_at(f"{stop!r} s"), scenario_at(f"{half!r} s")
    result = {}
    for backend in backends:
        times = {"few": [], "many": [], "short": []}
        peaks = []
        for _ in range(args.linearity_repeats):
            for key, scen, runs in (("few", full, few), ("many", full, many), ("short", short, many)):
                w = run_batch_timed(scen, backend, 2, runs, root / f"lin-{backend}")
                times[key].append(w)
                if key == "many":
                    peaks.extend(w["worker_peak_mb"])
        med = {k: statistics.median(w["total_s"] for w in v) for k, v in times.items()}
        med_workers = {k: statistics.median(w["in_workers_s"] for w in v) for k, v in times.items()}
        per_run = (med["many"] - med["few"]) / ((many - few) * stop)
        per_second = (med["many"] - med["short"]) / (many * (stop - half))
        work_run = (med_workers["many"] - med_workers["few"]) / ((many - few) * stop)
        work_second = (med_workers["many"] - med_workers["short"]) / (many * (stop - half))
        ratio = per_run / per_second if per_second > 0 else math.inf
        worker_ratio = work_run / work_second if work_second > 0 else math.inf
        r = result[backend] = {
            "wall_s": med, "in_workers_s": med_workers,
            "marginal_runs_us_per_run_s": 1e6 * per_run, "marginal_duration_us_per_run_s": 1e6 * per_second,
            "ratio": ratio, "worker_ratio": worker_ratio, "worker_marginal_runs_us_per_run_s": 1e6 * work_run,
            "worker_marginal_duration_us_per_run_s": 1e6 * work_second,
            "fixed_s": med["few"] - few * stop * per_run, "peak_mb_many": max(peaks) if peaks else None,
            "all_totals_s": {k: [w["total_s"] for w in v] for k, v in times.items()}}
        print(f"{backend}: batch wall {few}×{stop:g} s {med['few']:.1f} s, {many}×{stop:g} s {med['many']:.1f} s, "
              f"{many}×{half:g} s {med['short']:.1f} s")
        print(f"  marginal cost, wall per run-second: runs {r['marginal_runs_us_per_run_s']:.1f} µs, duration "
              f"{r['marginal_duration_us_per_run_s']:.1f} µs, ratio {ratio:.2f} (linear: within "
              f"±{100 * LINEARITY_TOLERANCE:.0f} %); fixed cost {r['fixed_s']:.1f} s")
        print(f"  inside the workers (summed over workers): runs {r['worker_marginal_runs_us_per_run_s']:.1f} µs, "
              f"duration {r['worker_marginal_duration_us_per_run_s']:.1f} µs per run-second, ratio "
              f"{worker_ratio:.2f} (the verdict: the wall ratio also holds the batch's own cost that grows "
              f"with the duration but not with the runs — the summary's Cramér–Rao curves and figures over "
              f"the recorded times, the record backend's shared truth record per worker)")
    return result


def section_memory(args, stop: float, backends: list[str], root: Path, batches: dict, linearity: dict) -> dict:
    small = args.linearity_runs[1]
    print("\n== 3. Memory: peak resident memory per worker process (VmHWM), 2 workers")
    result = {}
    for backend in backends:
        lin = linearity.get(backend, {}).get("peak_mb_many")
        if lin is None:
            lin = max(run_batch_timed(scenario_at(f"{stop!r} s"), backend, 2, small,
                                      root / f"mem-{backend}")["worker_peak_mb"])
        big = next((max(c["worker_peak_mb"]) for c in batches.get("configurations", [])
                    if c["backend"] == backend and c["workers"] == 2), None)
        r = result[backend] = {f"{small}_runs_mb": lin, f"{args.runs}_runs_mb": big,
                               "growth": None if big is None else big / lin - 1}
        print(f"{backend}: {small} runs {lin:.0f} MB" + ("" if big is None else
              f", {args.runs} runs {big:.0f} MB ({100 * r['growth']:+.1f} %)") + f"  (target <= {MEMORY_TARGET_MB:g} MB)")
    return result


FIRST_STEP = r'''
import json, sys, time
started = time.perf_counter()
from ginscal.orchestrator.cosim import Master
from ginscal.orchestrator.scenario import load_scenario
scenario = load_scenario(sys.argv[1], sets=["time.stop=3 s"])
imported = time.perf_counter()

class FirstStep:
    first = None
    def start(self, info): pass
    def event(self, t, level, message): pass
    def finish(self, status): pass
    def block(self, time_, values):
        if self.first is None:
            self.first = time.perf_counter()

sink = FirstStep()
made = time.perf_counter()
master = Master(scenario, "fmu")
instantiated = time.perf_counter()
result = master.run(0, sinks=[sink], block_steps=1)
master.close()
print(json.dumps({"imports_s": imported - started, "instantiation_s": instantiated - made,
                  "first_step_s": sink.first - made, "status": result.status}))
'''


def section_first_step(args) -> dict:
    print(f"\n== 4. Fresh worker, fmu backend: new process, FMUs unpacked anew, median of {args.first_step_repeats}")
    rows = []
    for _ in range(args.first_step_repeats):
        started = time.perf_counter()
        done = subprocess.run([sys.executable, "-c", FIRST_STEP, str(PAPER)], capture_output=True, text=True,
                              timeout=600)
        if done.returncode != 0:
            raise RuntimeError(done.stderr)
        row = json.loads(done.stdout.strip().splitlines()[-1])
        row["process_s"] = time.perf_counter() - started
        rows.append(row)
    med = {k: statistics.median(r[k] for r in rows) for k in ("imports_s", "instantiation_s", "first_step_s",
                                                               "process_s")}
    print(f"imports {med['imports_s']:.2f} s; instantiation (extract + fmi2Instantiate, 5 FMUs) "
          f"{med['instantiation_s']:.2f} s; from instantiation to the first completed step "
          f"{med['first_step_s']:.2f} s [{min(r['first_step_s'] for r in rows):.2f}, "
          f"{max(r['first_step_s'] for r in rows):.2f}] (target <= {FIRST_STEP_TARGET_S:g} s); "
          f"whole process {med['process_s']:.2f} s")
    return {"median": med, "all": rows}


NO_NUMBA = r'''
import json, sys
import numpy as np
from ginscal.components import compiled
from ginscal.orchestrator.cosim import Master
from ginscal.orchestrator.scenario import load_scenario
scenario = load_scenario(sys.argv[1], sets=[f"time.stop={sys.argv[2]} s"])
with Master(scenario, sys.argv[4]) as master:
    result = master.run(0)
np.save(sys.argv[3], result.values)
print(json.dumps({"compiled": compiled.AVAILABLE, "status": result.status, "wall_s": result.wall_time,
                  "columns": list(result.columns), "cosim_columns": len(master.cosim_columns),
                  "numba_loaded": "numba" in sys.modules}))
'''


def section_no_numba(args, folder: Path) -> dict:
    print(f"\n== 5. Without numba: fmu backend, run 0 of {args.no_numba_stop:g} s, GINSCAL_NO_NUMBA=1 vs compiled")
    runs = {}
    for name, flag, backend in (("compiled", "0", "fmu"), ("reference", "1", "fmu"), ("direct reference", "1", "direct")):
        path = folder / f"{name.replace(' ', '_')}.npy"
        env = {**os.environ, "GINSCAL_NO_NUMBA": flag}
        done = subprocess.run([sys.executable, "-c", NO_NUMBA, str(PAPER), repr(args.no_numba_stop), str(path),
                               backend],
                              capture_output=True, text=True, timeout=1800, env=env)
        if done.returncode != 0:
            raise RuntimeError(done.stderr)
        info = json.loads(done.stdout.strip().splitlines()[-1])
        info["values"] = np.load(path)
        runs[name] = info
    c, r, rd = runs["compiled"], runs["reference"], runs["direct reference"]
    assert c["columns"] == r["columns"] and c["status"] == r["status"] == "ok", (c["status"], r["status"])
    d = relative_difference(c["values"], r["values"]) if c["values"].shape == r["values"].shape else None
    split = c["cosim_columns"]
    per_column = {col: worst(d[:, j]) for j, col in enumerate(c["columns"])} if d is not None else {}
    result = {"compiled_s": c["wall_s"], "reference_s": r["wall_s"], "reference_used_numba": r["numba_loaded"],
              "compiled_ran_compiled": c["compiled"], "reference_ran_compiled": r["compiled"],
              "max_rel": {"co-simulation": worst(d[:, :split]) if d is not None else 1.0,
                          "analysis": worst(d[:, split:]) if d is not None else 1.0},
              "reference_equals_direct_reference": bool(np.array_equal(r["values"], rd["values"], equal_nan=True)),
              "columns": len(c["columns"]),
              "worst_columns": sorted(per_column.items(), key=lambda kv: -kv[1])[:5]}
    print(f"compiled run {c['wall_s']:.2f} s, reference run {r['wall_s']:.2f} s (numba imported there: "
          f"{r['numba_loaded']}); {len(c['columns'])} columns × {c['values'].shape[0]} rows")
    for part in NO_NUMBA_PARTS:
        print(f"  {part} columns: max relative difference {result['max_rel'][part]:.3g} (BLAS vs the loops' products)")
    print(f"  the FMU without numba gives the direct backend's reference bit for bit: "
          f"{result['reference_equals_direct_reference']}")
    print("  largest: " + ", ".join(f"{k} {v:.2g}" for k, v in result["worst_columns"]))
    return result


class Timer:
    """Wraps a bound method; accumulates its thread CPU time [ns] and call count."""

    def __init__(self, method):
        self.method, self.ns, self.calls = method, 0, 0

    def __call__(self, *args):
        t = time.thread_time_ns()
        self.method(*args)
        self.ns += time.thread_time_ns() - t
        self.calls += 1


class AnalysisTimes:
    """A sink keeping the post-run analyses' own timing messages."""

    def __init__(self):
        self.messages = []

    def start(self, info): pass
    def block(self, time_, values): pass
    def finish(self, status): pass

    def event(self, t, level, message):
        if "analysis of the" in message:
            self.messages.append(message)


def breakdown(scenario, backend: str) -> tuple[dict, float, float, list]:
    """µs per step of each instance's phases for one run; the run's wall and thread CPU time [s]; analyses."""
    from ginscal.orchestrator.cosim import Master

    with Master(scenario, backend) as master:
        master.run(0)  # warm-up: imports, first-call costs
        timers = {}
        for instance in master.instances:
            for phase in ("set_inputs", "do_step", "get_outputs"):
                timer = timers[instance.name, phase] = Timer(getattr(instance, phase))
                setattr(instance, phase, timer)
        sink = AnalysisTimes()
        cpu = time.thread_time()
        result = master.run(1, sinks=[sink])
        cpu = time.thread_time() - cpu
    steps = scenario.n_steps
    return {k: t.ns / 1e3 / steps for k, t in timers.items()}, result.wall_time, cpu, sink.messages


def section_breakdown(args, backends: list[str]) -> dict:
    scenario = scenario_at(f"{args.breakdown_steps} s")
    names = [n for n, s in scenario.instances.items() if not s.is_analysis]
    backends = [b for b in backends if b in ("fmu", "direct")]
    tables = {b: breakdown(scenario, b) for b in backends}
    print(f"\n== 6. Per-step breakdown, thread CPU time [µs per 1 s step], one run of {scenario.n_steps} steps:")
    header = f"{'instance':10s} {'phase':12s}" + "".join(f"{b:>10s}" for b in backends)
    if len(backends) == 2:
        header += f"{'FMI overhead':>14s}"
    print(header)
    totals = {b: 0.0 for b in backends}
    rows = []
    for name in names:
        for phase in ("set_inputs", "do_step", "get_outputs"):
            values = [tables[b][0].get((name, phase), 0.0) for b in backends]
            rows.append({"instance": name, "phase": phase, **dict(zip(backends, values))})
            for b, v in zip(backends, values):
                totals[b] += v
            line = f"{name:10s} {phase:12s}" + "".join(f"{v:10.1f}" for v in values)
            if len(backends) == 2:
                line += f"{values[0] - values[1]:14.1f}"
            print(line)
    print(f"{'all':10s} {'':12s}" + "".join(f"{totals[b]:10.1f}" for b in backends))
    runs = {}
    for b in backends:
        _, wall, cpu, analyses = tables[b]
        runs[b] = {"wall_s": wall, "cpu_s": cpu, "us_per_step": 1e6 * cpu / scenario.n_steps, "analyses": analyses}
        print(f"{b}: one run {wall:.2f} s wall, {cpu:.2f} s CPU ({runs[b]['us_per_step']:.0f} µs per step incl. "
              f"the master and the post-run analyses)" + "".join(f"; {m}" for m in analyses))
    return {"steps": scenario.n_steps, "rows": rows, "totals_us": totals, "runs": runs}


# --------------------------------------------------------------------------- verdicts

def verdicts(args, stop: float, backends, unavailable, report: dict) -> list[dict]:
    """Every figure against its target."""
    rows = []

    def add(figure, value, target, met, unit=""):
        rows.append({"figure": figure, "value": value, "unit": unit, "target": target,
                     "met": None if met is None else bool(met)})

    paper_size = args.runs == 100 and stop == 5000.0
    b = report.get("batches", {})
    for c in b.get("configurations", []):
        if c["workers"] == 2:
            limit = WALL_TARGETS[c["backend"]]
            add(f"{c['backend']}, 2 workers, {args.runs} runs × {stop:g} s", c["total_s"], f"<= {limit:g} s",
                c["total_s"] <= limit if paper_size else None, "s")
    for name in unavailable:
        add(f"{name}, 2 workers", "backend not available in this checkout", f"<= {WALL_TARGETS[name]:g} s", None)
    for backend, r in b.get("one_over_two", {}).items():
        add(f"1 worker / 2 workers, {backend}", r, f">= {ONE_OVER_TWO_WORKERS}",
            r >= ONE_OVER_TWO_WORKERS if paper_size else None)
    if "fmu_direct_identical" in b:
        add("run files + summary.csv byte-identical, fmu/direct × worker counts", b["fmu_direct_identical"],
            "identical", b["fmu_direct_identical"])
    if "record_identical_across_workers" in b:
        add("record backend files byte-identical across worker counts", b["record_identical_across_workers"],
            "identical", b["record_identical_across_workers"])
    if "record_vs_others" in b:
        c = b["record_vs_others"]
        for key, what in (("summary_rel", "summary.csv numbers"), ("runs_rel", "run files' numbers")):
            add(f"record vs fmu/direct, max relative difference of {what}", c[key], f"<= {args.record_rtol:g}",
                c[key] <= args.record_rtol)
    for backend, r in report.get("linearity", {}).items():
        add(f"linearity, {backend}: runs' cost in the workers, marginal per run-second, runs / duration",
            r["worker_ratio"], f"1 ± {LINEARITY_TOLERANCE:g}", abs(r["worker_ratio"] - 1) <= LINEARITY_TOLERANCE)
        add(f"linearity, {backend}: the same of the batch's wall time (summary included)", r["ratio"],
            "reported", None)
    for backend, r in report.get("memory", {}).items():
        peak = max(v for k, v in r.items() if k.endswith("_runs_mb") and v is not None)
        add(f"peak RSS per worker, {backend}", peak, f"<= {MEMORY_TARGET_MB:g} MB", peak <= MEMORY_TARGET_MB, "MB")
        if r["growth"] is not None:
            add(f"peak RSS per worker, {backend}: {args.runs} runs over {args.linearity_runs[1]} runs", r["growth"],
                f"<= +{100 * MEMORY_FLAT_TOLERANCE:g} %", r["growth"] <= MEMORY_FLAT_TOLERANCE)
    if "first-step" in report:
        v = report["first-step"]["median"]["first_step_s"]
        add("fresh worker (fmu): instantiation to first completed step", v, f"<= {FIRST_STEP_TARGET_S:g} s",
            v <= FIRST_STEP_TARGET_S, "s")
    if "no-numba" in report:
        n = report["no-numba"]
        for part in NO_NUMBA_PARTS:
            add(f"fmu without numba vs compiled, {part} columns, max relative difference", n["max_rel"][part],
                "reported", None)
        add("fmu without numba vs direct without numba (the same reference)", n["reference_equals_direct_reference"],
            "bit-identical", n["reference_equals_direct_reference"] and not n["reference_ran_compiled"])
    return rows


def print_verdicts(rows: list[dict]) -> None:
    print("\n== Figures against the targets of the performance issue")
    for r in rows:
        v = r["value"]
        shown = (f"{v:.3g}" if isinstance(v, float) else str(v)) + (f" {r['unit']}" if r["unit"] else "")
        met = {True: "met", False: "NOT MET", None: "n/a"}[r["met"]]
        print(f"  {r['figure']:72s} {shown:>16s}  target {r['target']:<12s} {met}")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=100, help="runs of the section-1 batches (default 100)")
    parser.add_argument("--stop", nargs="+", default=None, metavar="STOP",
                        help="stop time of the runs, e.g. 60 s (default: the scenario's, 5000 s)")
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--backends", nargs="+", default=["fmu", "direct", "record"],
                        choices=["fmu", "direct", "record"])
    parser.add_argument("--skip", default="", help=f"comma-separated sections to leave out: {','.join(SECTIONS)}")
    parser.add_argument("--linearity-runs", type=int, nargs=2, default=[4, 12], metavar=("FEW", "MANY"))
    parser.add_argument("--linearity-repeats", type=int, default=3)
    parser.add_argument("--first-step-repeats", type=int, default=3)
    parser.add_argument("--no-numba-stop", type=float, default=300.0, help="run length of section 5 [s]")
    parser.add_argument("--breakdown-steps", type=int, default=1000, help="steps of the breakdown run (0: skip)")
    parser.add_argument("--record-rtol", type=float, default=1e-10,
                        help="largest relative difference allowed between the record backend and the others")
    parser.add_argument("--scenario", type=Path, default=PAPER,
                        help="scenario of the section-1 batches (default scenarios/paper_east_1500.yaml; e.g. "
                             "scenarios/noise_navigation_grade.yaml for the cost with sensor noise)")
    parser.add_argument("--json", type=Path, help="write every figure and verdict to this JSON file")
    parser.add_argument("--keep", type=Path, help="keep the batch folders under this folder")
    args = parser.parse_args(argv)
    skip = {s.strip() for s in args.skip.split(",") if s.strip()}
    if skip - set(SECTIONS):
        parser.error(f"--skip: unknown section(s) {', '.join(sorted(skip - set(SECTIONS)))}")
    if args.breakdown_steps <= 0:
        skip.add("breakdown")

    from ginscal.fmus.build import bundle_hash, ensure_built

    ensure_built()
    stop_text = " ".join(args.stop) if args.stop else None
    if stop_text and not any(c.isalpha() for c in stop_text):
        stop_text += " s"
    scenario = scenario_at(stop_text or "5000 s", args.scenario)
    stop = scenario.stop
    backends, unavailable = [], []
    for b in args.backends:
        (backends if backend_offered(b) else unavailable).append(b)
    print(f"ginscal Monte Carlo benchmark, {time.strftime('%Y-%m-%d %H:%M:%S %Z')}, nproc {os.cpu_count()}, "
          f"load average {load_average()}; git {git_head()}, components {bundle_hash()[:8]}")
    print(machine())
    print(f"scenario {scenario.name}: {len(scenario.instances)} instances "
          f"({', '.join(scenario.instances)}), {scenario.n_steps} steps of {scenario.step:g} s")
    for b in unavailable:
        print(f"{b}: backend not available in this checkout")
    report = {"date": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "git": git_head(), "nproc": os.cpu_count(),
              "command": " ".join([Path(sys.argv[0]).name, *(argv if argv is not None else sys.argv[1:])]),
              "runs": args.runs, "stop_s": stop, "backends": backends, "unavailable_backends": unavailable}
    root = Path(tempfile.mkdtemp(prefix="ginscal-bench-")) if args.keep is None else args.keep
    root.mkdir(parents=True, exist_ok=True)
    try:
        if "batches" not in skip:
            report["batches"] = section_batches(args, scenario, backends, root)
        if "linearity" not in skip:
            report["linearity"] = section_linearity(args, stop, backends, root)
        if "memory" not in skip:
            report["memory"] = section_memory(args, stop, backends, root, report.get("batches", {}),
                                              report.get("linearity", {}))
        if "first-step" not in skip:
            report["first-step"] = section_first_step(args)
        if "no-numba" not in skip:
            report["no-numba"] = section_no_numba(args, root)
        if "breakdown" not in skip:
            report["breakdown"] = section_breakdown(args, backends)
    finally:
        if args.keep is None:
            shutil.rmtree(root, ignore_errors=True)
    report["verdicts"] = verdicts(args, stop, backends, unavailable, report)
    print_verdicts(report["verdicts"])
    if args.json:
        args.json.write_text(json.dumps(report, indent=1, default=str) + "\n")
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
