"""Generic pythonfmu slave around a component :class:`Model` (docs/design.md §5).

Each FMU's script is a short declaration (``fmus/slaves/``)::

    from ginscal_fmu.components import GinsPlatformModel
    from ginscal_fmu.slave import ModelSlave, keep_alive

    class GinsPlatform(ModelSlave):      # class name = model identifier
        model_class = GinsPlatformModel

    keep_alive(globals())

Inside an FMU this module is ``ginscal_fmu.slave``, next to a copy of
``components/`` as ``ginscal_fmu.components`` (bundled by
:mod:`ginscal.fmus.build`); it needs only numpy, scipy and the copy of
pythonfmu the builder bundles, never the installed ``ginscal``.

Life cycle (FMI 2.0 co-simulation, Jacobi coupling): at instantiation every
variable holds its start value and the outputs hold the t = 0 values of the
default parameters; ``exitInitializationMode`` builds the model from the
parameters set by the host, so the outputs are the t = 0 values; each
``doStep(t, h)`` hands the inputs (values at t) to the model and leaves the
outputs at their t + h values.
"""
from __future__ import annotations

import copy
import ctypes
import functools
import importlib
import json
import sys
from pathlib import Path
from typing import Any, Callable, ClassVar
from xml.etree.ElementTree import Element, SubElement

import numpy as np

from pythonfmu import DefaultExperiment, Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Integer, Real
from pythonfmu.enums import Fmi2Status

from . import __version__

AUTHOR = "ginscal"
DEFAULT_EXPERIMENT = DefaultExperiment(start_time=0.0, stop_time=5000.0, step_size=1.0)
"""The paper's test: 5000 s at the 1 s communication step (docs/design.md §1, §5)."""
BUILD_INFO = "ginscal_build.json"
"""Name of the build record in an FMU's ``resources/`` (written by the build)."""

_KEPT_NAMESPACES: list[dict] = []
_FALLBACK_LOGGED: set[tuple[str, str]] = set()
"""(model identifier, instance name) of the instances that logged the fallback notice in this process."""


def keep_alive(namespace: dict) -> None:
    """Keep one more reference to a slave script's ``globals()`` for the process's life.

    pythonfmu 0.7.0 executes the slave script again at every
    ``fmi2Instantiate`` and then releases the module's namespace dictionary,
    which it only borrowed (docs/hosts.md). Calling this once at the script's top level adds exactly
    one reference per execution, balancing each release; without it the
    second or a later instantiation in a process fails or crashes.
    """
    _KEPT_NAMESPACES.append(namespace)


def scalar_variable(v, getter=None, setter=None) -> Real | Integer:
    """The pythonfmu declaration of a component :class:`Variable` ``v``.

    Parameters are ``fixed`` (the model is built from them when
    initialization ends) and ``exact``; inputs and outputs vary
    continuously (Integer ones discretely); outputs are ``initial="exact"``
    (pythonfmu 0.7.0 writes no InitialUnknowns).
    """
    kind = Real if v.type == "Real" else Integer
    varying = Fmi2Variability.continuous if kind is Real else Fmi2Variability.discrete
    if v.causality == "parameter":
        causality, variability, initial = Fmi2Causality.parameter, Fmi2Variability.fixed, Fmi2Initial.exact
    elif v.causality == "input":
        causality, variability, initial = Fmi2Causality.input, varying, None
    elif v.causality == "output":
        causality, variability, initial = Fmi2Causality.output, varying, Fmi2Initial.exact
    else:
        raise ValueError(f"variable {v.name!r}: unknown causality {v.causality!r}")
    return kind(v.name, causality=causality, variability=variability, initial=initial,
                description=v.description, getter=getter, setter=setter)


def xml_double(value: float) -> str:
    """``value`` as the shortest decimal that reads back as the same double."""
    return repr(float(value))


def unit_definitions(units, names) -> Element:
    """The FMI 2.0 ``<UnitDefinitions>`` element for the SI units ``names``.

    Each unit gets its base-unit exponents and every display unit of
    ``units.DISPLAY_UNITS`` that converts to it. FMI 2.0 defines
    value_display = factor * value_unit + offset, while the table gives
    value_SI = factor_table * value_display, so factor = 1 / factor_table.

    Parameters
    ----------
    units : the ``units`` module of the bundled components.
    names : iterable of SI unit names (keys of ``units.SI_UNITS``).
    """
    root = Element("UnitDefinitions")
    for name in names:
        unit = SubElement(root, "Unit", name=name)
        exponents = units.base_unit_exponents(name)
        if exponents is not None:  # none for a non-integer power (rad/√s): FMI 2.0 exponents are xs:int
            SubElement(unit, "BaseUnit", exponents)
        for display in units.display_units_of(name):
            factor = 1.0 / units.DISPLAY_UNITS[display].factor
            SubElement(unit, "DisplayUnit", name=display, factor=xml_double(factor), offset="0")
    return root


def contiguous(refs: tuple[int, ...]) -> slice | None:
    """``slice(refs[0], refs[-1] + 1)`` if ``refs`` are consecutive and ascending, else None."""
    if refs and list(refs) == list(range(refs[0], refs[0] + len(refs))):
        return slice(refs[0], refs[0] + len(refs))
    return None


class ModelSlave(Fmi2Slave):
    """An FMI 2.0 co-simulation slave running one instance of ``model_class``.

    Subclasses set only :attr:`model_class`; the subclass name is the model
    identifier and must equal ``model_class.name``. Every
    ``model_class.variables`` entry becomes an FMU variable (value
    references in declaration order).

    Parameters live in two lists indexed by value reference (``None`` where
    the variable is of the other type or not a parameter), the Real inputs
    and outputs in two float64 arrays of the slave's lifetime, in declaration
    order: ``fmi2GetReal``/``fmi2SetReal`` and the Integer pair read and write
    them directly (:meth:`get_real`, :meth:`set_real`, ...) instead of
    pythonfmu's per-variable getter and setter calls, and a step moves the
    inputs and outputs between them and the model as arrays
    (:meth:`Model.set_input_array`, :meth:`Model.output_array`): no dictionary
    per step. Inside an FMU the slave hands the two arrays to ginscal's
    loader (:meth:`_attach_to_loader`), which then serves the host's
    ``fmi2GetReal`` of outputs and ``fmi2SetReal`` of inputs from them
    without calling Python (docs/hosts.md).
    """

    model_class: ClassVar[type]
    """The :class:`~ginscal.components.variables.Model` subclass this FMU runs."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        m = self.model_class
        if type(self).__name__ != m.name:
            raise TypeError(f"slave class {type(self).__name__} must be named after its model {m.name!r}")
        self.description = m.description
        self.author = AUTHOR
        self.version = __version__
        self.default_experiment = DEFAULT_EXPERIMENT
        if any(v.type != "Real" for v in (*m.of_causality("input"), *m.of_causality("output"))):
            raise TypeError(f"{m.name}: inputs and outputs must be Real")
        refs = {v.name: vr for vr, v in enumerate(m.variables)}
        self._parameter_refs = tuple((v.name, refs[v.name], v.type) for v in m.of_causality("parameter"))
        self._input_refs = tuple(refs[n] for n in m.input_names())
        self._output_refs = tuple(refs[n] for n in m.output_names())
        start = {v.name: v.start for v in m.variables}
        self._inputs = np.array([float(start[n]) for n in m.input_names()])
        self._outputs = np.array([float(start[n]) for n in m.output_names()])
        self._reals: list = [None] * len(m.variables)     # Real parameters
        self._integers: list = [None] * len(m.variables)  # Integer parameters
        getters, setters = {"Real": [None] * len(m.variables)}, {"Real": [None] * len(m.variables)}
        getters["Integer"], setters["Integer"] = list(getters["Real"]), list(setters["Real"])
        for values, block_refs in ((self._inputs, self._input_refs), (self._outputs, self._output_refs)):
            for i, vr in enumerate(block_refs):
                getters["Real"][vr] = functools.partial(values.item, i)
                setters["Real"][vr] = functools.partial(values.__setitem__, i)
        for name, vr, kind in self._parameter_refs:
            store = self._reals if kind == "Real" else self._integers
            store[vr] = float(start[name]) if kind == "Real" else int(start[name])
            getters[kind][vr] = functools.partial(store.__getitem__, vr)
            setters[kind][vr] = functools.partial(store.__setitem__, vr)
        self._getters, self._setters = getters, setters
        """Type → per value reference, the variable's getter / setter (``None``: not of that type)."""
        for vr, v in enumerate(m.variables):
            self.register_variable(scalar_variable(v, getter=getters[v.type][vr], setter=setters[v.type][vr]))
        self._real_refs = frozenset(vr for vr, v in enumerate(m.variables) if v.type == "Real")
        self._integer_refs = frozenset(vr for vr, v in enumerate(m.variables) if v.type == "Integer")
        self._input_slice, self._output_slice = contiguous(self._input_refs), contiguous(self._output_refs)
        self._input_list, self._output_list = list(self._input_refs), list(self._output_refs)
        self._unset_required = {refs[v.name] for v in m.of_causality("input") if v.required}
        """Required inputs (value references) not set since instantiation; warned of at the first step."""
        self._log_fallback()
        self._guarded("instantiation", self._check_bundle)
        self._guarded("instantiation", self._build)
        self.fast_io = self._attach_to_loader()
        """Whether ginscal's loader serves the host's output reads and input writes from the arrays."""

    _FAST_IO_ARRAYS = frozenset({"_inputs", "_outputs"})
    """The arrays whose addresses the loader keeps (:meth:`_attach_to_loader`): bound once, never rebound."""

    def __setattr__(self, name: str, value) -> None:
        """Refuse to rebind :data:`_FAST_IO_ARRAYS`: the loader reads and writes them through the addresses it
        was given at instantiation, so a new array would leave it serving the old one. Write into them instead
        (``self._inputs[:] = values``)."""
        if name in self._FAST_IO_ARRAYS and name in self.__dict__:
            raise AttributeError(f"{type(self).__name__}.{name} is the loader's fast-I/O array: write into it "
                                 f"({name}[:] = ...), do not rebind it")
        super().__setattr__(name, value)

    # --- FMI calls -------------------------------------------------------

    def exit_initialization_mode(self):
        """Build the model from the parameters; the outputs become the t = 0 values."""
        self._guarded("exitInitializationMode", self._build)

    def do_step(self, current_time: float, step_size: float) -> bool:
        """Advance from ``current_time`` to ``current_time + step_size`` [s]."""
        if self._unset_required is not None:
            self._warn_unset_inputs(current_time)
        return self._guarded("doStep", self._step, current_time, step_size)

    def get_real(self, vrs) -> list[float]:
        """fmi2GetReal: the Real values of the value references ``vrs``, in order.

        A host's per-step read of every output, in order, is one copy of the output array.
        """
        if vrs == self._output_list:
            return self._outputs.tolist()
        return self._get(vrs, "Real")

    def set_real(self, vrs, values) -> None:
        """fmi2SetReal: set the Real variables ``vrs`` to ``values``.

        A host's per-step write of every input, in order, is one copy into the input array.
        """
        if vrs == self._input_list and not self._unset_required:
            self._inputs[:] = values
            return
        self._set(self._real_refs, vrs, values, "Real")

    def get_integer(self, vrs) -> list[int]:
        """fmi2GetInteger: the Integer values of the value references ``vrs``, in order."""
        return self._get(vrs, "Integer")

    def set_integer(self, vrs, values) -> None:
        """fmi2SetInteger: set the Integer variables ``vrs`` to ``values``."""
        self._set(self._integer_refs, vrs, map(int, values), "Integer")

    def _get(self, vrs, kind: str) -> list:
        getters = self._getters[kind]
        if not all(vr < len(getters) and getters[vr] is not None for vr in vrs):  # a variable of another type
            raise TypeError(self._type_error("fmi2Get", kind, getters, vrs))
        return [getters[vr]() for vr in vrs]

    def _set(self, refs: frozenset, vrs, values, kind: str) -> None:
        setters = self._setters[kind]
        if not refs.issuperset(vrs):
            raise TypeError(self._type_error("fmi2Set", kind, setters, vrs))
        for vr, value in zip(vrs, values):
            setters[vr](value)
        if self._unset_required:
            self._unset_required.difference_update(vrs)

    def _type_error(self, call: str, kind: str, store: list, vrs) -> str:
        wrong = [vr for vr in vrs if vr >= len(store) or store[vr] is None]
        return f"{self.model_class.name}: {call}{kind} of variables that are not {kind} (value references {wrong})"

    def _get_fmu_state(self) -> dict[str, Any]:
        """Every registered variable (parameters included) and the model's internal state.

        The model state (integrator state, random generator, filter
        covariance, ...) is deep-copied, so the snapshot does not change as
        the run goes on; it is JSON-serialisable, as pythonfmu's
        serialization requires.
        """
        return self._guarded("fmi2GetFMUstate", lambda: {
            "variables": super(ModelSlave, self)._get_fmu_state(),
            "model": copy.deepcopy(self._model.get_state()),
        })

    def _set_fmu_state(self, state: dict[str, Any]) -> None:
        """Restore a state of :meth:`_get_fmu_state`, possibly from another instance or process.

        The variables come back verbatim; the model is rebuilt from the
        restored parameters and then given the saved internal state.
        """
        def restore():
            super(ModelSlave, self)._set_fmu_state(state["variables"])
            model = self.model_class(self._parameters())
            model.set_state(copy.deepcopy(state["model"]))
            self._model = model
        self._guarded("fmi2SetFMUstate", restore)

    # --- model description -----------------------------------------------

    def to_xml(self, model_options: dict[str, str] | None = None) -> Element:
        """pythonfmu's model description plus units, display units, ranges and exact start values."""
        root = super().to_xml(model_options or {})
        declared = {v.name: v for v in self.model_class.variables}
        for sv in root.iter("ScalarVariable"):
            v = declared[sv.get("name")]
            element = sv.find("Real") if sv.find("Real") is not None else sv.find("Integer")
            for bound in ("min", "max"):  # FMI 2.0 min/max: inclusive, in the variable's unit (SI)
                value = getattr(v, bound, None)
                if value is not None:
                    element.set(bound, xml_double(value) if v.type == "Real" else str(int(value)))
            real = sv.find("Real")
            if real is None:  # FMI 2.0 Integer variables carry no unit
                continue
            real.set("unit", v.unit)
            if v.display_unit not in (None, v.unit):
                real.set("displayUnit", v.display_unit)
            if real.get("start") is not None:  # pythonfmu writes 16 digits; a double needs up to 17
                real.set("start", xml_double(self._getters["Real"][int(sv.get("valueReference"))]()))
        names = sorted({v.unit for v in declared.values() if v.type == "Real"})
        position = list(root).index(root.find("CoSimulation")) + 1  # FMI 2.0 element order
        root.insert(position, unit_definitions(self._units_module(), names))
        return root

    # --- internals -------------------------------------------------------

    def _parameters(self) -> dict[str, Any]:
        return {name: (self._reals if kind == "Real" else self._integers)[vr]
                for name, vr, kind in self._parameter_refs}

    def _build(self) -> None:
        try:
            self._model = self.model_class(self._parameters())
        except (ValueError, KeyError, TypeError) as e:
            raise ValueError(f"invalid parameters: {e}") from e
        self._copy_outputs()

    def _step(self, t: float, h: float) -> bool:
        if self._input_refs:
            self._model.set_input_array(self._inputs)
        self._model.do_step(t, h)
        self._copy_outputs()
        return True

    def _copy_outputs(self) -> None:
        self._outputs[:] = self._model.output_array()

    def _attach_to_loader(self) -> bool:
        """Hand the input and output arrays to ginscal's loader, if this slave runs behind one.

        The loader (``fmus/loader/``, docs/hosts.md) is the FMU's
        ``binaries/linux64/<id>.so``, with pythonfmu's binary beside it as
        ``<id>.pythonfmu.so``; its ``ginscal_loader_attach`` takes the arrays'
        addresses and value-reference ranges for the instance being
        instantiated or reset on this thread, and returns 0 if there is none
        (the library was loaded another way). Only contiguous ranges are
        handed over. Whether attached or not, the values are the same.
        """
        if not self.resources:
            return False
        name = self.model_class.name
        binaries = Path(self.resources).parent / "binaries" / "linux64"
        if not (binaries / f"{name}.pythonfmu.so").is_file():
            return False
        try:
            attach = ctypes.CDLL(str(binaries / f"{name}.so")).ginscal_loader_attach
        except (OSError, AttributeError):  # not loadable here, or a loader without fast I/O
            return False
        attach.restype = ctypes.c_int
        attach.argtypes = (ctypes.c_void_p, ctypes.c_uint, ctypes.c_size_t) * 2
        blocks = []
        for values, block in ((self._inputs, self._input_slice), (self._outputs, self._output_slice)):
            blocks += (values.ctypes.data, block.start, len(values)) if block else (None, 0, 0)
        return bool(attach(*blocks))

    def _log_fallback(self) -> None:
        """Say once in this instance's FMI log when the compiled kernels are unavailable.

        Once per instance name and process (fmi2Reset makes a new slave
        object, which does not repeat it). Status OK: an information, not a
        warning, since the results are the same within the kernels'
        tolerance and a host turns warnings into events of the run.
        """
        key = (self.model_class.name, self.instance_name)
        if key in _FALLBACK_LOGGED:
            return
        notice = importlib.import_module(".compiled", _components_package(self.model_class)).fallback_notice(
            logged=True)
        if notice:
            self.log(f"{self.model_class.name}: {notice}", Fmi2Status.ok)
        _FALLBACK_LOGGED.add(key)

    def _warn_unset_inputs(self, t: float) -> None:
        """At the first step: one FMI log message (status Warning) naming the required inputs never set.

        A required input's start value is a placeholder (``Variable.required``):
        a host that never connects it runs the model on that placeholder.
        """
        if self._unset_required:
            names = [v.name for vr, v in enumerate(self.model_class.variables) if vr in self._unset_required]
            self.log(f"{self.model_class.name} at t = {t:g} s: required inputs never set since instantiation, "
                     f"running on their start values (placeholders): {', '.join(names)}", Fmi2Status.warning)
        self._unset_required = None

    def _units_module(self):
        """The ``units`` module of the components package ``model_class`` comes from."""
        return importlib.import_module(".units", _components_package(self.model_class))

    def _check_bundle(self) -> None:
        """Refuse to run with another FMU's ``ginscal_fmu`` of different sources.

        Python shares modules per process, so every FMU of this project in a
        process runs the ``ginscal_fmu`` package loaded first; FMUs built from
        different sources would silently run the first one's code.
        """
        loaded = getattr(sys.modules[__package__], "BUNDLE_HASH", None)
        info = Path(self.resources or "") / BUILD_INFO
        if loaded is None or not info.is_file():
            return
        own = json.loads(info.read_text(encoding="utf-8"))["bundle_hash"]
        if own != loaded:
            raise RuntimeError(
                f"{self.model_class.name} FMU was built from other ginscal sources than the "
                f"ginscal_fmu package already loaded in this process "
                f"({sys.modules[__package__].__file__}); rebuild all FMUs with `ginscal build-fmus`")

    def _guarded(self, what: str, call: Callable, *args):
        """``call(*args)``; on an exception, log its message as an fmi2Error first.

        pythonfmu turns the exception into fmi2Fatal; the log entry is how a
        host with logging on sees the reason.
        """
        try:
            return call(*args)
        except Exception as e:
            self.log(f"{self.model_class.name} {what}: {type(e).__name__}: {e}", Fmi2Status.error)
            raise


def _components_package(model_class) -> str:
    """``ginscal.components`` or the FMU's bundled ``ginscal_fmu.components``: where ``model_class`` comes from."""
    module = model_class.__module__
    return module[:module.index(".components") + len(".components")]
