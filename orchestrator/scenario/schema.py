"""The structure of a scenario file, checked with pydantic: keys, types, required fields.

Unknown keys are refused everywhere; :func:`pydantic_message` turns the first
problem into one line ``FILE: FIELD.PATH: what is wrong``, proposing the key a
misspelt one was meant to be.
"""
from __future__ import annotations

import difflib
from typing import Any

import pydantic
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from .quantities import shown
from .spec import ScenarioError
from .yaml_data import field_path


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)


class Time(_Strict):
    start: Any
    stop: Any
    step: Any


class Instance(_Strict):
    model: str | None = None
    fmu: str | None = None
    parameters: dict[str, Any] = {}

    @model_validator(mode="after")
    def _one_kind(self):
        if (self.model is None) == (self.fmu is None):
            raise ValueError("give exactly one of 'model' and 'fmu'")
        return self


class Group(_Strict):
    source: str = Field(alias="from")
    to: list[str] = Field(min_length=1)
    variables: dict[str, str] = Field(min_length=1)

    @field_validator("to", mode="before")
    @classmethod
    def _one_target(cls, value):
        return [value] if isinstance(value, str) else value


class Random(_Strict):
    seed: int = Field(ge=0)
    normal: dict[str, Any] = {}
    seeds: list[str] = []
    uniform: dict[str, Any] = {}
    fixed: dict[str, Any] = {}


class Sweep(_Strict):
    """``sweep:``: scenario paths → lists of values, as a cartesian product and/or zipped lists."""

    product: dict[str, list[Any]] = {}
    zip: dict[str, list[Any]] = {}

    @model_validator(mode="after")
    def _some_axis(self):
        if not self.product and not self.zip:
            raise ValueError("give 'product' or 'zip' (scenario paths -> lists of values)")
        return self


class MonteCarlo(_Strict):
    runs: int = Field(ge=1)
    record_every: Any = None


class File(_Strict):
    name: str = Field(pattern=r"^[A-Za-z0-9_-]+$")
    description: str | None = None
    time: Time
    parameters: dict[str, Any] = {}
    instances: dict[str, Instance] = Field(min_length=1)
    connections: list[Any] = []
    random: Random | None = None
    monte_carlo: MonteCarlo | None = None
    sweep: Sweep | None = None


def _keys_of(loc: list, group: bool) -> list[str]:
    """The keys allowed in the mapping that holds ``loc[-1]`` (a connection group's if ``group``)."""
    model = (Group if group else File if len(loc) == 1 else Time if loc[0] == "time"
             else Random if loc[0] == "random" else MonteCarlo if loc[0] == "monte_carlo"
             else Sweep if loc[0] == "sweep"
             else Instance if loc[0] == "instances" and len(loc) == 3 else None)
    return [] if model is None else [f.alias or name for name, f in model.model_fields.items()]


def pydantic_message(source: str, error: pydantic.ValidationError, *prefix) -> ScenarioError:
    """The one line for a pydantic error: its first problem, or a misspelt key in place of the one it misses."""
    errors = error.errors()
    missing = {tuple(e["loc"]) for e in errors if e["type"] == "missing"}
    first, hint = errors[0], None
    for e in errors:  # a misspelt key says more than the required key it leaves missing
        loc = tuple(e["loc"])
        if e["type"] == "extra_forbidden" and loc and isinstance(loc[-1], str):
            close = difflib.get_close_matches(loc[-1], _keys_of(list(loc), bool(prefix)), 1)
            if close and (e is errors[0] or loc[:-1] + (close[0],) in missing):
                first, hint = e, close[0]
                break
    loc = list(first["loc"])
    message = {"extra_forbidden": "unknown key", "missing": "required field missing"}.get(
        first["type"], first["msg"].removeprefix("Value error, "))
    if hint:
        message += f" (did you mean {hint!r}?)"
    if loc and loc[-1] == "[key]":  # a mapping key of the wrong type
        loc.pop()
        message = f"key {shown(loc[-1])} must be a string" if loc else "keys must be strings"
    elif first["type"] not in ("extra_forbidden", "missing") and "input" in first:
        message += f" (got {shown(first['input'])})"
    more = error.error_count() - 1
    if more:
        message += f" (and {more} more problem{'s' if more > 1 else ''})"
    return ScenarioError(f"{source}: {field_path(*prefix, *loc)}: {message}")
