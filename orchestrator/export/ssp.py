"""A scenario as an SSP 1.0 archive for third-party FMI masters (ecos, libcosim).

``export_ssp(scenario, "system.ssp", run_index=None)`` writes a zip holding

- ``SystemStructure.ssd``: one ``Component`` per scenario instance with a
  ``Connector`` for every parameter, input and output (kind, Real/Integer,
  SI unit), the scenario's connections, the SI units (``Units``) and a
  ``DefaultExperiment`` (start, stop; the communication step in the
  ``com.opensimulationplatform`` FixedStepAlgorithm annotation that libcosim
  reads);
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
NSMAP = {"ssd": SSD, "ssc": SSC, "ssv": SSV, "osp": OSP}
"""Namespace prefixes, all declared on the root (libcosim reads an attribute on
``osp:Algorithm``, even ``xmlns:osp``, as an unknown algorithm)."""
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
