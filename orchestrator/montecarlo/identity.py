"""What a Monte Carlo batch is: ``batch.json``, the scenario's identity and the model sources.

``batch.json`` records the scenario hash (:func:`scenario_hash`), the content
hash of the model code (:func:`model_sources`), the number of runs and the
record interval; ``--resume`` refuses a folder whose batch differs
(:func:`check_resumable`).
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path

from ..scenario import Scenario

BATCH_FILE = "batch.json"


class BatchError(ValueError):
    """A batch folder that cannot be used as asked; the message is one line."""


def _canonical(value):
    if isinstance(value, float):
        return repr(value)  # exact, and the same text on every platform
    if isinstance(value, dict):
        return {str(k): _canonical(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_canonical(v) for v in value]
    return value


def scenario_identity(scenario: Scenario) -> dict:
    """Everything of a scenario that determines its runs' numbers, as JSON-able data.

    Name, time grid, instances (model identifier, FMU file and GUID, the
    parameters the scenario sets), connections and the ``random`` section;
    not the description, the comments or the file's layout.
    """
    random = scenario.random
    return _canonical({
        "name": scenario.name, "start": scenario.start, "stop": scenario.stop, "step": scenario.step,
        "instances": {name: {"model": spec.model,
                             "fmu": None if spec.interface.fmu is None else str(spec.interface.fmu),
                             "guid": spec.interface.guid,
                             "parameters": dict(sorted(spec.parameters.items()))}
                      for name, spec in scenario.instances.items()},
        "connections": [str(c) for c in scenario.connections],
        "random": None if random is None else {
            "seed": random.seed, "normal": [[f"{i}.{p}", s] for (i, p), s in random.normal],
            "seeds": [f"{i}.{p}" for i, p in random.seeds],
            **_other_draws(random)},
    })


def _other_draws(random) -> dict:
    """Means, uniform and fixed draws, only when the scenario has them (earlier batches keep their hash)."""
    other = {"means": [[f"{i}.{p}", m] for (i, p), m in random.means],
             "uniform": [[f"{i}.{p}", low, high] for (i, p), low, high in random.uniform],
             "fixed": [[f"{i}.{p}", v] for (i, p), v in random.fixed]}
    return {key: value for key, value in other.items() if value}


def scenario_hash(scenario: Scenario) -> str:
    """SHA-256 of :func:`scenario_identity` (canonical JSON)."""
    text = json.dumps(scenario_identity(scenario), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def model_sources(scenario: Scenario) -> dict[str, str]:
    """``{"components": hash}``: content hash of the model code the built-in models run.

    :func:`ginscal.fmus.build.bundle_hash` (components, the generic slave,
    versions), the same for both backends; empty when the scenario has only
    FMU-file instances (their GUIDs are in :func:`scenario_identity`). Not the
    FMUs' ``source_hash``, which also covers the build environment (the
    Python executable's path) and so differs between ``python`` and ``python3``.
    """
    from ...fmus.build import bundle_hash

    return {"components": bundle_hash()} if any(s.interface.fmu is None for s in scenario.instances.values()) \
        else {}


def read_batch(out_dir: Path) -> dict | None:
    """``batch.json`` of ``out_dir``, or None when there is none."""
    path = Path(out_dir) / BATCH_FILE
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as error:
        raise BatchError(f"{path}: cannot read: {error}") from None


def check_resumable(batch: dict, out_dir: Path, identity_hash: str, sources: dict[str, str],
                    record_every: float, sets=None) -> None:
    """Refuse (BatchError) to resume ``out_dir`` with another scenario, model sources or record interval.

    ``sets``: the ``--set`` overrides of this command; when ``batch.json`` records the batch's own, a
    scenario that differs by them is refused naming them (add the missing ones, drop the extra ones).
    """
    import shlex

    where = Path(out_dir) / BATCH_FILE
    if batch.get("scenario_hash") != identity_hash:
        recorded = batch.get("sets")
        if sets is not None and recorded is not None and list(recorded) != list(sets):
            missing = [s for s in recorded if s not in sets]
            extra = [s for s in sets if s not in recorded]
            words = lambda overrides: " ".join(f"--set {shlex.quote(s)}" for s in overrides)  # noqa: E731
            said = ([f"this batch was run with {words(missing)}; add {'it' if len(missing) == 1 else 'them'} "
                     f"to resume"] if missing else []) + \
                   ([f"it was run without {words(extra)}; drop {'it' if len(extra) == 1 else 'them'} to resume"]
                    if extra else [])
            if not said:  # the same overrides in another order: a later one wins where two set one value
                said = [f"this batch was run with {words(recorded)} in this order; give them so to resume"]
            raise BatchError(f"{where}: {'; '.join(said)}, or use another -o OUTDIR")
        why = ("its --set overrides are not recorded" if recorded is None or sets is None
               else "with the same --set overrides: the scenario file changed since")
        raise BatchError(f"{where}: this batch was run with another scenario ({batch.get('scenario_source')}, "
                         f"hash {str(batch.get('scenario_hash'))[:12]}; {why}); cannot --resume it with this "
                         f"one (hash {identity_hash[:12]}): use another -o OUTDIR")
    changed = sorted(m for m in set(sources) | set(batch.get("model_sources", {}))
                     if sources.get(m) != batch.get("model_sources", {}).get(m))
    if changed:
        raise BatchError(f"{where}: the sources of {', '.join(changed)} changed since this batch started; "
                         f"its runs would mix two versions: use another -o OUTDIR")
    if float(batch.get("record_every_s", record_every)) != record_every:
        raise BatchError(f"{where}: this batch records every {batch['record_every_s']:g} s, not every "
                         f"{record_every:g} s: resume it with --record-every {batch['record_every_s']:g}")
