"""Our FMUs and another pythonfmu FMU whose helper modules have common names, in one process.

The other FMU bundles a package named ``components`` and a module named
``slave`` (the names of our source folders and of our slave base); ours
bundle ``ginscal_fmu``, so nothing clashes (Python modules are shared per
process: docs/hosts.md). Runs in a child process so that a crash fails the test.
"""
import json
import subprocess
import sys
import textwrap

from pythonfmu.builder import FmuBuilder

OTHER_SLAVE = '''
from pythonfmu import Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Real
from components import gain
from slave import offset

_KEEP = __import__("slave").KEEP
_KEEP.append(globals())   # pythonfmu 0.7.0 releases the script's namespace at each instantiation (docs/hosts.md)


class Other(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.y = 0.0
        self.register_variable(Real("y", causality=Fmi2Causality.output, variability=Fmi2Variability.continuous,
                                    initial=Fmi2Initial.exact))

    def do_step(self, t, h):
        self.y = gain() * (t + h) + offset()
        return True
'''

CHILD = '''
import json, sys, shutil, tempfile
import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
from ginscal.components import MODELS

paths = json.loads(sys.argv[1])

def open_fmu(path, name):
    md = read_model_description(path)
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(path), modelIdentifier=md.coSimulation.modelIdentifier,
                    instanceName=name)
    fmu.instantiate(); fmu.setupExperiment(startTime=0.0); fmu.enterInitializationMode(); fmu.exitInitializationMode()
    return fmu, {v.name: v.valueReference for v in md.modelVariables}

others = [open_fmu(paths["Other"], f"other{i}") for i in range(2)]
ours = {n: [open_fmu(paths[n], f"{n}{i}") for i in range(2)] for n in ("GinsPlatform", "TrueModel")}
direct = {n: MODELS[n]() for n in ours}
for k in range(50):
    for fmu, _ in others + [x for v in ours.values() for x in v]:
        fmu.doStep(currentCommunicationPoint=float(k), communicationStepSize=1.0)
    for m in direct.values():
        m.do_step(float(k), 1.0)
result = {"other": [f.getReal([vr["y"]])[0] for f, vr in others]}
for n, instances in ours.items():
    names = list(direct[n].outputs())
    want = [direct[n].outputs()[x] for x in names]
    result[n] = [f.getReal([vr[x] for x in names]) == want for f, vr in instances]
print(json.dumps(result))
'''


def test_other_pythonfmu_with_common_module_names_coexists(built_fmus, tmp_path):
    src = tmp_path / "src"
    (src / "components").mkdir(parents=True)
    (src / "components" / "__init__.py").write_text("def gain():\n    return 2.0\n")
    (src / "slave.py").write_text("KEEP = []\n\ndef offset():\n    return 0.5\n")
    (src / "other_slave.py").write_text(textwrap.dedent(OTHER_SLAVE))
    sys.path.insert(0, str(src))
    try:
        other = FmuBuilder.build_FMU(src / "other_slave.py", dest=tmp_path,
                                     project_files=[src / "components", src / "slave.py"])
    finally:
        sys.path.remove(str(src))
        for name in ("components", "slave", "other_slave"):
            sys.modules.pop(name, None)
    paths = {"Other": str(other), **{n: str(p) for n, p in built_fmus.items()}}
    done = subprocess.run([sys.executable, "-c", CHILD, json.dumps(paths)], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    result = json.loads(done.stdout.strip().splitlines()[-1])
    assert result["other"] == [2.0 * 50 + 0.5] * 2          # its own helper modules, not ours
    assert result["GinsPlatform"] == [True, True]            # ours: bit-identical to the direct model
    assert result["TrueModel"] == [True, True]
