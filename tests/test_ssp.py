"""SSP 1.0 export: schema validity, structure and the parameter set read back."""
import contextlib
import io
import zipfile
from pathlib import Path

import pytest
from fmpy.ssp.ssd import read_ssd as fmpy_read_ssd
from lxml import etree

from ginscal.components.units import base_unit_exponents
from ginscal.fmus import native
from ginscal.orchestrator.export import ssp, ssp_check
from ginscal.orchestrator.cli import main as cli_main
from ginscal.orchestrator.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "scenarios" / "paper_east_1500.yaml"
RUN = 3


@pytest.fixture(scope="module")
def scenario(built_fmus):
    """The paper's test as exported: without its analysis (the batch estimator is not an FMU)."""
    return load_scenario(PAPER).with_time(stop=20.0).cosim_only()


@pytest.fixture(scope="module")
def archives(scenario, tmp_path_factory):
    """The scenario exported as written and as Monte Carlo run RUN."""
    root = tmp_path_factory.mktemp("ssp")
    return {None: ssp.export_ssp(scenario, root / "nominal.ssp"),
            RUN: ssp.export_ssp(scenario, root / f"run{RUN}.ssp", run_index=RUN)}


def components(path):
    return {c.get("name"): c for c in ssp_check.read_ssd(path).iter(f"{{{ssp_check.SSD}}}Component")}


def test_archives_validate_against_the_ssp_schemas(archives):
    for path in archives.values():
        ssp_check.validate_ssp(path)  # raises on any problem
        system = fmpy_read_ssd(str(path), validate=True).system  # fmpy's reader, its own schema check
        assert len(system.elements) == 5


def test_the_validator_rejects_a_broken_archive(archives, tmp_path):
    broken = tmp_path / "broken.ssp"
    with zipfile.ZipFile(archives[None]) as src, zipfile.ZipFile(broken, "w") as dst:
        for item in src.infolist():
            data = src.read(item)
            if item.filename == ssp.SSD_NAME:
                data = data.replace(b'kind="output"', b'kind="sideways"', 1)
            dst.writestr(item, data)
    with pytest.raises(ssp_check.SspError, match="sideways"):
        ssp_check.validate_ssp(broken)


def test_every_connector_is_declared(scenario, archives):
    found = components(archives[None])
    assert list(found) == list(scenario.instances)
    for name, spec in scenario.instances.items():
        connectors = found[name].find(f"{{{ssp_check.SSD}}}Connectors")
        declared = [(c.get("name"), c.get("kind"), etree.QName(c[0]).localname, c[0].get("unit"))
                    for c in connectors]
        # SSP 1.0 units need integer base-unit exponents: a rad/√s connector carries no unit
        assert declared == [(v.name, v.causality, v.type,
                             v.unit if v.type == "Real" and base_unit_exponents(v.unit) is not None else None)
                            for v in spec.interface.variables]


def test_connections_round_trip(scenario, archives):
    found = [(c.get("startElement"), c.get("startConnector"), c.get("endElement"), c.get("endConnector"))
             for c in ssp_check.read_ssd(archives[None]).iter(f"{{{ssp_check.SSD}}}Connection")]
    assert found == [(c.source, c.output, c.target, c.input) for c in scenario.connections]
    assert len(found) == 45


def test_default_experiment(scenario, archives):
    experiment = ssp_check.read_ssd(archives[None]).find(f"{{{ssp_check.SSD}}}DefaultExperiment")
    assert float(experiment.get("startTime")) == scenario.start
    assert float(experiment.get("stopTime")) == scenario.stop
    step = experiment.find(f".//{{{ssp.OSP}}}FixedStepAlgorithm")
    assert float(step.get("baseStepSize")) == scenario.step


OMS_URI = "https://raw.githubusercontent.com/OpenModelica/OMSimulator/master/schema/oms.xsd"


def qualified(element):
    """``prefix:name``, the only name OMSimulator's pugixml reader sees."""
    return f"{element.prefix}:{etree.QName(element).localname}"


def child(element, name):
    """The first child named ``name`` (qualified), as pugixml's ``node.child(name)``: None if none."""
    return next((c for c in element if isinstance(c.tag, str) and qualified(c) == name), None)


def omsimulator_reading(root):
    """What OMSimulator makes of the root system: (system type, master, step [s], relative tolerance).

    Mirrors Model::getSystemType/getSystemTypeHelper and
    SystemWC::importFromSSD_SimulationInformation (OpenModelica/OMSimulator,
    src/OMSimulatorLib/Model.cpp, SystemWC.cpp): first ``ssc:Annotation`` of the
    system's ``ssd:Annotations``, of type org.openmodelica, then
    ``oms:Annotations/oms:SimulationInformation``; a FixedStepMaster makes "wc",
    a VariableStepSolver "sc", neither "none" (the import then fails).
    """
    system = child(root, "ssd:System")
    annotations = child(system, "ssd:Annotations")
    annotation = child(annotations, "ssc:Annotation") if annotations is not None else None
    if annotation is None or annotation.get("type") != "org.openmodelica":
        return ("none", None, None, None)
    information = child(child(annotation, "oms:Annotations"), "oms:SimulationInformation")
    if child(information, "oms:VariableStepSolver") is not None:
        return ("sc", None, None, None)
    master = child(information, "oms:FixedStepMaster")
    if master is None or not master.get("description"):
        return ("none", None, None, None)
    return ("wc", master.get("description"), float(master.get("stepSize")), float(master.get("relativeTolerance")))


def test_the_omsimulator_annotation_makes_a_weakly_coupled_system_at_the_scenario_step(scenario, archives):
    for path in archives.values():
        root = ssp_check.read_ssd(path)
        assert root.nsmap["oms"] == ssp.OMS == OMS_URI  # declared on the root, under the prefix "oms"
        master = root.find(f"{{{ssp_check.SSD}}}System/{{{ssp_check.SSD}}}Annotations//{{{OMS_URI}}}FixedStepMaster")
        assert master is not None and master.prefix == "oms"
        assert omsimulator_reading(root) == ("wc", "oms-ma", scenario.step, 1e-4)
        assert scenario.step == 1.0
        # the DefaultExperiment keeps the OSP annotation only: an org.openmodelica one there is optional
        # and, without a resultFile attribute, would switch OMSimulator's result file off
        experiment = root.find(f"{{{ssp_check.SSD}}}DefaultExperiment")
        assert [a.get("type") for a in experiment.iter(f"{{{ssp.SSC}}}Annotation")] == ["com.opensimulationplatform"]


def test_another_step_goes_into_the_omsimulator_annotation(scenario, tmp_path):
    other = scenario.with_time(step=0.5)
    path = ssp.export_ssp(other, tmp_path / "half.ssp")  # validates against the SSP 1.0 schemas
    root = ssp_check.read_ssd(path)
    assert omsimulator_reading(root) == ("wc", "oms-ma", 0.5, 1e-4)
    assert float(root.find(f".//{{{ssp.OSP}}}FixedStepAlgorithm").get("baseStepSize")) == 0.5


def test_the_omsimulator_step_is_written_without_an_exponent():
    for step in (1e-5, 0.1, 2 / 3, 1e20):
        system = etree.Element(f"{{{ssp_check.SSD}}}System", nsmap=ssp.NSMAP)
        ssp.omsimulator_annotation(system, step)
        written = system.find(f".//{{{OMS_URI}}}FixedStepMaster").get("stepSize")
        assert "e" not in written.lower() and float(written) == step, written


def flat(values):
    return {(i, p): v for i, params in values.items() for p, v in params.items()}


def test_one_parameter_set_holds_every_parameter(scenario, archives):
    sets = ssp_check.read_parameter_sets(archives[None])
    assert list(sets) == [scenario.name]
    expected = flat(ssp.parameter_values(scenario))
    assert sets[scenario.name] == expected  # exact: SI values written with repr()
    assert len(expected) == sum(len(s.interface.of_causality("parameter")) for s in scenario.instances.values())
    assert isinstance(sets[scenario.name][("gins", "seed")], int)
    assert sets[scenario.name][("gins", "v0_east")] == -457.2  # -1500 ft/s, decimal-exact


def test_run_k_exports_that_runs_draws(scenario, archives):
    name = ssp.parameter_set_name(scenario, RUN)
    values = ssp_check.read_parameter_sets(archives[RUN])[name]
    assert values == flat(scenario.resolved_parameters(RUN))
    drawn = scenario.drawn(RUN)
    assert len(drawn) == 12
    nominal = ssp_check.read_parameter_sets(archives[None])[scenario.name]
    for key, value in drawn.items():
        assert values[key] == value != nominal[key]
    assert {k: v for k, v in values.items() if k not in drawn} == {k: v for k, v in nominal.items() if k not in drawn}


def test_fmus_are_in_the_archive_with_the_loader(archives, tmp_path):
    with zipfile.ZipFile(archives[None]) as z:
        fmus = sorted(n for n in z.namelist() if n.endswith(".fmu"))
        assert fmus == ["resources/CalibrationFilter.fmu", "resources/GinsPlatform.fmu", "resources/TrueModel.fmu"]
        for name in fmus:
            (tmp_path / Path(name).name).write_bytes(z.read(name))
            assert native.has_loader(tmp_path / Path(name).name), name


def test_export_ssp_command(tmp_path, built_fmus):
    short = tmp_path / "short.yaml"
    short.write_text(PAPER.read_text().replace("stop: 5000 s", "stop: 12 s"))
    out = tmp_path / "system.ssp"
    text = io.StringIO()
    with contextlib.redirect_stdout(text):
        assert cli_main(["export-ssp", str(short), "-o", str(out), "--run", "1"]) == 0
    assert "paper_east_1500_run1" in text.getvalue() and out.is_file()
    ssp_check.validate_ssp(out)
    assert float(ssp_check.read_ssd(out).find(f"{{{ssp_check.SSD}}}DefaultExperiment").get("stopTime")) == 12.0


def test_export_ssp_command_refuses_a_bad_scenario(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text(PAPER.read_text().replace("model: TrueModel", "model: NoSuchModel"))
    assert cli_main(["export-ssp", str(bad), "-o", str(tmp_path / "x.ssp")]) == 2
    err = capsys.readouterr().err
    assert "NoSuchModel" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "x.ssp").exists()
