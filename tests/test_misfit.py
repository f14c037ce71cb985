"""A run whose record does not fit the scenario's model fails as data: `ginscal mc` and `ginscal run` (docs/design.md §4a).

The GINS is given ten times the velocity quantum the estimators assume
(0.15 → 1.5 ft/s on the GINS instance alone): every estimator's statistic is
then ≈ 100 × its expectation on the velocity channels, far outside its 99.9 %
interval (1 ± 0.2 at 400 s; orchestrator/results/fit.py), so each run is a
misfit. A batch estimator held to one Gauss–Newton step cannot reach the
solution of a 1500 ft/s test from θ = 0 and reports non-convergence in its
own words.
"""
import json
from pathlib import Path

import yaml

from ginscal.orchestrator import cli
from ginscal.orchestrator.montecarlo import run_batch
from ginscal.orchestrator.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "scenarios" / "paper_east_1500.yaml"
STOP = 400.0


def write_scenario(path: Path, **change) -> Path:
    data = yaml.safe_load(PAPER.read_text())
    data["name"] = path.stem
    data["time"]["stop"] = f"{STOP:g} s"
    for instance, parameters in change.items():
        data["instances"][instance].setdefault("parameters", {}).update(parameters)
    path.write_text(yaml.safe_dump(data, sort_keys=False, allow_unicode=True))
    return path


def test_a_monte_carlo_run_that_does_not_fit_is_a_failed_run_with_status_misfit(tmp_path):
    """Both runs go to their end, are judged not to fit, and are recorded as runs/*.failed.json with status
    misfit and the fit's one line; no run file and no summary of finished runs."""
    scenario = write_scenario(tmp_path / "misfit_mc.yaml", gins={"velocity_quantum": "1.5 ft/s"})
    out = tmp_path / "mc"
    result = run_batch(load_scenario(scenario), out, 2, workers=0, backend="batch", figures=False)
    assert result.finished == [] and sorted(result.failed) == [0, 1]
    for k in (0, 1):
        failure = json.loads((out / "runs" / f"run-{k:05d}.failed.json").read_text())
        assert failure["status"] == "misfit"
        assert failure["failed_at_s"] == STOP
        message = failure["message"]
        assert "\n" not in message and f"run {k} of " in message
        assert "does not fit the scenario's model" in message and "likely causes, in order" in message
        assert not (out / "runs" / f"run-{k:05d}.parquet").exists()


def test_a_batch_estimator_that_does_not_converge_fails_the_run_in_its_own_words(tmp_path, capsys):
    """The batch estimator alone, one Gauss–Newton step allowed: `ginscal run` exits 4 with one line saying it
    did not converge (not a misfit line), and writes its files with status misfit."""
    data = yaml.safe_load(PAPER.read_text())
    for case in ("case1", "case2", "case3"):
        del data["instances"][case]
    for connection in data["connections"]:
        connection["to"] = [t for t in connection["to"] if t == "batch"]
    data["connections"] = [c for c in data["connections"] if c["to"]]
    data["instances"]["batch"]["parameters"] = {"max_iterations": 1}
    data["random"]["normal"] = {"gins.*": "batch.prior_*"}
    data["time"]["stop"] = f"{STOP:g} s"
    scenario = tmp_path / "one_step.yaml"
    scenario.write_text(yaml.safe_dump(data, sort_keys=False, allow_unicode=True))
    out = tmp_path / "run"
    assert cli.main(["run", str(scenario), "--backend", "batch", "-o", str(out)]) == 4
    err = [line for line in capsys.readouterr().err.splitlines() if line.startswith("ginscal: error:")]
    assert len(err) == 1
    assert "the batch estimator batch did not converge in 1 iterations" in err[0]
    assert "does not fit" not in err[0] and "max_iterations" in err[0]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "misfit"
