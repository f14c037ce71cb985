"""A built FMU as a test drives it through fmpy: unpacked, instantiated, parameters set, initialized."""
from pathlib import Path

from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave


def initialized(path: Path, folder: Path, name: str, parameters: dict) -> tuple[FMU2Slave, dict[str, int]]:
    """(the FMU at ``path`` unpacked into ``folder`` as instance ``name``, after ``fmi2ExitInitializationMode``,
    each of ``parameters`` set first: Integer for an int, Real else; its variable name → value reference)."""
    md = read_model_description(str(path))
    ref = {v.name: v.valueReference for v in md.modelVariables}
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(path), str(folder)),
                    modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
    fmu.instantiate()
    fmu.setupExperiment(startTime=0.0)
    for key, value in parameters.items():
        (fmu.setInteger if isinstance(value, int) else fmu.setReal)([ref[key]], [value])
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    return fmu, ref
