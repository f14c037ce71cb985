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
import importlib
import json
import sys
from pathlib import Path
from typing import Any, Callable, ClassVar
from xml.etree.ElementTree import Element, SubElement

from pythonfmu import DefaultExperiment, Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Integer, Real
from pythonfmu.enums import Fmi2Status

from . import __version__

AUTHOR = "ginscal"
DEFAULT_EXPERIMENT = DefaultExperiment(start_time=0.0, stop_time=5000.0, step_size=1.0)
"""The paper's test: 5000 s at the 1 s communication step (docs/design.md §1, §5)."""
BUILD_INFO = "ginscal_build.json"
"""Name of the build record in an FMU's ``resources/`` (written by the build)."""

_KEPT_NAMESPACES: list[dict] = []


def keep_alive(namespace: dict) -> None:
    """Keep one more reference to a slave script's ``globals()`` for the process's life.

    pythonfmu 0.7.0 executes the slave script again at every
    ``fmi2Instantiate`` and then releases the module's namespace dictionary,
    which it only borrowed (docs/hosts.md). Calling this once at the script's top level adds exactly
    one reference per execution, balancing each release; without it the
    second or a later instantiation in a process fails or crashes.
    """
    _KEPT_NAMESPACES.append(namespace)


def scalar_variable(v) -> Real | Integer:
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
                description=v.description)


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


class ModelSlave(Fmi2Slave):
    """An FMI 2.0 co-simulation slave running one instance of ``model_class``.

    Subclasses set only :attr:`model_class`; the subclass name is the model
    identifier and must equal ``model_class.name``. Every
    ``model_class.variables`` entry becomes an attribute and an FMU variable
    (value references in declaration order).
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
        for v in m.variables:
            if hasattr(self, v.name):
                raise TypeError(f"{m.name}: variable {v.name!r} clashes with an attribute of the FMU slave")
            setattr(self, v.name, float(v.start) if v.type == "Real" else int(v.start))
            self.register_variable(scalar_variable(v))
        self._parameter_names = tuple(v.name for v in m.of_causality("parameter"))
        self._input_names = tuple(v.name for v in m.of_causality("input"))
        self._output_names = tuple(v.name for v in m.of_causality("output"))
        self._guarded("instantiation", self._check_bundle)
        self._guarded("instantiation", self._build)

    # --- FMI calls -------------------------------------------------------

    def exit_initialization_mode(self):
        """Build the model from the parameters; the outputs become the t = 0 values."""
        self._guarded("exitInitializationMode", self._build)

    def do_step(self, current_time: float, step_size: float) -> bool:
        """Advance from ``current_time`` to ``current_time + step_size`` [s]."""
        return self._guarded("doStep", self._step, current_time, step_size)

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
                real.set("start", xml_double(getattr(self, v.name)))
        names = sorted({v.unit for v in declared.values() if v.type == "Real"})
        position = list(root).index(root.find("CoSimulation")) + 1  # FMI 2.0 element order
        root.insert(position, unit_definitions(self._units_module(), names))
        return root

    # --- internals -------------------------------------------------------

    def _parameters(self) -> dict[str, Any]:
        return {name: getattr(self, name) for name in self._parameter_names}

    def _build(self) -> None:
        try:
            self._model = self.model_class(self._parameters())
        except (ValueError, KeyError, TypeError) as e:
            raise ValueError(f"invalid parameters: {e}") from e
        self._copy_outputs()

    def _step(self, t: float, h: float) -> bool:
        if self._input_names:
            self._model.set_inputs({name: getattr(self, name) for name in self._input_names})
        self._model.do_step(t, h)
        self._copy_outputs()
        return True

    def _copy_outputs(self) -> None:
        outputs = self._model.outputs()
        for name in self._output_names:
            setattr(self, name, outputs[name])

    def _units_module(self):
        """The ``units`` module of the components package ``model_class`` comes from."""
        return importlib.import_module(".units", self.model_class.__module__.rpartition(".")[0])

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
