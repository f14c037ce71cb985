"""``summary.json`` of a run: what ran, how it ended, the draws and every final value."""
from __future__ import annotations

import math

from .fit import fit_rows
from .recording import Recording


def _number(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def summary(result: Recording) -> dict:
    """The content of ``summary.json``."""
    s = result.scenario
    final = result.values[-1] if len(result.time) else [math.nan] * len(result.columns)
    units = {f"{name}.{v.name}": v.unit for name, spec in s.instances.items()
             for v in spec.interface.of_causality("parameter")}
    failure = result.failure
    return {
        "scenario": s.name, "source": s.source, "backend": result.backend,
        "run_index": result.run_index, "steps": s.n_steps, "rows": int(len(result.time)),
        "start_s": s.start, "stop_s": s.stop, "step_s": s.step,
        "wall_time_s": result.wall_time, "status": result.status,
        "failure": None if failure is None else {
            "instance": failure.instance, "time_s": failure.time, "message": failure.message},
        "failed_instances": [{"instance": f.instance, "time_s": f.time, "message": f.message,
                              "outputs": "NaN from the row after time_s on (every row, for an analysis)"}
                             for f in result.failures],
        "fit": fit_rows(list(result.fits)),
        "drawn": {f"{i}.{p}": {"value": v, "unit": units[f"{i}.{p}"]}
                  for (i, p), v in result.drawn.items()},
        "final_time_s": float(result.time[-1]) if len(result.time) else None,
        "final": {c: {"value": _number(v), "unit": u}
                  for c, v, u in zip(result.columns, final, result.units)},
    }
