"""The FMUs in hosts without a Python interpreter of their own (fmus/loader/).

A small C host (``fmus/loader/fmi2_host.c``, compiled here with gcc) dlopens
an FMU's binary, instantiates it with a logger callback, sets parameters,
steps and prints every output with 17 digits; the values are compared bit
for bit with the same component model run directly (the FMU layer adds no
arithmetic). The host runs with a bare environment: PATH only, no
LD_PRELOAD, PYTHONHOME or PYTHONPATH, unless a test adds them.
"""
import ctypes
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.validation import validate_fmu

import pythonfmu
from ginscal.components import MODELS
from ginscal.components.physics.sensors import SENSOR_ERROR_NAMES, TABLE1_SIGMA
from ginscal.components.units import FOOT
from ginscal.fmus import native
from ginscal.orchestrator.cli import main as cli_main

pytestmark = pytest.mark.skipif(sys.platform != "linux", reason="the loader is built for linux64")

N_STEPS = 30
H = 1.0
GINS_PARAMETERS = {**{n: (-1.0) ** i * getattr(TABLE1_SIGMA, n) for i, n in enumerate(SENSOR_ERROR_NAMES)},
                   "seed": 11, "v0_north": 40 * FOOT}
"""Every sensor error at its Table 1 σ (alternating signs), quantization on, both channels injected."""
from environment import BARE_ENV  # PATH and the numerics variables (tests/environment.py)


@pytest.fixture(scope="module")
def loader_fmus(built_fmus, tmp_path_factory):
    """Model identifier → (model description, extracted folder) of FMUs that carry the loader."""
    root = tmp_path_factory.mktemp("loader_fmus")
    out = {}
    for name in ("GinsPlatform", "TrueModel"):
        fmu = root / f"{name}.fmu"
        shutil.copyfile(built_fmus[name], fmu)
        if not native.has_loader(fmu):
            native.install_loader(fmu)
        out[name] = (read_model_description(str(fmu)), Path(extract(str(fmu), str(root / name))), fmu)
    return out


@pytest.fixture(scope="module")
def c_host(tmp_path_factory):
    """The compiled C host."""
    if shutil.which("gcc") is None:
        pytest.fail("gcc is required (Debian: apt-get install gcc)")
    exe = tmp_path_factory.mktemp("host") / "fmi2_host"
    subprocess.run(["gcc", "-std=c11", "-Wall", "-Werror", f"-I{native.fmi2_headers()}",
                    str(native.LOADER_DIR / "fmi2_host.c"), "-o", str(exe), "-ldl"], check=True)
    return exe


def host_run(c_host, unzipped, binary, parameters, env, extra=()):
    """Run the C host on ``binary`` of an extracted FMU → (exit status, rows (n, 1+outputs), stderr, outputs)."""
    md, folder = unzipped[0], unzipped[1]
    vrs = {v.name: v for v in md.modelVariables}
    outputs = [v for v in md.modelVariables if v.causality == "output"]
    args = [str(c_host), str(folder / "binaries" / "linux64" / binary), md.guid,
            (folder / "resources").as_uri(), str(N_STEPS), repr(H)]
    for name, value in parameters.items():
        args += ["-i" if vrs[name].type == "Integer" else "-r", f"{vrs[name].valueReference}={value!r}"]
    args += ["-o", ",".join(str(v.valueReference) for v in outputs), *extra]
    done = subprocess.run(args, capture_output=True, text=True, env=env, timeout=120)
    rows = np.array([[float(x) for x in line.split(",")] for line in done.stdout.splitlines()])
    return done.returncode, rows, done.stderr, [v.name for v in outputs]


def direct_rows(name, parameters, outputs):
    """The same run with the component model in this process: rows (n, 1+outputs)."""
    model = MODELS[name](parameters)
    rows = []
    for k in range(N_STEPS + 1):
        out = model.outputs()
        rows.append([k * H] + [out[o] for o in outputs])
        if k < N_STEPS:
            model.do_step(k * H, H)
    return np.array(rows)


def host_env_lines():
    """``ginscal host-env --format env`` as a dict (what a user pastes into the host's environment)."""
    import contextlib
    import io

    from ginscal.orchestrator.cli import main

    text = io.StringIO()
    with contextlib.redirect_stdout(text):
        assert main(["host-env", "--format", "env"]) == 0
    return dict(line.split("=", 1) for line in text.getvalue().splitlines())


def test_plain_pythonfmu_binary_does_not_load_without_python(c_host, loader_fmus):
    """The problem the loader solves (docs/hosts.md): a plain pythonfmu binary does not link libpython."""
    md, folder, _ = loader_fmus["TrueModel"]
    status, _, err, _ = host_run(c_host, loader_fmus["TrueModel"], f"{md.coSimulation.modelIdentifier}.pythonfmu.so",
                                 {}, BARE_ENV)
    assert status == 1 and "undefined symbol" in err


@pytest.mark.parametrize("name, parameters", [("GinsPlatform", GINS_PARAMETERS), ("TrueModel", {"v0_north": 40 * FOOT})])
def test_plain_binary_with_host_env(c_host, loader_fmus, name, parameters):
    """(a) The unmodified pythonfmu binary runs with exactly the lines `ginscal host-env` prints.

    The host calls the binary's ``finalizePythonInterpreter()`` before it
    exits (``-F``), as docs/hosts.md tells native hosts of plain binaries to:
    pythonfmu 0.7.0's own exit-time clean-up writes into freed memory.
    """
    env = {**BARE_ENV, **host_env_lines()}
    status, rows, err, outputs = host_run(c_host, loader_fmus[name], f"{name}.pythonfmu.so", parameters, env,
                                          extra=["-F"])
    assert status == 0, err
    np.testing.assert_array_equal(rows, direct_rows(name, parameters, outputs))


@pytest.mark.parametrize("name, parameters", [("GinsPlatform", GINS_PARAMETERS), ("TrueModel", {"v0_north": 40 * FOOT})])
def test_loader_runs_without_ld_preload(c_host, loader_fmus, name, parameters):
    """(b) The FMU's own binary (the loader) finds and starts Python by itself, and exits cleanly."""
    status, rows, err, outputs = host_run(c_host, loader_fmus[name], f"{name}.so", parameters, BARE_ENV)
    assert status == 0, err
    np.testing.assert_array_equal(rows, direct_rows(name, parameters, outputs))


def test_wrong_libpython_fails_cleanly(c_host, loader_fmus):
    """(c) A wrong libpython: fmi2Instantiate returns NULL, the log names what is missing, normal exit."""
    missing = "/nonexistent/lib/libpython3.11.so.1.0"
    status, _, err, _ = host_run(c_host, loader_fmus["TrueModel"], "TrueModel.so", {},
                                 {**BARE_ENV, "GINSCAL_LIBPYTHON": missing})
    assert status == 2, err  # the host's "fmi2Instantiate returned NULL", not a signal
    log = [line for line in err.splitlines() if line.startswith("LOG ")]
    assert len(log) == 1 and "cannot load libpython" in log[0] and missing in log[0]
    assert "fmi2Instantiate returned NULL" in err


def test_python_without_numpy_fails_cleanly(c_host, loader_fmus, tmp_path):
    """(c) A Python that has no numpy: NULL, and the log says numpy cannot be imported."""
    subprocess.run([sys._base_executable, "-m", "venv", "--without-pip", str(tmp_path / "bare")], check=True)
    python = tmp_path / "bare" / "bin" / "python"
    status, _, err, _ = host_run(c_host, loader_fmus["GinsPlatform"], "GinsPlatform.so", GINS_PARAMETERS,
                                 {**BARE_ENV, "GINSCAL_PYTHON": str(python)})
    assert status == 2, err
    assert re.search(r"LOG .*cannot import numpy \(ModuleNotFoundError: No module named 'numpy'\)", err)
    assert str(python) in err


def test_missing_python_executable_fails_cleanly(c_host, loader_fmus, tmp_path):
    status, _, err, _ = host_run(c_host, loader_fmus["TrueModel"], "TrueModel.so", {},
                                 {**BARE_ENV, "GINSCAL_PYTHON": str(tmp_path / "no" / "python")})
    assert status == 2 and "GINSCAL_PYTHON" in err and "is not a file" in err


def test_host_env_prints_this_installation():
    lines = host_env_lines()
    assert set(lines) == {"LD_PRELOAD", "PYTHONHOME", "PYTHONPATH"}
    assert Path(lines["LD_PRELOAD"]).is_file() and lines["LD_PRELOAD"] == str(native.find_libpython())
    assert lines["PYTHONHOME"].split(":")[0] == sys.base_prefix
    numpy_site = str(Path(np.__file__).parent.parent)
    assert numpy_site in lines["PYTHONPATH"].split(":")


def test_host_env_says_the_loader_makes_it_unnecessary(capsys):
    assert cli_main(["host-env"]) == 0
    text = capsys.readouterr().out
    assert "loader" in text and "export LD_PRELOAD=" in text and "GINSCAL_PYTHON" in text


def fmi2_function_names():
    """Every FMI 2.0 function, from the standard's header as fmpy ships it."""
    header = (native.fmi2_headers() / "fmi2Functions.h").read_text()
    return re.findall(r"#define (fmi2\w+)\s+fmi2FullName\(", header)


def test_loader_exports_every_fmi2_function(loader_fmus):
    names = fmi2_function_names()
    assert len(names) == 44
    lib = ctypes.CDLL(str(loader_fmus["TrueModel"][1] / "binaries" / "linux64" / "TrueModel.so"))
    for name in names:
        assert hasattr(lib, name), name
    lib.fmi2GetVersion.restype = ctypes.c_char_p
    assert lib.fmi2GetVersion() == b"2.0"
    lib.fmi2DoStep.argtypes = [ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_int]
    assert lib.fmi2DoStep(None, 0.0, 1.0, 1) == 3  # fmi2Error on a NULL instance, no crash


def test_loader_keeps_the_original_binary(loader_fmus, tmp_path):
    fmu = tmp_path / "again.fmu"
    shutil.copyfile(loader_fmus["TrueModel"][2], fmu)
    native.install_loader(fmu)  # a second installation keeps the original, not the loader
    original = Path(pythonfmu.__file__).parent / "resources" / "binaries" / "linux64" / "libpythonfmu-export.so"
    with zipfile.ZipFile(fmu) as z:
        assert z.read("binaries/linux64/TrueModel.pythonfmu.so") == original.read_bytes()
        assert z.read("binaries/linux64/TrueModel.so") != original.read_bytes()
        assert sorted(n for n in z.namelist() if n.startswith("binaries/linux64/")) == [
            "binaries/linux64/TrueModel.pythonfmu.so", "binaries/linux64/TrueModel.so"]


def test_fmpy_validates_an_fmu_with_the_loader(loader_fmus):
    for name, (_, _, fmu) in loader_fmus.items():
        assert validate_fmu(str(fmu)) == [], name


def test_fmpy_runs_an_fmu_with_the_loader(loader_fmus):
    """In a Python host the loader starts nothing and only forwards."""
    md, _, fmu = loader_fmus["GinsPlatform"]
    result = simulate_fmu(str(fmu), stop_time=N_STEPS * H, step_size=H, output_interval=H,
                          start_values=GINS_PARAMETERS)
    outputs = [v.name for v in md.modelVariables if v.causality == "output"]
    fmpy_rows = np.column_stack([result["time"]] + [result[o] for o in outputs])
    np.testing.assert_array_equal(fmpy_rows, direct_rows("GinsPlatform", GINS_PARAMETERS, outputs))


def test_install_refuses_an_fmu_not_built_by_pythonfmu(loader_fmus, tmp_path):
    other = tmp_path / "Other.fmu"
    with zipfile.ZipFile(loader_fmus["TrueModel"][2]) as src, zipfile.ZipFile(other, "w") as dst:
        for name in src.namelist():
            if name != "resources/slavemodule.txt":
                dst.writestr(name, src.read(name))
    with pytest.raises(native.NativeLoaderError, match="not a Linux pythonfmu FMU"):
        native.install_loader(other)


def test_missing_standard_library_fails_cleanly(c_host, loader_fmus, tmp_path):
    """A venv whose home has no standard library: caught before Python would abort."""
    venv = tmp_path / "venv"
    (venv / "bin").mkdir(parents=True)
    (venv / "bin" / "python").write_text("")
    (venv / "pyvenv.cfg").write_text(f"home = {tmp_path / 'nowhere' / 'bin'}\n")
    status, _, err, _ = host_run(c_host, loader_fmus["TrueModel"], "TrueModel.so", {},
                                 {**BARE_ENV, "GINSCAL_PYTHON": str(venv / "bin" / "python")})
    assert status == 2, err
    assert "standard library not found" in err and str(tmp_path / "nowhere" / "lib") in err
