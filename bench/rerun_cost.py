"""Benchmark: what streaming a run to an .rrd file costs (not a test).

::

    .venv/bin/python bench/rerun_cost.py [--scenario scenarios/paper_east_1500.yaml] [--no-numpy]
                                         [--backends direct fmu] [--repeats 9]

Runs the scenario's run 0 through :class:`ginscal.orchestrator.cosim.master.Master`
— what ``ginscal run`` does, minus parsing and result files — alternately
without a sink and with a :class:`~ginscal.orchestrator.viz.sink.RerunSink`
saving to a file (``--rerun-save``), ``--repeats`` times each, in one process
after a warm-up run. Prints the median wall time of each, the ratio of each
run with the sink to the run without it just before (median and range over
the repeats, so that a drift of the machine's speed cancels) against the
target (the sink adds at most 15 % to the run's wall time), and where the
sink's cost goes: CPU time in its calls on the simulation thread, and CPU
time of Rerun's own threads (process CPU time beyond the simulation thread).

A third mode, ``numpy``, is the same sink with the copy into Arrow's memory
pool switched off (what plain ``rec.log``/``rec.send_columns`` on numpy data
do): it shows what that copy saves (see ``rerun_sink._PoolCopy``).
"""
from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
TARGET = 1.15
"""Wall time with the file sink / without, at most."""
PAUSE = 0.5
"""Seconds between two runs, so that Rerun's threads of one do not overlap the next."""


class TimedSink:
    """Passes the Sink calls on, adding up the calling thread's CPU time [s] spent in them."""

    def __init__(self, sink):
        self.sink, self.cpu = sink, 0.0

    def __getattr__(self, name):
        method = getattr(self.sink, name)

        def timed(*args):
            start = time.thread_time()
            try:
                return method(*args)
            finally:
                self.cpu += time.thread_time() - start
        return timed


def one_run(master, rrd: Path | None, pool_copy: bool = True) -> dict:
    """Wall and CPU times [s] of run 0, with a file sink when ``rrd`` is given."""
    from ginscal.orchestrator.viz import arrow as rerun_sink

    copy = rerun_sink._PoolCopy.as_arrow_array
    if not pool_copy:
        rerun_sink._PoolCopy.as_arrow_array = lambda self: self.column.as_arrow_array()
    try:
        return _timed_run(master, rrd)
    finally:
        rerun_sink._PoolCopy.as_arrow_array = copy


def _timed_run(master, rrd: Path | None) -> dict:
    from ginscal.orchestrator.viz.options import RerunOptions
    from ginscal.orchestrator.viz.sink import RerunSink

    sinks = [TimedSink(RerunSink(RerunOptions(save=rrd), announce=lambda m: None))] if rrd else []
    wall, cpu, main = time.perf_counter(), time.process_time(), time.thread_time()
    result = master.run(0, sinks)
    wall, cpu, main = time.perf_counter() - wall, time.process_time() - cpu, time.thread_time() - main
    assert result.ok, result.failure
    in_calls = sinks[0].cpu if sinks else 0.0
    return {"wall": wall, "cpu": cpu, "sink_calls": in_calls, "rerun_threads": cpu - main}


def measure(scenario, backend: str, repeats: int, folder: Path,
            modes=("off", "on", "numpy")) -> dict[str, list[dict]]:
    """Times of ``repeats`` interleaved runs of each mode, in run order."""
    from ginscal.orchestrator.cosim import Master

    rows: dict[str, list[dict]] = {m: [] for m in modes}
    with Master(scenario, backend) as master:
        one_run(master, folder / "warmup.rrd")
        for _ in range(repeats):
            for mode in rows:
                rrd = None if mode == "off" else folder / f"{mode}.rrd"
                time.sleep(PAUSE)  # let Rerun's threads of the previous run finish
                rows[mode].append(one_run(master, rrd, pool_copy=mode != "numpy"))
    rows["on"][-1]["file_mb"] = (folder / "on.rrd").stat().st_size / 1e6
    return rows


def paired_ratios(rows: dict[str, list[dict]], mode: str) -> list[float]:
    """Wall time of ``mode`` / that of the run without sink just before it, per repeat."""
    return [r["wall"] / o["wall"] for r, o in zip(rows[mode], rows["off"])]


def cpu_share(rows: dict[str, list[dict]]) -> float:
    """The sink's CPU time (its calls + Rerun's threads) / the run's CPU time without it (medians)."""
    return (median(rows["on"], "sink_calls") + median(rows["on"], "rerun_threads")) / median(rows["off"], "cpu")


def median(rows: list[dict], key: str) -> float:
    return statistics.median(r[key] for r in rows)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenario", type=Path, default=ROOT / "scenarios" / "paper_east_1500.yaml")
    ap.add_argument("--backends", nargs="+", default=["direct", "fmu"], choices=["direct", "fmu"])
    ap.add_argument("--repeats", type=int, default=9)
    ap.add_argument("--no-numpy", action="store_true", help="skip the mode without the pool copy")
    args = ap.parse_args(argv)
    from ginscal.orchestrator.scenario import load_scenario

    scenario = load_scenario(args.scenario)
    modes = ("off", "on") if args.no_numpy else ("off", "on", "numpy")
    load = " ".join(Path("/proc/loadavg").read_text().split()[:3])
    print(f"{args.scenario.name}: {scenario.n_steps} steps, {len(scenario.instances)} instances; "
          f"{args.repeats} interleaved repeats of {', '.join(modes)}; load average before: {load}")
    print("wall [s]: medians; on/off, numpy/off: median [min, max] of the per-repeat wall-time ratios; "
          "CPU [s] of the sink's calls and of Rerun's threads, file sink on, and their sum / CPU without sink")
    print(f"{'backend':8s} {'off':>6s} {'on':>6s} {'on/off':>22s} {'target':>7s} {'sink calls':>11s} "
          f"{'Rerun threads':>14s} {'sink CPU/off':>13s} {'file [MB]':>10s} {'numpy/off':>22s}")
    met = True
    for backend in args.backends:
        with tempfile.TemporaryDirectory() as tmp:
            rows = measure(scenario, backend, args.repeats, Path(tmp), modes)
        spread = {}
        for mode in modes[1:]:
            r = paired_ratios(rows, mode)
            spread[mode] = f"{statistics.median(r):.3f} [{min(r):.3f}, {max(r):.3f}]"
            if mode == "on":
                met &= statistics.median(r) <= TARGET
        print(f"{backend:8s} {median(rows['off'], 'wall'):6.2f} {median(rows['on'], 'wall'):6.2f} "
              f"{spread['on']:>22s} {'≤ %.2f' % TARGET:>7s} {median(rows['on'], 'sink_calls'):11.3f} "
              f"{median(rows['on'], 'rerun_threads'):14.3f} {cpu_share(rows):13.3f} "
              f"{rows['on'][-1]['file_mb']:10.1f} {spread.get('numpy', '-'):>22s}")
    print("target met (median on/off)" if met else "target NOT met (median on/off)")
    return 0 if met else 1


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    sys.exit(main())
