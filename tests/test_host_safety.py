"""An FMU never kills its host (issue 21, item 4; docs/hosts.md).

The host here is a Python process that loads an FMU's binary (the loader)
with ctypes, as fmpy does, and passes a logger that aborts the process on a
NULL category or message, as OMSimulator's does. It runs in a subprocess:

- in a fresh venv without numpy (a Python host whose interpreter cannot run
  the FMU's code): fmi2Instantiate must return NULL with one message naming
  numpy, and the process must exit normally;
- in this environment, where pythonfmu logs "FMI function not supported"
  for fmi2CancelStep with a NULL category: the loader's logger must pass the
  host a category instead, with the host's componentEnvironment and the
  instance name;
- in this environment with an FMU whose bundled package fails to import:
  NULL and one message naming the package.
"""
import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from fmpy import extract, read_model_description

pytestmark = pytest.mark.skipif(sys.platform != "linux", reason="the loader is built for linux64")

ENVIRONMENT = 0x5EED
"""The componentEnvironment the host passes; its logger must get it back."""

CTYPES_HOST = textwrap.dedent(f"""
    import ctypes, json, os, sys

    binary, guid, resources, mode = sys.argv[1:5]
    # The last parameter is the first variadic argument (x86-64 passes it like a named one):
    # read only when the format is "%s".
    LOGGER = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int, ctypes.c_void_p,
                              ctypes.c_void_p, ctypes.c_void_p)
    log = []

    def logger(env, name, status, category, message, arg):
        if category is None or message is None:  # what OMSimulator's logger aborts on
            sys.stderr.write("NULL category or message\\n")
            sys.stderr.flush()
            os.abort()
        fmt = ctypes.string_at(message)
        text = ctypes.string_at(arg) if fmt == b"%s" else fmt.replace(b"%%", b"%")
        log.append({{"env": env, "name": ctypes.string_at(name).decode() if name else None,
                    "status": status, "category": ctypes.string_at(category).decode(),
                    "message": text.decode()}})

    class Callbacks(ctypes.Structure):
        _fields_ = [("logger", LOGGER), ("allocateMemory", ctypes.c_void_p), ("freeMemory", ctypes.c_void_p),
                    ("stepFinished", ctypes.c_void_p), ("componentEnvironment", ctypes.c_void_p)]

    libc = ctypes.CDLL(None)
    callbacks = Callbacks(LOGGER(logger), ctypes.cast(libc.calloc, ctypes.c_void_p).value,
                          ctypes.cast(libc.free, ctypes.c_void_p).value, None, {ENVIRONMENT})
    lib = ctypes.CDLL(binary)
    lib.fmi2Instantiate.restype = ctypes.c_void_p
    lib.fmi2Instantiate.argtypes = [ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_char_p,
                                    ctypes.POINTER(Callbacks), ctypes.c_int, ctypes.c_int]
    lib.fmi2CancelStep.argtypes = lib.fmi2FreeInstance.argtypes = [ctypes.c_void_p]
    c = lib.fmi2Instantiate(b"host", 1, guid.encode(), resources.encode(), ctypes.byref(callbacks), 0, 1)
    result = {{"instantiated": c is not None, "numpy_loaded": "numpy" in sys.modules}}
    if c is not None and mode == "cancel":
        log.clear()
        result["cancel_status"] = lib.fmi2CancelStep(c)
        lib.fmi2FreeInstance(c)
    result["log"] = log
    print(json.dumps(result))
""")


@pytest.fixture(scope="module")
def true_model(built_fmus, tmp_path_factory):
    """(binary, GUID, resources URI) of the built TrueModel (with the loader), extracted."""
    fmu = built_fmus["TrueModel"]
    folder = extract(str(fmu), str(tmp_path_factory.mktemp("true_model")))
    md = read_model_description(str(fmu))
    folder = Path(folder)
    return (str(folder / "binaries" / "linux64" / "TrueModel.so"), md.guid, (folder / "resources").as_uri())


@pytest.fixture(scope="module")
def python_without_numpy(tmp_path_factory):
    """A fresh venv's python (same Python version, no numpy)."""
    venv = tmp_path_factory.mktemp("bare") / "venv"
    subprocess.run([sys._base_executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    python = venv / "bin" / "python"
    probe = subprocess.run([str(python), "-I", "-c", "import numpy"], capture_output=True, text=True,
                           env={"PATH": "/usr/bin:/bin"})
    assert probe.returncode != 0 and "No module named 'numpy'" in probe.stderr, probe.stderr
    return python


def run_host(python, fmu, mode, tmp_path):
    script = tmp_path / "ctypes_host.py"
    script.write_text(CTYPES_HOST)
    return subprocess.run([str(python), "-I", str(script), *fmu, mode], capture_output=True, text=True,
                          env={"PATH": "/usr/bin:/bin"}, timeout=120)


def test_a_python_host_without_numpy_gets_null_and_one_message(python_without_numpy, true_model, tmp_path):
    done = run_host(python_without_numpy, true_model, "instantiate", tmp_path)
    assert done.returncode == 0, done.stderr  # no abort, no segfault
    result = json.loads(done.stdout)
    assert not result["instantiated"] and not result["numpy_loaded"]
    assert len(result["log"]) == 1, result["log"]
    (entry,) = result["log"]
    assert entry["env"] == ENVIRONMENT and entry["name"] == "host"
    assert entry["status"] == 3 and entry["category"] == "logStatusError"
    message = entry["message"]
    assert message.startswith("ginscal FMU: numpy cannot be imported in this Python (")
    assert "ModuleNotFoundError: No module named 'numpy'" in message
    assert str(python_without_numpy) in message and f"Python {sys.version.split()[0]}" in message
    assert "install numpy" in message


def test_the_loader_gives_a_category_where_pythonfmu_passes_null(true_model, tmp_path):
    """pythonfmu 0.7.0 logs "FMI function not supported: fmi2CancelStep" with a NULL category."""
    done = run_host(sys.executable, true_model, "cancel", tmp_path)
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout)
    assert result["instantiated"] and result["cancel_status"] == 3  # fmi2Error
    assert result["log"] == [{"env": ENVIRONMENT, "name": "host", "status": 3, "category": "logStatusError",
                              "message": "FMI function not supported: fmi2CancelStep"}]


def test_the_plain_pythonfmu_binary_passes_that_null_category(true_model, tmp_path):
    """What the loader's logger protects the host from (the host above aborts on it)."""
    binary = true_model[0].replace("TrueModel.so", "TrueModel.pythonfmu.so")
    done = run_host(sys.executable, (binary, *true_model[1:]), "cancel", tmp_path)
    assert done.returncode != 0 and "NULL category or message" in done.stderr


def test_a_bundled_package_that_does_not_import_gets_null_and_one_message(built_fmus, tmp_path):
    """A Python host with numpy, an FMU whose bundled package fails: the loader's check says so."""
    fmu = built_fmus["TrueModel"]
    folder = Path(extract(str(fmu), str(tmp_path / "broken")))
    init = folder / "resources" / "ginscal_fmu" / "components" / "__init__.py"
    init.write_text('raise ImportError("broken on purpose")\n')
    binary = str(folder / "binaries" / "linux64" / "TrueModel.so")
    done = run_host(sys.executable, (binary, read_model_description(str(fmu)).guid, (folder / "resources").as_uri()),
                    "instantiate", tmp_path)
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout)
    assert not result["instantiated"] and len(result["log"]) == 1, result
    message = result["log"][0]["message"]
    assert message.startswith("ginscal FMU: its bundled package ginscal_fmu.components (in ")
    assert "ImportError: broken on purpose" in message and str(folder / "resources") in message
