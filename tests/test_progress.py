"""The one progress line, as ``ginscal run`` (ProgressSink) and ``ginscal mc`` (BatchProgress) show it."""
import io

import numpy as np

from ginscal.orchestrator.cosim.progress import ProgressLine, ProgressSink, clock
from ginscal.orchestrator.cosim.sinks import RunInfo
from ginscal.orchestrator.montecarlo import BatchProgress


def run_info(n_steps: int) -> RunInfo:
    return RunInfo("probe", 0, 0.0, 1.0, n_steps, {}, {}, (), ())


def test_clock():
    assert [clock(s) for s in (3.04, 59.96, 61, 3723, float("nan"))] == ["3.0 s", "60.0 s", "1:01", "1:02:03", "?"]


def test_a_run_off_a_terminal_writes_a_line_at_each_quarter_and_warnings_on_their_own():
    out = io.StringIO()
    sink = ProgressSink(out, interactive=False)
    sink.start(run_info(80))
    for k in range(1, 9):
        sink.block(np.array([10.0 * k]), np.empty((1, 0)))
        if k == 3:
            sink.event(30.0, "warning", "something odd")
            sink.event(30.0, "info", "not shown")
    sink.finish("ok")
    lines = out.getvalue().splitlines()
    assert [line.split(":")[1].split("%")[0].strip() for line in lines if "%" in line] == \
        ["25.0", "50.0", "75.0", "100.0"]
    assert "warning at t = 30 s: something odd" in lines and "not shown" not in out.getvalue()


def test_on_a_terminal_the_line_is_redrawn_in_place_and_a_note_breaks_it():
    out = io.StringIO()
    line = ProgressLine(out, interactive=True)
    line.show(0.5, "half")
    line.show(0.6, "more")
    line.note("a note")
    line.show(1.0, "done")
    line.close()
    assert out.getvalue() == "\rhalf\rmore\na note\n\rdone\n"


def test_a_batch_off_a_terminal_writes_a_line_at_each_tenth():
    out = io.StringIO()
    progress = BatchProgress(3, 0, out, interactive=False)
    for ok in (True, False, True):
        progress.update(ok)
    progress.close()
    lines = out.getvalue().splitlines()
    assert [line.split(":")[0] for line in lines] == ["runs 1/3", "runs 2/3", "runs 3/3"]
    assert lines[-1].startswith("runs 3/3: 2 done, 1 failed")
