"""The faulty test FMUs: their sources and how the tests build them.

- ``Faulty.py``, a pythonfmu FMU (:func:`build`): fails by Python exception
  (fmi2Fatal) or by refusing a step (fmi2Discard) in a chosen call at a
  chosen time, outputs NaN, warns, and logs every call it receives.
- ``faulty_native.c``, a C FMU (:func:`build_native`): returns any fmi2Status
  from its step at a chosen time — fmi2Error, which no pythonfmu FMU can —
  and aborts the process if a host calls it against FMI 2.0 afterwards.

Each is built in a folder of its own (pythonfmu instantiates the slave while
building), never into ``tests/``, and reused while its source is unchanged.
"""
from __future__ import annotations

import hashlib
import shutil
import zipfile
import subprocess
import sys
from pathlib import Path

from .Faulty import MODES  # noqa: F401  (the failure modes, by value of the ``mode`` parameter)

SOURCE = Path(__file__).parent / "Faulty.py"
NATIVE_SOURCE = Path(__file__).parent / "faulty_native.c"
NATIVE_STATUS = {"ok": 0, "warning": 1, "discard": 2, "error": 3, "fatal": 4}
"""fmi2Status values of the native FMU's ``status`` parameter."""

NATIVE_MODEL_DESCRIPTION = """<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="FaultyNative" guid="{ginscal-faulty-native-1}"
    description="Returns a chosen fmi2Status from its step at a chosen time (ginscal tests)"
    generationTool="ginscal tests" variableNamingConvention="flat" numberOfEventIndicators="0">
  <CoSimulation modelIdentifier="FaultyNative" canHandleVariableCommunicationStepSize="true"
      canNotUseMemoryManagementFunctions="true"/>
  <UnitDefinitions>
    <Unit name="s"><BaseUnit s="1"/></Unit>
    <Unit name="m/s"><BaseUnit m="1" s="-1"/></Unit>
  </UnitDefinitions>
  <ModelVariables>
    <ScalarVariable name="status" valueReference="0" causality="parameter" variability="fixed" initial="exact"
        description="fmi2Status returned by fmi2DoStep from fail_at on"><Integer start="0" min="0" max="4"/></ScalarVariable>
    <ScalarVariable name="fail_at" valueReference="1" causality="parameter" variability="fixed" initial="exact"
        description="time from which it fails"><Real start="0" unit="s"/></ScalarVariable>
    <ScalarVariable name="u" valueReference="2" causality="input" variability="continuous"
        description="input"><Real start="0" unit="m/s"/></ScalarVariable>
    <ScalarVariable name="y" valueReference="3" causality="output" variability="continuous" initial="exact"
        description="the input"><Real start="0" unit="m/s"/></ScalarVariable>
    <ScalarVariable name="clock" valueReference="4" causality="output" variability="continuous" initial="exact"
        description="time of the outputs"><Real start="0" unit="s"/></ScalarVariable>
  </ModelVariables>
  <ModelStructure>
    <Outputs><Unknown index="4"/><Unknown index="5"/></Outputs>
  </ModelStructure>
</fmiModelDescription>
"""


def build(folder: Path) -> Path:
    """``folder/Faulty.fmu`` built from :data:`SOURCE` (reused while the source is unchanged)."""
    folder.mkdir(parents=True, exist_ok=True)
    fmu, stamp = folder / "Faulty.fmu", folder / "Faulty.sha256"
    digest = hashlib.sha256(SOURCE.read_bytes()).hexdigest()
    if fmu.is_file() and stamp.is_file() and stamp.read_text() == digest:
        return fmu
    shutil.copyfile(SOURCE, folder / "Faulty.py")
    subprocess.run([sys.executable, "-m", "pythonfmu", "build", "-f", "Faulty.py", "-d", "."],
                   cwd=folder, check=True, capture_output=True, timeout=120)
    stamp.write_text(digest)
    return fmu


def build_native(folder: Path) -> Path:
    """``folder/FaultyNative.fmu`` compiled from :data:`NATIVE_SOURCE` with gcc (reused while unchanged)."""
    import fmpy

    folder.mkdir(parents=True, exist_ok=True)
    fmu, stamp = folder / "FaultyNative.fmu", folder / "FaultyNative.sha256"
    digest = hashlib.sha256(NATIVE_SOURCE.read_bytes() + NATIVE_MODEL_DESCRIPTION.encode()).hexdigest()
    if fmu.is_file() and stamp.is_file() and stamp.read_text() == digest:
        return fmu
    library = folder / "FaultyNative.so"
    headers = Path(fmpy.__file__).parent / "c-code"
    subprocess.run(["gcc", "-shared", "-fPIC", "-O1", "-Wall", "-Werror", "-Wno-unused-parameter",
                    f"-I{headers}", str(NATIVE_SOURCE), "-o", str(library)],
                   check=True, capture_output=True, timeout=120)
    with zipfile.ZipFile(fmu, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("modelDescription.xml", NATIVE_MODEL_DESCRIPTION)
        z.write(library, "binaries/linux64/FaultyNative.so")
    stamp.write_text(digest)
    return fmu
