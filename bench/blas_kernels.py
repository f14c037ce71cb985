"""The FMUs in a C host under several BLAS kernels, against ``ginscal run`` (not a test).

::

    .venv/bin/python bench/blas_kernels.py [--stop 1000] [--kernels default,Sandybridge,Prescott]

Runs ``ginscal run`` on the paper's scenario (shortened to ``--stop`` s, run 0)
in this process, exports the SSP, and runs it in the ecos engine driven by
the small C host of tests/test_masters.py (no Python of its own: the FMUs'
loader starts it) once per OpenBLAS kernel, with a bare environment plus
``OPENBLAS_CORETYPE`` (``default``: unset, OpenBLAS picks from the CPU).
Prints, per kernel, how many of the recorded columns equal ``ginscal run``'s
bit for bit and the largest difference of the others, relative to the
column's largest value (docs/hosts.md, "What is bit-identical").
"""
from __future__ import annotations

import argparse
import importlib.util
import os
import stat
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))

import test_masters  # noqa: E402  (the test's own scenario set-up and C host)


class Folders:
    """The one method of pytest's ``tmp_path_factory`` that ``ginscal_case`` uses."""

    def __init__(self, root: Path):
        self.root = root

    def mktemp(self, name: str) -> Path:
        path = Path(tempfile.mkdtemp(prefix=name, dir=self.root))
        return path


def ecos_folder() -> Path:
    spec = importlib.util.find_spec("ecospy")
    if spec is None:
        raise SystemExit("ecospy is not installed (pip install 'ginscal[masters]')")
    folder = Path(spec.origin).parent / "binaries"
    for exe in ("ecos", "proxyfmu"):
        path = folder / exe
        path.chmod(path.stat().st_mode | stat.S_IXUSR | stat.S_IXGRP | stat.S_IXOTH)
    return folder


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--stop", type=int, default=1000, help="test duration [s]")
    parser.add_argument("--kernels", default="default,Sandybridge,Prescott",
                        help="OPENBLAS_CORETYPE values for the host, comma-separated ('default': unset)")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        case = test_masters.ginscal_case(Folders(root), ROOT / "scenarios" / "paper_east_1500.yaml", args.stop, 0)
        (root / "ecos_host.c").write_text(test_masters.ECOS_HOST)
        subprocess.run(["gcc", "-std=c11", "-Wall", "-Werror", str(root / "ecos_host.c"), "-o",
                        str(root / "ecos_host"), "-ldl"], check=True)
        ecos = ecos_folder()
        here = os.environ.get("OPENBLAS_CORETYPE", "unset")
        print(f"ginscal run in this process (OPENBLAS_CORETYPE {here}), {args.stop} s, "
              f"{len(case.signals.columns)} columns; the ecos engine in a C host:")
        for kernel in args.kernels.split(","):
            env = {"PATH": "/usr/bin:/bin"} if kernel == "default" else {"PATH": "/usr/bin:/bin",
                                                                         "OPENBLAS_CORETYPE": kernel}
            test_masters.BARE_ENV = env
            _, columns = test_masters.run_ecos_engine(ecos, root / "ecos_host", case)
            same, worst = 0, 0.0
            for name in case.signals.columns:
                mine, theirs = case.signals.column(name), columns[name]
                if np.array_equal(mine, theirs):
                    same += 1
                else:
                    worst = max(worst, float(np.max(np.abs(mine - theirs)) / np.max(np.abs(mine))))
            print(f"  OPENBLAS_CORETYPE={kernel:12s} {same:4d} of {len(case.signals.columns)} columns bit-identical"
                  + (f"; the others differ by at most {worst:.2g} relative" if same < len(case.signals.columns)
                     else ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
