"""bench/montecarlo.py, cheaply: its numba-less check on the paper's scenario and its JSON report."""
import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

BENCH = Path(__file__).resolve().parent.parent / "bench" / "montecarlo.py"


def bench_module():
    spec = importlib.util.spec_from_file_location("bench_montecarlo", BENCH)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_relative_difference_is_zero_for_equal_values_and_one_for_a_missing_number():
    d = bench_module().relative_difference(np.array([1.0, 0.0, np.nan, 2.0, -4.0, np.inf]),
                                           np.array([1.0 + 1e-12, 0.0, np.nan, np.nan, 4.0, np.inf]))
    np.testing.assert_allclose(d[0], 1e-12 / (1.0 + 1e-12), rtol=1e-3)
    assert d[1] == 0.0 and d[2] == 0.0 and d[3] == 1.0 and d[4] == 2.0 and d[5] == 0.0


def test_the_fmus_without_numba_give_the_compiled_results_and_the_report_says_so(built_fmus, tmp_path):
    """The paper's scenario, 10 s, fmu backend, with and without numba: the reference is the direct backend's."""
    out = tmp_path / "bench.json"
    done = subprocess.run([sys.executable, str(BENCH), "--backends", "fmu", "--no-numba-stop", "10",
                           "--skip", "batches,linearity,memory,first-step,breakdown", "--json", str(out)],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    report = json.loads(out.read_text())
    check = report["no-numba"]
    assert check["compiled_ran_compiled"] and not check["reference_ran_compiled"]
    assert not check["reference_used_numba"]
    verdicts = [v for v in report["verdicts"] if v["figure"].startswith("fmu without numba")]
    assert len(verdicts) == 3, verdicts
    same = [v for v in verdicts if v["target"] == "bit-identical"]
    assert len(same) == 1 and same[0]["met"], same  # the FMU's reference is the direct backend's, bit for bit
    assert "Figures against the targets" in done.stdout
