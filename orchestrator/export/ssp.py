"""A scenario as an SSP 1.0 archive for third-party FMI masters (ecos, libcosim, OMSimulator).

``export_ssp(scenario, "system.ssp", run_index=None)`` writes a zip holding

- ``SystemStructure.ssd``: one ``Component`` per scenario instance with a
  ``Connector`` for every parameter, input and output (kind, Real/Integer,
  SI unit), the scenario's connections, the SI units (``Units``) and a
  ``DefaultExperiment`` (start, stop; the communication step in the
  ``com.opensimulationplatform`` FixedStepAlgorithm annotation that libcosim
  reads). The ``System`` carries the ``org.openmodelica`` annotation that
  OMSimulator needs to import the archive at all: a weakly coupled system
  with its fixed-step master ``oms-ma`` at the same step
  (:func:`omsimulator_annotation`);
- one parameter set, named by :func:`parameter_set_name`, with the value of
  every parameter of every instance (SI): the scenario's values, or with
  ``run_index=k`` those of Monte Carlo run k (its draws, as
  ``ginscal run --run-index k`` uses them). It is bound inline on each
  component, under the same name, because ecos and libcosim read
  component-level bindings only (with names relative to the component);
- the FMUs under ``resources/``; pythonfmu FMUs carry the native loader
  (:mod:`ginscal.fmus.native`, installed into the archive's copy when the
  built FMU has none), so that masters without Python run them.

The SSD and each parameter set are validated against fmpy's copy of the SSP
1.0 schemas (:func:`~.ssp_check.validate_ssp`, with lxml). Command line:
``ginscal export-ssp SCENARIO.yaml -o SYSTEM.ssp [--run-index K]`` (:mod:`ginscal.orchestrator.cli.export_ssp`).
"""
from __future__ import annotations

import dataclasses
import decimal
import shutil
import tempfile
import warnings
import zipfile
from pathlib import Path

from lxml import etree

from ... import __version__
from ...components.units import base_unit_exponents
from ..scenario import Scenario
from ..scenario.builtin_fmus import builtin_fmu
from .ssp_check import SSD, SSD_NAME, SSV, q as _q, validate_ssp

SSC = "http://ssp-standard.org/SSP1/SystemStructureCommon"
OSP = "http://opensimulationplatform.com/SSP/OSPAnnotations"
OMS = "https://raw.githubusercontent.com/OpenModelica/OMSimulator/master/schema/oms.xsd"
"""OMSimulator's namespace: the URI its own SSDs declare as ``xmlns:oms``."""
NSMAP = {"ssd": SSD, "ssc": SSC, "ssv": SSV, "osp": OSP, "oms": OMS}
"""Namespace prefixes, all declared on the root (libcosim reads an attribute on
``osp:Algorithm``, even ``xmlns:osp``, as an unknown algorithm). OMSimulator
reads its SSD with pugixml, which is not namespace-aware: it looks elements
up by their qualified names (``ssd:Annotations``, ``ssc:Annotation``,
``oms:FixedStepMaster``), so the prefixes ``ssd``, ``ssc`` and ``oms`` are part of the format."""
OMS_ANNOTATION = "org.openmodelica"
OMS_MASTER = "oms-ma"
"""OMSimulator's fixed-step master of a weakly coupled ("wc") system, Jacobi like ginscal's."""
OMS_RELATIVE_TOLERANCE = "0.0001"
"""OMSimulator's own default (``System.h``, ``--tolerance``); its importer reads
an absent attribute as 0. Used by its loop solver and variable-step masters only."""
FMU_TYPE = "application/x-fmu-sharedlibrary"


def parameter_set_name(scenario: Scenario, run_index: int | None = None) -> str:
    """The name of the exported parameter set: the scenario's, ``_runK`` appended for run K."""
    return scenario.name if run_index is None else f"{scenario.name}_run{run_index}"


def parameter_values(scenario: Scenario, run_index: int | None = None) -> dict[str, dict[str, float | int]]:
    """Every parameter of every instance [SI]: the scenario's, or those of run ``run_index``.

    ``run_index=None`` gives the values as written (defaults and scenario
    values, no draws); ``k`` adds the draws of Monte Carlo run k, exactly as
    :meth:`Scenario.resolved_parameters` (and so ``ginscal run``) uses them.
    """
    if run_index is None:
        return dataclasses.replace(scenario, random=None).resolved_parameters()
    if run_index < 0:
        raise ValueError(f"run index must be >= 0, got {run_index}")
    return scenario.resolved_parameters(run_index)


def instance_fmus(scenario: Scenario) -> dict[str, Path]:
    """Instance name → FMU file: the built FMU of a built-in model, or the scenario's ``fmu``.

    Raises
    ------
    FmuNotAvailable
        A built-in model's FMU is missing or stale (``ginscal build-fmus``).
    """
    files = {}
    for name, spec in scenario.instances.items():
        files[name] = spec.interface.fmu if spec.interface.fmu is not None else builtin_fmu(spec.model).fmu
    return files


def _archive_names(files: dict[str, Path]) -> dict[Path, str]:
    """FMU file → ``resources/<name>.fmu``, unique per distinct file."""
    names: dict[Path, str] = {}
    for path in dict.fromkeys(Path(p).resolve() for p in files.values()):
        stem, n = path.stem, 1
        while f"resources/{stem}.fmu" in names.values():
            n += 1
            stem = f"{path.stem}_{n}"
        names[path] = f"resources/{stem}.fmu"
    return names


def _real_or_integer(parent, ns: str, type_: str, unit: str | None, value=None):
    attrs = {} if value is None else {"value": repr(float(value)) if type_ == "Real" else str(int(value))}
    if type_ == "Real" and base_unit_exponents(unit) is not None:  # SSP needs a BaseUnit
        attrs["unit"] = unit
    return etree.SubElement(parent, _q(ns, type_), attrs)


def _parameter_binding(component, spec, values: dict, set_name: str) -> None:
    bindings = etree.SubElement(component, _q(SSD, "ParameterBindings"))
    binding = etree.SubElement(bindings, _q(SSD, "ParameterBinding"))
    inline = etree.SubElement(binding, _q(SSD, "ParameterValues"))
    pset = etree.SubElement(inline, _q(SSV, "ParameterSet"), {"version": "1.0", "name": set_name})
    parameters = etree.SubElement(pset, _q(SSV, "Parameters"))
    for v in spec.interface.of_causality("parameter"):
        p = etree.SubElement(parameters, _q(SSV, "Parameter"), {"name": v.name})
        _real_or_integer(p, SSV, v.type, v.unit, values[v.name])


def _units(root, units: set[str]) -> None:
    element = etree.SubElement(root, _q(SSD, "Units"))
    for name in sorted(units):
        unit = etree.SubElement(element, _q(SSC, "Unit"), {"name": name})
        etree.SubElement(unit, _q(SSC, "BaseUnit"), base_unit_exponents(name))


def _decimal(value: float) -> str:
    """``value`` in positional notation (no exponent: the older oms.xsd types stepSize as xs:decimal).

    The digits are those of ``repr``, so the string reads back as the same double.
    """
    return format(decimal.Decimal(repr(float(value))), "f")


def omsimulator_annotation(system, step: float) -> None:
    """Append to ``ssd:System`` the annotation OMSimulator reads its system type and master from.

    It writes::

        <ssd:Annotations>
          <ssc:Annotation type="org.openmodelica">
            <oms:Annotations>
              <oms:SimulationInformation>
                <oms:FixedStepMaster description="oms-ma" stepSize="1.0" relativeTolerance="0.0001"/>
              </oms:SimulationInformation>
            </oms:Annotations>
          </ssc:Annotation>
        </ssd:Annotations>

    Written from OMSimulator's source (repository OpenModelica/OMSimulator):

    - ``src/OMSimulatorLib/Model.cpp``: ``Model::getSystemType`` finds, among
      the children of the root ``ssd:System``, ``ssd:Annotations``, takes its
      *first* ``ssc:Annotation``, requires ``type="org.openmodelica"``, enters
      ``oms:Annotations`` and hands ``oms:SimulationInformation`` to
      ``getSystemTypeHelper``: a ``oms:FixedStepMaster`` with a non-empty
      ``description`` makes a weakly coupled system (``oms_system_wc``).
      Without it the type stays ``oms_system_none`` and the import stops at
      ``[NewSystem] internal error`` / ``Unable to add System``.
      ``Model::importFromSnapshot`` reads ``startTime``/``stopTime`` from the
      ``DefaultExperiment``; its own ``org.openmodelica`` annotation there is
      optional (it only holds ``resultFile``, ``loggingInterval``,
      ``bufferSize``, ``signalFilter``, and one without ``resultFile`` would
      switch the result file off), so none is written.
    - ``src/OMSimulatorLib/System.cpp``: ``System::importFromSnapshot`` reads
      the same node again (SSD version "1.0") and calls
      ``importFromSSD_SimulationInformation``.
    - ``src/OMSimulatorLib/SystemWC.cpp``:
      ``SystemWC::importFromSSD_SimulationInformation`` takes the master from
      ``description`` (``setSolverMethod``: "oms-ma", "oms-mav", "oms-mav2",
      anything else fails) and sets the initial, minimum and maximum step to
      ``stepSize`` and the tolerance to ``relativeTolerance``;
      ``exportToSSD_SimulationInformation`` writes the same three attributes.
    - ``src/OMSimulatorLib/ssd/Tags.cpp``: the qualified names
      (``oms:Annotations``, ``oms:SimulationInformation``,
      ``oms:FixedStepMaster``, ``ssc:Annotation``, ``org.openmodelica``).
    - ``schema/oms.xsd``: ``SimulationInformation`` / ``FixedStepMaster`` with
      ``description``, ``stepSize``, ``relativeTolerance`` (and, in its current
      version, ``absoluteTolerance``, which the importer does not read).
    - ``src/OMSimulatorLib/Snapshot.cpp``, ``src/OMSimulatorPython/namespace.py``:
      ``xmlns:oms`` = :data:`OMS`.

    The ``System`` must have no other ``ssc:Annotation`` before this one.
    """
    annotations = etree.SubElement(system, _q(SSD, "Annotations"))  # last child of a TSystem
    annotation = etree.SubElement(annotations, _q(SSC, "Annotation"), {"type": OMS_ANNOTATION})
    information = etree.SubElement(etree.SubElement(annotation, _q(OMS, "Annotations")),
                                   _q(OMS, "SimulationInformation"))
    etree.SubElement(information, _q(OMS, "FixedStepMaster"),
                     {"description": OMS_MASTER, "stepSize": _decimal(step),
                      "relativeTolerance": OMS_RELATIVE_TOLERANCE})


def system_structure(scenario: Scenario, sources: dict[str, str],
                     parameters: dict[str, dict[str, float | int]], set_name: str):
    """The ``SystemStructureDescription`` element.

    Parameters
    ----------
    scenario : the scenario.
    sources : instance name → FMU path inside the archive.
    parameters : instance → parameter → value [SI] (:func:`parameter_values`).
    set_name : name of the parameter set.
    """
    root = etree.Element(_q(SSD, "SystemStructureDescription"), nsmap=NSMAP,
                         attrib={"version": "1.0", "name": scenario.name,
                                 "generationTool": f"ginscal {__version__}"})
    system = etree.SubElement(root, _q(SSD, "System"), {"name": scenario.name})
    if scenario.description:
        system.set("description", scenario.description)
    elements = etree.SubElement(system, _q(SSD, "Elements"))
    used_units = set()
    for name, spec in scenario.instances.items():
        component = etree.SubElement(elements, _q(SSD, "Component"),
                                     {"name": name, "type": FMU_TYPE, "source": sources[name]})
        connectors = etree.SubElement(component, _q(SSD, "Connectors"))
        for v in spec.interface.variables:
            connector = etree.SubElement(connectors, _q(SSD, "Connector"), {"name": v.name, "kind": v.causality})
            if v.description:
                connector.set("description", v.description)
            _real_or_integer(connector, SSC, v.type, v.unit)
            if v.type == "Real" and base_unit_exponents(v.unit) is not None:
                used_units.add(v.unit)
        _parameter_binding(component, spec, parameters[name], set_name)
    if scenario.connections:
        connections = etree.SubElement(system, _q(SSD, "Connections"))
        for c in scenario.connections:
            etree.SubElement(connections, _q(SSD, "Connection"),
                             {"startElement": c.source, "startConnector": c.output,
                              "endElement": c.target, "endConnector": c.input})
    omsimulator_annotation(system, scenario.step)
    if used_units:
        _units(root, used_units)
    experiment = etree.SubElement(root, _q(SSD, "DefaultExperiment"),
                                  {"startTime": repr(scenario.start), "stopTime": repr(scenario.stop)})
    annotations = etree.SubElement(experiment, _q(SSD, "Annotations"))
    osp = etree.SubElement(annotations, _q(SSC, "Annotation"), {"type": "com.opensimulationplatform"})
    algorithm = etree.SubElement(osp, _q(OSP, "Algorithm"))
    etree.SubElement(algorithm, _q(OSP, "FixedStepAlgorithm"), {"baseStepSize": repr(scenario.step)})
    return root


def _with_loader(fmu: Path, tmp: Path) -> Path:
    """``fmu``, or a copy of a pythonfmu FMU with the native loader when it has none (warns if it cannot)."""
    from ...fmus import native

    try:
        if not native.is_pythonfmu(fmu) or native.has_loader(fmu):
            return fmu
        copy = tmp / f"{len(list(tmp.iterdir()))}_{fmu.name}"
        shutil.copyfile(fmu, copy)
        return native.install_loader(copy)
    except (native.NativeLoaderError, KeyError) as error:
        warnings.warn(f"{fmu} goes into the SSP without the native loader ({error}); "
                      f"masters without Python need `ginscal host-env`", stacklevel=3)
        return fmu


def export_ssp(scenario: Scenario, out_path: str | Path, run_index: int | None = None) -> Path:
    """Write ``scenario`` as an SSP 1.0 archive at ``out_path`` and validate it.

    Parameters
    ----------
    scenario : a loaded scenario (:func:`~ginscal.orchestrator.scenario.load.load_scenario`).
    out_path : the ``.ssp`` file to write (its folder is created).
    run_index : None for the scenario's own values; k for Monte Carlo run k's draws.

    Returns
    -------
    ``out_path``.

    Raises
    ------
    FmuNotAvailable
        A built-in model's FMU is missing or stale.
    ~.ssp_check.SspError
        The written archive does not validate (a bug: never expected).
    """
    out_path = Path(out_path)
    scenario = scenario.cosim_only()  # analyses are not FMUs: they run on a recording, not in a host
    files = instance_fmus(scenario)
    names = _archive_names(files)
    sources = {inst: names[Path(p).resolve()] for inst, p in files.items()}
    root = system_structure(scenario, sources, parameter_values(scenario, run_index),
                            parameter_set_name(scenario, run_index))
    out_path.parent.mkdir(parents=True, exist_ok=True)
    partial = out_path.with_name(f".{out_path.name}.partial")
    with tempfile.TemporaryDirectory(prefix="ginscal-ssp-") as tmp:
        with zipfile.ZipFile(partial, "w", zipfile.ZIP_DEFLATED) as archive:
            archive.writestr(SSD_NAME, etree.tostring(root, xml_declaration=True, encoding="UTF-8",
                                                      pretty_print=True))
            for path, arcname in names.items():
                archive.write(_with_loader(path, Path(tmp)), arcname)
    try:
        validate_ssp(partial)
        partial.replace(out_path)
    finally:
        partial.unlink(missing_ok=True)
    return out_path
