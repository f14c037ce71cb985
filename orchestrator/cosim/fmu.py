"""The FMU backend: an FMI 2.0 co-simulation FMU run with fmpy's ``FMU2Slave``.

:class:`FmuInstance`: every FMU file is extracted once per process
(:mod:`.fmu_files`); the per-step calls go through ctypes prototypes that take
raw addresses, so one ``fmi2SetReal``, ``fmi2DoStep`` and ``fmi2GetReal`` per
instance and step touch only preallocated memory. The FMU log (instantiated
with logging on) feeds warnings to the master and the failure message.

An FMU status above warning raises :class:`~.instance.InstanceFailure`. What an instance receives after a failure follows
FMI 2.0 (§2.1.3, the state machine of §4.2.4):

- fmi2Discard or fmi2Error: nothing but ``fmi2Reset`` (the next run) or
  ``fmi2FreeInstance`` (close); it is not terminated.
- fmi2Fatal (pythonfmu returns it for every Python exception, and calling
  such an instance again can segfault): nothing at all. It is abandoned —
  neither terminated nor freed, its callbacks kept alive for the life of
  the process — and ``reset()`` replaces it by a new instantiation. Other
  instances, of the same FMU included, go on being terminated and freed:
  the standard would forbid that too, but a pythonfmu FMU's instances are
  independent Python objects and a process-wide stop would lose every other
  run of a Monte Carlo worker.
- fmi2Instantiate failing, or the FMU's library failing to load: an
  :class:`InstanceFailure` (fatal), never a crash.
"""
from __future__ import annotations

import collections
import ctypes
from ctypes import CFUNCTYPE, c_double, c_int, c_size_t, c_uint, c_void_p

import numpy as np

from ..scenario.builtin_fmus import builtin_fmu
from .fmu_files import extracted
from .instance import Instance, InstanceFailure

STATUS_LABELS = ("ok", "warning", "discard", "error", "fatal", "pending")
"""fmi2Status values, by code."""

_LISTENERS: dict[int, "FmuInstance"] = {}
"""componentEnvironment id → instance whose FMU log it receives."""
_ABANDONED: list[tuple] = []
"""(slave, callbacks, logger) of every instance that returned fmi2Fatal: never called, never freed."""


def _log_message(environment, instance_name, status, category, message) -> None:
    listener = _LISTENERS.get(environment or 0)
    if listener is not None:
        listener.log_message(status, (category or b"").decode("utf-8", "replace"),
                             (message or b"").decode("utf-8", "replace"))


_PROTOTYPES = {
    "fmi2SetupExperiment": (c_int, c_void_p, c_int, c_double, c_double, c_int, c_double),
    "fmi2EnterInitializationMode": (c_int, c_void_p),
    "fmi2ExitInitializationMode": (c_int, c_void_p),
    "fmi2Terminate": (c_int, c_void_p),
    "fmi2Reset": (c_int, c_void_p),
    "fmi2SetReal": (c_int, c_void_p, c_void_p, c_size_t, c_void_p),
    "fmi2SetInteger": (c_int, c_void_p, c_void_p, c_size_t, c_void_p),
    "fmi2GetReal": (c_int, c_void_p, c_void_p, c_size_t, c_void_p),
    "fmi2DoStep": (c_int, c_void_p, c_double, c_double, c_int),
}
"""FMI 2.0 functions the master calls, with every pointer as a plain address."""


class FmuInstance(Instance):
    """An FMI 2.0 co-simulation FMU run with fmpy's ``FMU2Slave``."""

    LOG_LINES = 20
    """FMU log lines kept for the failure message."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        iface = self.interface
        fmu = iface if iface.fmu is not None else builtin_fmu(iface.identifier)
        self.fmu_interface = fmu
        self.unzip_dir = extracted(fmu.fmu)
        refs = fmu.value_references
        self._out_refs = (c_uint * len(self.outputs))(*(refs[n] for n in self.outputs))
        self._in_refs = (c_uint * len(self.inputs))(*(refs[n] for n in self.inputs))
        self._in_buffer = np.zeros(len(self.inputs))
        self._out_refs_at = ctypes.addressof(self._out_refs)
        self._in_refs_at = ctypes.addressof(self._in_refs)
        self._in_buffer_at = self._in_buffer.ctypes.data
        self._outputs_at = self.current.ctypes.data + 8 * self.first_column
        self.log = collections.deque(maxlen=self.LOG_LINES)
        self.state = "new"
        self._instantiate()

    def _instantiate(self) -> None:
        from fmpy import calloc, free
        from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                               fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)
        from fmpy.logging import addLoggerProxy

        fmu = self.fmu_interface
        try:  # loads the FMU's shared library
            self.slave = FMU2Slave(guid=fmu.guid, unzipDirectory=self.unzip_dir,
                                   modelIdentifier=fmu.identifier, instanceName=self.name)
        except Exception as error:
            self.state = "closed"
            raise InstanceFailure(self.name, f"cannot load {fmu.fmu.name}: "
                                  f"{' '.join(str(error).split())}", True) from None
        callbacks = fmi2CallbackFunctions()
        self._logger = fmi2CallbackLoggerTYPE(_log_message)
        callbacks.logger = self._logger
        callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        self._environment = id(self)
        callbacks.componentEnvironment = self._environment
        addLoggerProxy(ctypes.byref(callbacks))
        _LISTENERS[self._environment] = self
        self._callbacks = callbacks
        try:
            self.slave.instantiate(callbacks=callbacks, loggingOn=True)
        except Exception as error:
            self.state = "closed"  # no instance: nothing to call or free
            _LISTENERS.pop(self._environment, None)
            raise InstanceFailure(self.name, self._message("fmi2Instantiate failed", error), True) from None
        self._c = self.slave.component
        self._f = {name: CFUNCTYPE(*signature)((name, self.slave.dll))
                   for name, signature in _PROTOTYPES.items()}
        self._set_real = self._f["fmi2SetReal"]
        self._do_step = self._f["fmi2DoStep"]
        self._get_real = self._f["fmi2GetReal"]
        self.state = "instantiated"

    def log_message(self, status: int, category: str, message: str) -> None:
        """Receive one FMU log message (called by the FMU through the logger)."""
        text = " ".join(message.split())
        self.log.append((status, category, text))
        if status == 1:
            self.events.append((self.name, "warning", text))
        elif status >= 2:
            self.events.append((self.name, "error", text))

    def _message(self, what: str, error: Exception | None = None) -> str:
        logged = [text for status, _, text in self.log if status >= 2]
        detail = "; ".join(logged[-3:]) or (" ".join(str(error).split()) if error else "")
        return f"{what}: {detail}" if detail else what

    def _check(self, status: int, function: str) -> None:
        """Act on a non-zero fmi2Status: warning → event, worse → InstanceFailure."""
        if status == 1:
            self.events.append((self.name, "warning", f"{function} returned warning"))
            return
        label = STATUS_LABELS[status] if 0 <= status < len(STATUS_LABELS) else f"status {status}"
        if status >= 4 or status < 0:  # fatal, pending (never asked for) or garbage: never call it again
            self._abandon()
        else:
            self.state = "error"
        raise InstanceFailure(self.name, self._message(f"{function} returned {label}"),
                              fatal=self.state == "fatal")

    def _abandon(self) -> None:
        """Never call this instance again; keep what the FMU may still point to alive."""
        self.state = "fatal"
        _ABANDONED.append((self.slave, self._callbacks, self._logger))
        _LISTENERS.pop(self._environment, None)

    def _call(self, function: str, *args) -> None:
        status = self._f[function](self._c, *args)
        if status:
            self._check(status, function)

    def _set_values(self, function: str, names: list[str], values: np.ndarray) -> None:
        if names:
            refs = (c_uint * len(names))(*(self.fmu_interface.value_references[n] for n in names))
            self._call(function, ctypes.addressof(refs), len(names), values.ctypes.data)

    def initialize(self, parameters, start, stop):
        if self.state != "instantiated":
            self.reset()
        self.log.clear()
        self.state = "initializing"
        kinds = {v.name: v.type for v in self.fmu_interface.of_causality("parameter")}
        reals = [n for n in parameters if kinds[n] == "Real"]
        integers = [n for n in parameters if kinds[n] == "Integer"]
        self._call("fmi2SetupExperiment", 0, 0.0, start, 1, stop)
        self._set_values("fmi2SetReal", reals, np.array([parameters[n] for n in reals], dtype=np.float64))
        self._set_values("fmi2SetInteger", integers, np.array([parameters[n] for n in integers], dtype=np.intc))
        self._call("fmi2EnterInitializationMode")
        self._call("fmi2ExitInitializationMode")
        self.state = "running"

    def set_inputs(self):
        if self.inputs:
            self._in_buffer[:] = self.current[self.sources]  # cheaper than take(out=) for a few values
            status = self._set_real(self._c, self._in_refs_at, len(self.inputs), self._in_buffer_at)
            if status:
                self._check(status, "fmi2SetReal")

    def do_step(self, t, h):
        status = self._do_step(self._c, t, h, 1)
        if status:
            self._check(status, "fmi2DoStep")

    def get_outputs(self):
        status = self._get_real(self._c, self._out_refs_at, len(self.outputs), self._outputs_at)
        if status:
            self._check(status, "fmi2GetReal")

    def terminate(self):
        if self.state == "running":
            self.state = "terminated"
            self._call("fmi2Terminate")

    def reset(self):
        """Back to the instantiated state: fmi2Reset, or a new instance after a fatal error."""
        if self.state in ("fatal", "closed"):  # never call a fatal one again; it stays allocated
            self._instantiate()
            return
        if self.state != "instantiated":
            self._call("fmi2Reset")
            self.state = "instantiated"

    def close(self):
        _LISTENERS.pop(self._environment, None)
        if self.state in ("fatal", "closed"):
            return
        self.state = "closed"
        self.slave.freeInstance()
