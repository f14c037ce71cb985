"""A small FMI 2.0 co-simulation FMU that fails on purpose (tests/test_failures.py).

Parameters choose how and when it fails: ``mode`` (see :data:`MODES`) from
the communication point ``fail_at`` [s] on. It outputs its clock and its
input times ``gain``. Every FMI call that reaches its Python code is appended,
one line ``<call> <time>``, to ``calls-<instance name>.log`` in the FMU's
``resources/`` folder, so a test can prove which calls an instance received
(e.g. none after it returned fmi2Fatal). ``latitude0`` and ``mode`` declare
``min``/``max`` in the model description: a scenario value outside them is
refused before the FMU is ever called.

pythonfmu 0.7.0 turns every Python exception into fmi2Fatal (its text goes
to the log); ``do_step`` returning False gives fmi2Discard. No Python code of a
pythonfmu 0.7.0 FMU can make it return fmi2Error.
"""
import math
import os
import sys
import types
from xml.etree.ElementTree import SubElement

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real
from pythonfmu.enums import Fmi2Status

# pythonfmu 0.7.0 releases this namespace once per instantiation (docs/hosts.md): keep one
# reference per execution in a module that outlives the script's re-executions.
_refs = sys.modules.setdefault("_ginscal_faulty_refs", types.ModuleType("_ginscal_faulty_refs"))
_refs.__dict__.setdefault("namespaces", []).append(globals())

MODES = ("none", "step_discard", "step_raise", "init_raise", "get_raise", "set_raise", "nan_output",
         "terminate_raise", "warning")
"""``mode`` value → what happens from ``fail_at`` on (index in this tuple)."""

UNITS = {"s": {"s": "1"}, "m/s": {"m": "1", "s": "-1"}, "rad": {"rad": "1"}}
RANGES = {"mode": (0, len(MODES) - 1), "latitude0": (-math.pi / 2, math.pi / 2)}


class Faulty(Fmi2Slave):
    """Clock and gain × input; fails as its parameters say."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.description = "Fails on purpose at a chosen time in a chosen way (ginscal tests)"
        self.mode = 0
        self.fail_at = 0.0
        self.gain = 1.0
        self.latitude0 = 0.0
        self.u = 0.0
        self.clock = 0.0
        self.y = 0.0
        self._t = 0.0
        self._running = False
        self._units = {"fail_at": "s", "latitude0": "rad", "u": "m/s", "clock": "s", "y": "m/s"}
        self.register_variable(Integer("mode", causality=Fmi2Causality.parameter,
                                       variability=Fmi2Variability.fixed, description="failure mode"))
        for name, text in (("fail_at", "time from which it fails"), ("gain", "y = gain * u"),
                           ("latitude0", "a parameter with a declared range")):
            self.register_variable(Real(name, causality=Fmi2Causality.parameter,
                                        variability=Fmi2Variability.fixed, description=text))
        self.register_variable(Real("u", causality=Fmi2Causality.input, description="input"))
        for name in ("clock", "y"):
            self.register_variable(Real(name, causality=Fmi2Causality.output, initial="exact", start=0.0,
                                        description=name))
        self._record("instantiate")

    # --- what the test reads -------------------------------------------------

    def _record(self, call):
        if self.resources:
            with open(os.path.join(self.resources, f"calls-{self.instance_name}.log"), "a") as f:
                f.write(f"{call} {self._t!r}\n")

    def _failing(self, mode):
        return MODES[self.mode] == mode and self._t >= self.fail_at

    def _fail(self, where):
        raise RuntimeError(f"Faulty told to fail in {where} at t = {self._t!r} s")

    # --- FMI ------------------------------------------------------------------

    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        self._t = start_time
        self._record("setup_experiment")

    def enter_initialization_mode(self):
        self._record("enter_initialization_mode")

    def exit_initialization_mode(self):
        self._record("exit_initialization_mode")
        if self._failing("init_raise"):
            self._fail("exit_initialization_mode")
        self.clock = self._t
        self._running = True

    def set_real(self, vrs, values):
        self._record("set_real")
        if self._running and self._failing("set_raise"):
            self._fail("set_real")
        super().set_real(vrs, values)

    def set_integer(self, vrs, values):
        self._record("set_integer")
        super().set_integer(vrs, values)

    def get_real(self, vrs):
        self._record("get_real")
        if self._running and self._failing("get_raise"):
            self._fail("get_real")
        return super().get_real(vrs)

    def do_step(self, current_time, step_size):
        self._t = current_time
        self._record("do_step")
        if self._failing("step_raise"):
            self._fail("do_step")
        if self._failing("step_discard"):
            self.log(f"Faulty refuses the step from t = {current_time!r} s (do_step returns False)", Fmi2Status.error)
            return False
        if self._failing("warning"):
            self.log(f"Faulty warns at t = {current_time!r} s", Fmi2Status.warning)
        self._t = current_time + step_size
        self.clock = self._t
        self.y = math.nan if self._failing("nan_output") else self.gain * self.u
        return True

    def terminate(self):
        self._record("terminate")
        if self._failing("terminate_raise"):
            self._fail("terminate")

    # --- model description: units and declared ranges --------------------------

    def to_xml(self, model_options=None):
        root = super().to_xml(model_options or {})
        for sv in root.iter("ScalarVariable"):
            name = sv.get("name")
            element = sv.find("Real") if sv.find("Real") is not None else sv.find("Integer")
            if name in self._units:
                element.set("unit", self._units[name])
            if name in RANGES:
                element.set("min", repr(RANGES[name][0]))
                element.set("max", repr(RANGES[name][1]))
        definitions = root.makeelement("UnitDefinitions", {})
        for unit, exponents in UNITS.items():
            SubElement(SubElement(definitions, "Unit", name=unit), "BaseUnit", exponents)
        root.insert(list(root).index(root.find("CoSimulation")) + 1, definitions)
        return root
