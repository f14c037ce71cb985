"""YAML files as plain data: what a scenario file may hold, checked before anything is built.

A file is read with PyYAML's safe loader, but composed first and checked
node by node, so that every refusal can name the field it is in:

- only the tags of plain data are allowed (mappings, sequences, strings,
  numbers, booleans, null, timestamps, binary, sets): ``!!python/object…``
  or any application tag is an error, and nothing is constructed or run;
- a key given twice in one mapping is an error (YAML would silently keep
  the last one); ``<<: *anchor`` merges stay allowed, and keys written
  next to a merge override it as YAML says;
- aliases are checked once per node, so recursive or exponentially
  repeated aliases neither loop nor explode;
- files larger than :data:`MAX_FILE_BYTES`, not UTF-8, or nested too
  deeply for the parser are refused.

Every refusal is a :class:`YamlDataError` of one line, ``WHERE: what``, where
WHERE is a field path (:func:`field_path`), ``line L, column C`` for YAML
syntax, or ``(top level)``.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

MAX_FILE_BYTES = 8 * 2**20
"""Largest file read (the paper's scenario is 2.5 kB): a guard against being fed something else."""

_DATA_TAGS = frozenset(tag for tag in yaml.SafeLoader.yaml_constructors if tag is not None)
"""The tags of plain data: what the safe loader builds (no objects)."""
_MERGE = "tag:yaml.org,2002:merge"


class YamlDataError(ValueError):
    """A file that is not plain YAML data; the message is one line, ``WHERE: what``."""


def field_path(*parts) -> str:
    """``("instances", "gins", "parameters")`` → ``instances.gins.parameters``; ints as ``[i]``."""
    text = ""
    for part in parts:
        text += f"[{part}]" if isinstance(part, int) else (f".{part}" if text else str(part))
    return text or "(top level)"


def _where(mark) -> str:
    return f"line {mark.line + 1}, column {mark.column + 1}"


def _check_node(node, path: tuple, seen: set) -> None:
    """Refuse non-data tags and duplicate keys anywhere under ``node`` (each node once)."""
    if id(node) in seen:  # an alias: already checked (also stops recursive aliases)
        return
    seen.add(id(node))
    if node.tag not in _DATA_TAGS:
        tag = node.tag.replace("tag:yaml.org,2002:", "!!")
        raise YamlDataError(f"{field_path(*path)}: tag {tag!r} is not allowed: scenario files are plain "
                            f"data ({_where(node.start_mark)})")
    if isinstance(node, yaml.MappingNode):
        keys: dict[str, Any] = {}
        for key, value in node.value:
            if key.tag == _MERGE:  # '<<: *anchor': the merged mapping(s) are checked where they are
                _check_node(value, path, seen)
                continue
            _check_node(key, path, seen)
            name = key.value if isinstance(key, yaml.ScalarNode) else "?"
            if name in keys and name != "?":
                raise YamlDataError(f"{field_path(*path, name)}: key given twice "
                                    f"({_where(keys[name].start_mark)} and {_where(key.start_mark)})")
            keys[name] = key
            _check_node(value, path + (name,), seen)
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            _check_node(item, path + (i,), seen)


def read_yaml(text: str) -> Any:
    """Parse ``text`` as plain YAML data. Raises :class:`YamlDataError`."""
    loader = yaml.SafeLoader(text)
    try:
        node = loader.get_single_node()
        if node is None:
            raise YamlDataError("(top level): the file is empty")
        _check_node(node, (), set())
        return loader.construct_document(node)
    except YamlDataError:
        raise
    except yaml.YAMLError as error:
        mark = getattr(error, "problem_mark", None)
        where = _where(mark) if mark else "(top level)"
        what = getattr(error, "problem", None) or str(error)
        raise YamlDataError(f"{where}: invalid YAML: {' '.join(str(what).split())}") from None
    except RecursionError:
        raise YamlDataError("(top level): invalid YAML: nested too deeply") from None
    except (ValueError, TypeError, OverflowError) as error:  # e.g. a timestamp 2024-13-45
        raise YamlDataError(f"(top level): invalid YAML value: {' '.join(str(error).split())}") from None
    finally:
        loader.dispose()


def read_yaml_file(path: Path) -> Any:
    """Read ``path`` as plain YAML data. Raises :class:`YamlDataError`."""
    try:
        size = path.stat().st_size
        if size > MAX_FILE_BYTES:
            raise YamlDataError(f"(top level): {size} bytes is too large for a scenario file "
                                f"(at most {MAX_FILE_BYTES})")
        raw = path.read_bytes()
    except OSError as error:
        raise YamlDataError(f"(top level): cannot read: {error.strerror or error}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as error:
        raise YamlDataError(f"(top level): not UTF-8 text (byte {error.start} is {raw[error.start]:#04x})") from None
    return read_yaml(text)
