"""The result files of one run, written so that no reader ever sees a half-written set.

:func:`write_results` writes into ``OUTDIR``:

- ``signals.parquet`` (:mod:`.signals`): column ``time`` [s], then one column
  ``instance.variable`` per recorded output, each with its SI unit;
- ``scenario.resolved.yaml`` (:mod:`.resolved`): the scenario with every
  parameter in SI, the drawn values marked; running it repeats the run;
- ``summary.json`` (:mod:`.summary`): scenario, backend, run index, steps,
  wall time [s], status, drawn values and the final value of every output;
- ``estimates.csv`` and ``estimates.md`` (:mod:`.estimates`) when some
  instance estimates parameters of another.
"""
from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path

from .estimates import ESTIMATES_CSV, ESTIMATES_MD, estimates, write_estimates
from .recording import Recording
from .resolved import resolved_yaml
from .signals import write_signals
from .summary import summary

SIGNALS = "signals.parquet"
RESOLVED = "scenario.resolved.yaml"
SUMMARY = "summary.json"


def _write_files(result: Recording, folder: Path, truth=None) -> dict[str, Path]:
    """Write the run's files into ``folder``; returns name → path."""
    s = result.scenario
    write_signals(folder / SIGNALS, result.time, result.values, result.columns, result.units,
                  {"scenario": s.name, "backend": result.backend, "run_index": result.run_index,
                   "status": result.status})
    (folder / RESOLVED).write_text(resolved_yaml(result), encoding="utf-8")
    (folder / SUMMARY).write_text(json.dumps(summary(result), indent=2, ensure_ascii=False) + "\n",
                                  encoding="utf-8")
    paths = {SIGNALS: folder / SIGNALS, RESOLVED: folder / RESOLVED, SUMMARY: folder / SUMMARY}
    paths.update({p.name: p for p in write_estimates(folder, estimates(result, truth), result.failures)})
    return paths


def write_results(result: Recording, out_dir: str | Path, truth=None) -> dict[str, Path]:
    """Write the run's files into ``out_dir`` so that no reader ever sees a half-written set.

    The files are written into a hidden staging folder in ``out_dir``;
    ``summary.json`` is removed, result files of an earlier run that this one
    does not write are removed, the new files are moved in (``os.replace``:
    each appears whole), and ``summary.json`` comes last. ``truth``: the true values of the
    estimates table (:func:`~.estimates.estimates`). Returns name → path.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(prefix=".ginscal-partial-", dir=out_dir))
    try:
        staged = _write_files(result, stage, truth)
        (out_dir / SUMMARY).unlink(missing_ok=True)
        for name in (SIGNALS, RESOLVED, ESTIMATES_CSV, ESTIMATES_MD):
            if name not in staged:
                (out_dir / name).unlink(missing_ok=True)
        for name in sorted(staged, key=lambda n: n == SUMMARY):
            os.replace(staged[name], out_dir / name)
    finally:
        shutil.rmtree(stage, ignore_errors=True)
    result.out_dir = out_dir
    return {name: out_dir / name for name in staged}
