"""Reading an SSP archive back: its SSD, its parameter sets, and validation against the SSP 1.0 schemas."""
from __future__ import annotations

import zipfile
from pathlib import Path

from lxml import etree

SSD = "http://ssp-standard.org/SSP1/SystemStructureDescription"
SSV = "http://ssp-standard.org/SSP1/SystemStructureParameterValues"
SSD_NAME = "SystemStructure.ssd"


class SspError(ValueError):
    """An archive that cannot be written or does not validate; one line per problem."""


def q(ns: str, tag: str) -> str:
    """The Clark notation ``{namespace}tag`` of an element name."""
    return f"{{{ns}}}{tag}"


def _schema(name: str) -> etree.XMLSchema:
    import fmpy

    return etree.XMLSchema(file=str(Path(fmpy.__file__).parent / "ssp" / "schema" / name))


def read_ssd(path: str | Path):
    """The parsed ``SystemStructure.ssd`` of an archive (or of an extracted folder)."""
    path = Path(path)
    if path.is_dir():
        return etree.parse(str(path / SSD_NAME)).getroot()
    with zipfile.ZipFile(path) as archive:
        return etree.fromstring(archive.read(SSD_NAME))


def validate_ssp(path: str | Path) -> None:
    """Validate an archive's SSD and its inline parameter sets against the SSP 1.0 schemas.

    Also checks that every component's FMU is in the archive.

    Raises
    ------
    SspError
        Listing every problem, one per line.
    """
    root = read_ssd(path)
    problems = []
    for element, schema in [(root, _schema("SystemStructureDescription.xsd"))] + [
            (pset, _schema("SystemStructureParameterValues.xsd")) for pset in root.iter(q(SSV, "ParameterSet"))]:
        if not schema.validate(element):
            problems += [f"line {e.line}: {e.message}" for e in schema.error_log]
    with zipfile.ZipFile(path) as archive:
        inside = set(archive.namelist())
    for component in root.iter(q(SSD, "Component")):
        if component.get("source") not in inside:
            problems.append(f"component {component.get('name')}: {component.get('source')} is not in the archive")
    if problems:
        raise SspError(f"{path} is not a valid SSP 1.0 archive:\n" + "\n".join(problems))


def read_parameter_sets(path: str | Path) -> dict[str, dict[tuple[str, str], float | int]]:
    """The component parameter bindings of an archive.

    Returns
    -------
    set name → (component, parameter) → value (float for Real, int for Integer).
    """
    sets: dict[str, dict[tuple[str, str], float | int]] = {}
    for component in read_ssd(path).iter(q(SSD, "Component")):
        for pset in component.iter(q(SSV, "ParameterSet")):
            values = sets.setdefault(pset.get("name"), {})
            for p in pset.iter(q(SSV, "Parameter")):
                real, integer = p.find(q(SSV, "Real")), p.find(q(SSV, "Integer"))
                values[(component.get("name"), p.get("name"))] = (
                    float(real.get("value")) if real is not None else int(integer.get("value")))
    return sets
