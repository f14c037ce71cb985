"""Property-based scenario checks: every invalid mutation is one clean error, every valid one runs.

The base is the shipped paper scenario (``scenarios/paper_east_1500.yaml``,
shortened to 3 s). Hypothesis mutates it, deterministically
(``derandomize=True``), in the ways a scenario can be wrong — unknown,
missing or misspelt keys, wrong types, unknown units or units of another
dimension, non-finite or refused values, broken connections, unconnected
filter inputs, bad FMU files, non-data YAML — and checks that each one is
refused with a :class:`ScenarioError` of one line naming the file and a
field path (or, for YAML syntax, a line and column) that is where the
mutation was made. Equivalent mutations (other units of the same quantity,
reordered instances and connections, groups written as single connections,
another YAML style) must give the same resolved parameters and bit-identical
signals; valid changes of a value within its range must load and run. A
sample of each invalid family also goes through ``ginscal validate`` and
``ginscal run`` in a child process: exit status 2, one line, no traceback.
"""
import copy
import math
import re
import subprocess
import sys
import zipfile
from collections import Counter
from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ginscal.components import MODELS
from ginscal.components.units import DISPLAY_UNITS
from ginscal.orchestrator.cosim import run_scenario
from ginscal.orchestrator.scenario.quantities import format_quantity, parse_quantity
from ginscal.orchestrator.scenario import ScenarioError, load_scenario, scenario_from_dict
from ginscal.orchestrator.scenario.yaml_data import field_path


ROOT = Path(__file__).resolve().parent.parent
BASE = yaml.safe_load((ROOT / "scenarios" / "paper_east_1500.yaml").read_text())
BASE["time"]["stop"] = "3 s"
# the paper's `gins.*: case3.prior_*` spelled out, one quantity per sensor error (Table 1), so that
# the mutations have quantities to break (references and patterns: tests/test_declarations.py)
BASE["random"]["normal"] = {
    f"gins.{name}": format_quantity(sigma, {v.name: v for v in MODELS["GinsPlatform"].variables}[name].display_unit)
    for (_, name), sigma in load_scenario(ROOT / "scenarios" / "paper_east_1500.yaml").random.normal}
SOURCE = "fuzz.yaml"
INVALID_EXAMPLES = 600
VALID_EXAMPLES = 120
FUZZ = settings(deadline=None, derandomize=True, database=None, print_blob=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                       HealthCheck.filter_too_much])

MODEL_OF = {name: spec["model"] for name, spec in BASE["instances"].items()}
VARIABLES = {model: {v.name: v for v in MODELS[model].variables} for model in set(MODEL_OF.values())}
ALL_NAMES = ({v for model in VARIABLES.values() for v in model} | set(BASE["instances"])
             | {"name", "description", "time", "parameters", "instances", "connections", "random", "start",
                "stop", "step", "model", "fmu", "from", "to", "variables", "seed", "normal", "seeds"})
"""Every name that means something somewhere in a scenario: a typo must not land on one."""


# --------------------------------------------------------------------------- document helpers

def get(data, path):
    for key in path:
        data = data[key]
    return data


def put(data, path, value):
    get(data, path[:-1])[path[-1]] = value


def delete(data, path):
    del get(data, path[:-1])[path[-1]]


def groups(data):
    """Indices of the connection items that are groups."""
    return [i for i, item in enumerate(data["connections"]) if isinstance(item, dict)]


def variable_of(data, path) -> tuple[str, str]:
    """(SI unit, type) of the quantity at ``path``."""
    if path[0] == "time":
        return "s", "Real"
    if path[0] == "parameters":
        model = next(MODEL_OF[i] for i in data["instances"] if path[1] in VARIABLES[MODEL_OF[i]])
        v = VARIABLES[model][path[1]]
    elif path[0] == "instances":
        v = VARIABLES[MODEL_OF[path[1]]][path[3]]
    else:  # random.normal.instance.parameter
        instance, parameter = path[2].split(".")
        v = VARIABLES[MODEL_OF[instance]][parameter]
    return v.unit, v.type


def quantity_leaves(data, real_only=True):
    """Paths of every unit-bearing value the scenario sets."""
    leaves = [("time", k) for k in ("start", "stop", "step")]
    leaves += [("parameters", k) for k in data.get("parameters", {})]
    leaves += [("instances", i, "parameters", k) for i, spec in data["instances"].items()
               for k in spec.get("parameters", {})]
    leaves += [("random", "normal", k) for k in data.get("random", {}).get("normal", {})]
    return [p for p in leaves if not real_only or variable_of(data, p)[1] == "Real"]


def error_of(data=None, text=None, folder=None):
    """The ScenarioError message for a document (or a YAML text written to ``folder``)."""
    with pytest.raises(ScenarioError) as info:
        if text is None:
            scenario_from_dict(data, source=SOURCE, base_dir=folder or ROOT)
        else:
            path = folder / SOURCE
            path.write_bytes(text if isinstance(text, bytes) else text.encode())
            load_scenario(path)
    return str(info.value)


LOCATION = re.compile(r"^(?P<source>.+?): (?P<where>line \d+, column \d+|\(top level\)|[^\s:]+): (?P<what>\S.*)$")


# --------------------------------------------------------------------------- invalid mutations
# Each returns (document or YAML text, accepted locations, words): the error must name one of
# the locations exactly, or (location ending with "*") one starting with it.

def typo(draw, word: str) -> str:
    """A misspelling of ``word`` that means nothing in a scenario."""
    i = draw(st.integers(0, len(word) - 1))
    kind = draw(st.sampled_from(["drop", "double", "swap", "replace"]))
    if kind == "drop" and len(word) > 1:
        new = word[:i] + word[i + 1:]
    elif kind == "swap" and i + 1 < len(word) and word[i] != word[i + 1]:
        new = word[:i] + word[i + 1] + word[i] + word[i + 2:]
    elif kind == "replace":
        new = word[:i] + draw(st.sampled_from("qxjkwz")) + word[i + 1:]
    else:
        new = word[:i] + word[i] + word[i:]
    return new if new != word and new not in ALL_NAMES else word + "_zz"


def m_unknown_key(draw, data):
    key = "zz_" + draw(st.from_regex(r"[a-z][a-z0-9_]{0,6}", fullmatch=True))
    g = groups(data)
    where = draw(st.sampled_from([(), ("time",), ("instances", "gins"), ("instances", "case2"), ("random",),
                                  ("connections", g[0]), ("parameters",), ("instances", "truth", "parameters"),
                                  ("random", "normal"), ("connections", g[-1], "variables")]))
    node = get(data, where) if where != ("instances", "truth", "parameters") else \
        data["instances"]["truth"].setdefault("parameters", {})
    if where == ("random", "normal"):
        key = "gins." + key
    node[key] = "1 s" if where[-1:] != ("variables",) else "ref_latitude"
    return data, [field_path(*where, key)], ""


def m_drop_required(draw, data):
    g = groups(data)
    path = draw(st.sampled_from([("name",), ("time",), ("instances",), ("time", "start"), ("time", "stop"),
                                 ("time", "step"), ("instances", "truth", "model"), ("instances", "case1", "model"),
                                 ("connections", g[0], "from"), ("connections", g[1], "to"),
                                 ("connections", g[0], "variables"), ("random", "seed")]))
    delete(data, path)
    return data, [field_path(*path), field_path(*path[:-1])], ""


def m_rename_key(draw, data):
    g = groups(data)
    where = draw(st.sampled_from([(), ("time",), ("instances", "gins"), ("random",), ("connections", g[0]),
                                  ("parameters",), ("instances", "case3", "parameters"), ("random", "normal"),
                                  ("connections", g[1], "variables")]))
    node = get(data, where)
    old = draw(st.sampled_from(sorted(node)))
    if where == ("random", "normal"):
        instance, parameter = old.split(".")
        new = f"{instance}.{typo(draw, parameter)}"
    else:
        new = typo(draw, old)
    node[new] = node.pop(old)
    return data, [field_path(*where, old), field_path(*where, new), field_path(*where)], ""


def m_rename_instance(draw, data):
    old = draw(st.sampled_from(sorted(data["instances"])))
    new = typo(draw, old)
    data["instances"][new] = data["instances"].pop(old)
    return data, ["connections[*", "random.*", field_path("instances", new)], ""


WRONG = {
    "str": [5, 1.5, True, [1], {"a": 1}],
    "optional str": [5, True, [1], {"a": 1}],
    "dict": [5, "x", [1], True, None],
    "optional dict": [5, "x", [1], True],
    "list": [5, "x", {"a": 1}, True, None],
    "quantity": [True, None, [1], {"a": 1}, "abc", "", "1 2 3"],
    "integer": [1.5, "2", True, [1], None, "3 1"],
    "to": [5, {"a": 1}, [5], [], None],
    "seeds": [5, {"a": 1}, [5], None],  # unlike a connection's "to", an empty seed list is valid
    "variables": [[1], {}, {"latitude": 5}, "x", None],
}


def m_wrong_type(draw, data):
    g = groups(data)
    catalogue = [(("name",), "str"), (("description",), "optional str"), (("time",), "dict"),
                 (("time", "step"), "quantity"), (("parameters",), "dict"), (("parameters", "latitude0"), "quantity"),
                 (("instances",), "dict"), (("instances", "truth"), "dict"), (("instances", "gins", "model"), "str"),
                 (("instances", "case1", "parameters"), "dict"),
                 (("parameters", "velocity_quantum"), "quantity"),
                 (("instances", "case1", "parameters", "case"), "integer"), (("connections",), "list"),
                 (("connections", g[0]), "dict"), (("connections", g[0], "from"), "str"),
                 (("connections", g[1], "to"), "to"), (("connections", g[0], "variables"), "variables"),
                 (("connections", g[1], "variables", "q0"), "str"), (("random",), "optional dict"),
                 (("random", "seed"), "integer"), (("random", "normal"), "dict"),
                 (("random", "normal", "gins.accel_bias_y"), "quantity"), (("random", "seeds"), "seeds"),
                 (("random", "seeds", 0), "str")]
    path, kind = draw(st.sampled_from(catalogue))
    put(data, path, copy.deepcopy(draw(st.sampled_from(WRONG[kind]))))
    return data, [field_path(*path) + "*", field_path(*path[:-1])], ""


def m_bad_unit(draw, data):
    path = draw(st.sampled_from(quantity_leaves(data)))
    unit, _ = variable_of(data, path)
    number = str(get(data, path)).split(" ")[0]
    if draw(st.booleans()):
        given = draw(st.from_regex(r"[a-z]{2,6}(/[a-z]{1,3})?", fullmatch=True).filter(lambda u: u not in DISPLAY_UNITS))
        words = "unknown unit"
    else:
        given = draw(st.sampled_from(sorted(u for u, d in DISPLAY_UNITS.items() if d.si != unit)))
        words = "converts to"
    put(data, path, f"{number} {given}")
    return data, [field_path(*path)], words


REFUSED = [  # (instance, parameter, value): a value the model's constructor refuses
    ("gins", "velocity_quantum", "-0.1 ft/s"), ("gins", "max_step", "0 s"), ("truth", "max_step", "-1 s"),
    ("gins", "seed", -5), ("case1", "case", 0), ("case2", "case", 4), ("case3", "case", -1),
    ("case1", "velocity_quantum", "0 ft/s"), ("case2", "position_quantum", "-1 arcsec"),
    ("case3", "prior_gyro_bias_x", "-0.01 deg/h"), ("case1", "accel_random_walk", -1.0),
    ("case2", "gyro_random_walk", -1e-9), ("case3", "max_step", "0 s"),
]


def declared_ranges():
    """(instance, parameter, low, high, type) [SI] for every built-in parameter that declares a range."""
    out = []
    for instance, model in MODEL_OF.items():
        for v in MODELS[model].variables:
            low, high = getattr(v, "min", None), getattr(v, "max", None)
            if v.causality == "parameter" and (low is not None or high is not None):
                out.append((instance, v.name, low, high, v.type))
    return out


def m_bad_value(draw, data):
    kind = draw(st.sampled_from(["nonfinite", "int32", "refused", "time", "sigma", "base seed"]
                                + (["range"] if declared_ranges() else [])))
    if kind == "nonfinite":
        path = draw(st.sampled_from(quantity_leaves(data)))
        unit = str(get(data, path)).partition(" ")[2]
        put(data, path, draw(st.sampled_from([math.nan, math.inf, -math.inf, f"nan {unit}".strip(),
                                              f"-inf {unit}".strip(), f"1e999 {unit}".strip()])))
        return data, [field_path(*path)], ""
    if kind == "int32":
        path = ("instances", "case1", "parameters", "case")
        put(data, path, draw(st.sampled_from([2**31, -2**31 - 1, 10**30])))
        return data, [field_path(*path)], "32-bit"
    if kind == "refused":
        instance, name, value = draw(st.sampled_from(REFUSED))
        if draw(st.booleans()) or name not in ("max_step",):
            path = ("instances", instance, "parameters", name)
            data["instances"][instance].setdefault("parameters", {})[name] = value
        else:  # set globally: the field that sets it is named
            path = ("parameters", name)
            data["parameters"][name] = value
        return data, [field_path(*path)], ("refuses", "is out of range")  # by the model, or its declared range
    if kind == "range":
        instance, name, low, high, kind = draw(st.sampled_from(declared_ranges()))
        below = high is None or (low is not None and draw(st.booleans()))
        bound = low if below else high
        if kind == "Integer":
            value = int(bound) - 1 if below else int(bound) + 1
        else:
            step = (abs(bound) + 1.0) * draw(st.sampled_from([1e-6, 0.01, 10.0]))
            value = bound - step if below else bound + step
        path = ("instances", instance, "parameters", name)
        data["instances"][instance].setdefault("parameters", {})[name] = value
        return data, [field_path(*path)], ("out of range", "32-bit")  # seed's max + 1 is beyond an FMI Integer
    if kind == "time":
        key, value = draw(st.sampled_from([("step", "0 s"), ("step", "-1 s"), ("stop", "0 s"), ("stop", "-5 s"),
                                           ("stop", "2.5 s"), ("start", "3 s"), ("step", "2 s")]))
        data["time"][key] = value
        return data, ["time"], ""
    if kind == "sigma":
        key = draw(st.sampled_from(sorted(data["random"]["normal"])))
        data["random"]["normal"][key] = "-" + data["random"]["normal"][key]
        return data, [field_path("random", "normal", key)], ">= 0"
    data["random"]["seed"] = draw(st.sampled_from([-1, -(2**40)]))
    return data, ["random.seed"], ""


def m_bad_connection(draw, data):
    g = groups(data)
    n = len(data["connections"])
    kind = draw(st.sampled_from(["from", "to", "output", "input", "string"]))
    if kind == "from":
        data["connections"][g[0]]["from"] = typo(draw, data["connections"][g[0]]["from"])
        return data, [f"connections[{g[0]}]*"], "no instance"
    if kind == "to":
        data["connections"][g[1]]["to"] = ["case1", typo(draw, "case2")]
        return data, [f"connections[{g[1]}]*"], "no instance"
    if kind in ("output", "input"):
        variables = data["connections"][g[1]]["variables"]
        output = draw(st.sampled_from(sorted(variables)))
        if kind == "output":
            variables[typo(draw, output)] = variables.pop(output)
            return data, [f"connections[{g[1]}].variables.*"], "has no output"
        variables[output] = typo(draw, variables[output])
        return data, [field_path("connections", g[1], "variables", output)], "has no input"
    text, words = draw(st.sampled_from([
        ("case1.est_gyro_bias_x -> gins.latitude", "is an output, not an input"),
        ("truth.latitude -> case1.case", "is a parameter, not an input"),
        ("case1.gins_latitude -> truth.v_east", "is an input, not an output"),
        ("truth.latitude -> case2.gins_latitude", "already connected"),
        ("truth.v_north -> case1.ref_latitude", "connects 'm/s' to 'rad'"),
        ("case1.nis -> case1.ref_f_x", "connects an instance to itself"),
        ("truth.latitude => case1.ref_latitude", "is not 'instance.output -> instance.input'"),
        ("truthlatitude -> case1.ref_latitude", "is not 'instance.output -> instance.input'"),
        ("nobody.latitude -> case1.ref_latitude", "no instance 'nobody'"),
    ]))
    data["connections"].append(text)
    return data, [f"connections[{n}]"], words


def m_unconnected(draw, data):
    g = groups(data)
    kind = draw(st.sampled_from(["variable", "target", "group"]))
    if kind == "variable":
        item = data["connections"][draw(st.sampled_from(g))]
        del item["variables"][draw(st.sampled_from(sorted(item["variables"])))]
        expected = [f"instances.{t}" for t in item["to"]]
    elif kind == "target":
        item = data["connections"][draw(st.sampled_from(g))]
        expected = [f"instances.{item['to'].pop(draw(st.integers(0, len(item['to']) - 1)))}"]
    else:
        del data["connections"][draw(st.sampled_from(g))]
        expected = ["instances.case1"]
    return data, expected, "must be connected"


FMU_FILES = {"missing.fmu": "no FMU file", "../outside.fmu": "leaves the scenario's folder",
             "/etc/passwd": "leaves the scenario's folder", "link_out.fmu": "leaves the scenario's folder",
             "not_a_zip.fmu": "is not a usable FMU", "no_description.fmu": "is not a usable FMU",
             "sub/../../outside.fmu": "leaves the scenario's folder"}


def m_fmu_file(draw, data):
    instance = draw(st.sampled_from(sorted(data["instances"])))
    name = draw(st.sampled_from(sorted(FMU_FILES)))
    data["instances"][instance] = {"fmu": name}
    return data, [field_path("instances", instance, "fmu")], FMU_FILES[name]


def m_yaml_text(draw, data):
    """A YAML-level problem (returned as text)."""
    text = yaml.safe_dump(data, sort_keys=False, default_flow_style=False)
    kind = draw(st.sampled_from(["python tag", "custom tag", "duplicate", "syntax", "not utf-8", "empty",
                                 "not a mapping"]))
    if kind in ("python tag", "custom tag"):
        tag = "!!python/object/apply:os.system ['true']" if kind == "python tag" else "!frob 1"
        key = draw(st.sampled_from(["latitude0", "v0_east", "seed"]))
        lines = text.splitlines()
        i = next(i for i, line in enumerate(lines) if line.strip().startswith(f"{key}:"))
        indent = lines[i][:len(lines[i]) - len(lines[i].lstrip())]
        lines[i] = f"{indent}{key}: {tag}"
        path = {"latitude0": "parameters.latitude0", "v0_east": "parameters.v0_east", "seed": "random.seed"}[key]
        return "\n".join(lines) + "\n", [path], "is not allowed"
    if kind == "duplicate":
        lines = text.splitlines()
        i = next(i for i, line in enumerate(lines) if line.startswith("  latitude0:"))
        lines.insert(i + draw(st.integers(1, 3)), "  latitude0: 10 deg")
        return "\n".join(lines) + "\n", ["parameters.latitude0"], "key given twice"
    if kind == "syntax":
        broken = draw(st.sampled_from(["time: {start: 0 s\n", "name: \"unclosed\n", "\tname: tab\n",
                                       "instances:\n  - a\n  b: c\n", "- [\n"]))
        return text + broken, ["line *"], "invalid YAML"
    if kind == "not utf-8":
        return b"\xff\xfe" + text.encode(), ["(top level)"], "not UTF-8"
    if kind == "empty":
        return draw(st.sampled_from(["", "# only a comment\n", "---\n"])), ["(top level)"], ""
    return "- name: x\n", ["(top level)"], "expected a mapping"


INVALID = {f.__name__.removeprefix("m_"): f for f in (
    m_unknown_key, m_drop_required, m_rename_key, m_rename_instance, m_wrong_type, m_bad_unit, m_bad_value,
    m_bad_connection, m_unconnected, m_fmu_file, m_yaml_text)}


@st.composite
def invalid_mutations(draw, family=None):
    family = family or draw(st.sampled_from(sorted(INVALID)))
    return (family, *INVALID[family](draw, copy.deepcopy(BASE)))


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> Path:
    """The scenario folder of the FMU-file mutations: files that are not FMUs, a link out, a file outside."""
    root = tmp_path_factory.mktemp("fuzz")
    folder = root / "scenario"
    (folder / "sub").mkdir(parents=True)
    (root / "outside.fmu").write_bytes(b"PK")
    (folder / "link_out.fmu").symlink_to(root / "outside.fmu")
    (folder / "not_a_zip.fmu").write_text("just text\n")
    with zipfile.ZipFile(folder / "no_description.fmu", "w") as z:
        z.writestr("resources/readme.txt", "no modelDescription.xml here")
    return folder


def check_refused(message: str, locations: list[str], words: str):
    assert "\n" not in message and "\r" not in message, message
    match = LOCATION.match(message)
    assert match is not None, message
    assert match["source"].endswith(SOURCE), message
    where = match["where"]
    assert any(where == loc or (loc.endswith("*") and where.startswith(loc[:-1])) for loc in locations), \
        f"{message!r} names {where!r}, expected one of {locations}"
    assert any(w in match["what"] for w in ((words,) if isinstance(words, str) else words)), message
    assert "Traceback" not in message and len(message) < 600, message


def refusal(mutation, folder):
    family, data, locations, words = mutation
    if isinstance(data, (str, bytes)):
        return error_of(text=data, folder=folder), locations, words
    return error_of(data, folder=folder), locations, words


def test_base_scenario_is_valid_and_runs():
    scenario = scenario_from_dict(copy.deepcopy(BASE), source=SOURCE)
    assert scenario.warnings == () and scenario.n_steps == 3
    assert base_run().ok


def test_every_invalid_mutation_is_one_line_naming_its_field(files):
    seen = Counter()

    @settings(FUZZ, max_examples=INVALID_EXAMPLES)
    @given(invalid_mutations())
    def check(mutation):
        seen[mutation[0]] += 1
        check_refused(*refusal(mutation, files))

    check()
    assert sum(seen.values()) >= 500 and set(seen) == set(INVALID), seen


@pytest.mark.parametrize("family", sorted(INVALID))
def test_invalid_mutation_through_the_command_line_exits_2_with_one_line(family, files):
    @settings(FUZZ, max_examples=1)
    @given(invalid_mutations(family))
    def check(mutation):
        _, data, locations, words = mutation
        path = files / f"cli_{family}.yaml"
        if isinstance(data, (str, bytes)):
            path.write_bytes(data if isinstance(data, bytes) else data.encode())
        else:
            path.write_text(yaml.safe_dump(data, sort_keys=False))
        commands = [["validate"]] + ([["run", "--backend", "direct"]] if family in ("bad_value", "unconnected") else [])
        for command in commands:
            child = subprocess.run([sys.executable, "-m", "ginscal", command[0], path.name, *command[1:]],
                                   capture_output=True, text=True, timeout=60, cwd=files)
            assert child.returncode == 2, (command, child.stdout, child.stderr)
            lines = child.stderr.splitlines()
            assert len(lines) == 1 and lines[0].startswith("ginscal: error: "), child.stderr
            check_refused(lines[0].removeprefix("ginscal: error: ").replace(path.name, SOURCE, 1), locations, words)
        assert not (files / "out").exists()

    check()


# --------------------------------------------------------------------------- valid mutations

@lru_cache(maxsize=1)
def base_run():
    return run_scenario(scenario_from_dict(copy.deepcopy(BASE), source=SOURCE), "direct")


def by_column(result) -> dict[str, bytes]:
    return {c: result.column(c).tobytes() for c in result.columns}


OTHER_UNITS = {si: [u for u, d in DISPLAY_UNITS.items() if d.si == si] for si in {d.si for d in DISPLAY_UNITS.values()}}


def v_equivalent_unit(draw, data):
    path = draw(st.sampled_from(quantity_leaves(data)))
    unit, _ = variable_of(data, path)
    value = parse_quantity(get(data, path), unit)
    choice = draw(st.sampled_from(OTHER_UNITS.get(unit, []) + ["SI number", "SI string"]))
    put(data, path, value if choice == "SI number" else repr(value) if choice == "SI string"
        else format_quantity(value, choice))
    return data, True


def v_reorder(draw, data):
    names = draw(st.permutations(sorted(data["instances"])))
    data["instances"] = {name: data["instances"][name] for name in names}
    data["connections"] = draw(st.permutations(data["connections"]))
    for item in data["connections"]:
        item["to"] = draw(st.permutations(item["to"]))
        item["variables"] = dict(draw(st.permutations(list(item["variables"].items()))))
    return data, True


def v_split_groups(draw, data):
    out = []
    for item in data["connections"]:
        if draw(st.booleans()):
            out += [f"{item['from']}.{o} -> {t}.{i}" for t in item["to"] for o, i in item["variables"].items()]
        else:
            out.append(item)
    data["connections"] = out
    return data, True


def v_yaml_style(draw, data):
    """Another YAML layout of the same document (keys in the same order: ``random.normal``'s order is
    the order of the draws, docs/design.md §6)."""
    style = draw(st.sampled_from([True, False, None]))
    text = yaml.safe_dump(data, default_flow_style=style, sort_keys=False, width=draw(st.sampled_from([40, 200])))
    return "# a comment\n" + text, True


def v_value_in_range(draw, data):
    path, value = draw(st.sampled_from([
        (("parameters", "latitude0"), st.floats(-80, 80).map(lambda x: f"{x!r} deg")),
        (("parameters", "longitude0"), st.floats(-180, 180).map(lambda x: f"{x!r} deg")),
        (("parameters", "height0"), st.floats(-100, 3000).map(lambda x: f"{x!r} m")),
        (("parameters", "v0_north"), st.floats(-3000, 3000).map(lambda x: f"{x!r} ft/s")),
        (("parameters", "v0_east"), st.floats(-3000, 3000)),
        (("parameters", "velocity_quantum"), st.floats(1e-3, 0.3).map(lambda x: f"{x!r} ft/s")),  # estimators: > 0
        (("instances", "case1", "parameters", "case"), st.sampled_from([1, 2, 3])),
        (("random", "seed"), st.integers(0, 2**40)),
        (("random", "normal", "gins.accel_bias_x"), st.floats(0, 300).map(lambda x: f"{x!r} ug")),
    ]))
    put(data, path, draw(value))
    return data, False


def v_drop_optional(draw, data):
    for key in draw(st.lists(st.sampled_from(["description", "random", "seeds"]), min_size=1, unique=True)):
        if key == "seeds":
            data.get("random", {}).pop("seeds", None)
        else:
            data.pop(key, None)
    return data, False


VALID = {f.__name__.removeprefix("v_"): f for f in (
    v_equivalent_unit, v_reorder, v_split_groups, v_yaml_style, v_value_in_range, v_drop_optional)}


@st.composite
def valid_mutations(draw):
    family = draw(st.sampled_from(sorted(VALID)))
    return (family, *VALID[family](draw, copy.deepcopy(BASE)))


def test_valid_mutations_load_and_run_and_equivalent_ones_change_nothing(tmp_path_factory):
    folder = tmp_path_factory.mktemp("valid")
    base = scenario_from_dict(copy.deepcopy(BASE), source=SOURCE)
    seen = Counter()

    @settings(FUZZ, max_examples=VALID_EXAMPLES)
    @given(valid_mutations())
    def check(mutation):
        family, data, equivalent = mutation
        seen[family] += 1
        if isinstance(data, str):
            (folder / SOURCE).write_text(data)
            scenario = load_scenario(folder / SOURCE)
        else:
            scenario = scenario_from_dict(data, source=SOURCE)
        assert scenario.warnings == ()
        result = run_scenario(scenario, "direct")
        assert result.ok, result.status
        analysis = [i for i, c in enumerate(result.columns) if scenario.instances[c.partition(".")[0]].is_analysis]
        assert len(result.time) == 4 and np.isfinite(np.delete(result.values, analysis, axis=1)).all()
        assert np.isfinite(result.values[-1]).all()  # an analysis's result: the last row
        if equivalent:
            assert scenario.resolved_parameters(0) == base.resolved_parameters(0)
            assert by_column(result) == by_column(base_run())

    check()
    assert set(seen) == set(VALID), seen
