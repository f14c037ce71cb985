"""The (posterior) Cramér–Rao bound of a scenario's test: for ``ginscal observability`` and the Monte Carlo summary.

Which test is bounded is read from the scenario, as the estimates table pairs
them (:func:`ginscal.orchestrator.results.estimates.estimates`): an instance
*estimates* a parameter ``NAME`` of a *source* instance when it has the
output pair ``est_NAME`` / ``sigma_NAME`` and is fed by the source, which has
a parameter ``NAME``. For each distinct source and set of priors (the
estimator's parameters ``prior_NAME``), the source's resolved parameters go
once to :func:`ginscal.components.estimation.calibration_bound.report_for`, which
rebuilds the test from them with every noise of the source (docs/design.md §4b,
§4c); nothing here knows what the parameters mean. The parameters are those of run 0: the bound is taken at
θ = 0, so the drawn sensor errors do not enter it.

The Monte Carlo summary (:mod:`.summary`) gets, per estimator and parameter,
the Bayesian CRB σ at the recorded times (:func:`crb_curves`) and at the end
the columns ``crb_sigma``, ``crb_over_prior``, ``rms_over_crb``
(:func:`with_crb`). The bound of the samples up to t is used at t; the
filters' row at t uses the samples before t (docs/design.md §5), so for them
RMS/CRB is conservative by one sample.
"""
from __future__ import annotations

import dataclasses
import math
import warnings
from dataclasses import dataclass
from typing import Callable

import numpy as np

from ...components.estimation.calibration_bound import CalibrationBound, report_for
from ...components.units import DISPLAY_UNITS
from ..scenario import Scenario

PRIOR_PREFIX = "prior_"
"""An estimator's parameter ``prior_NAME`` is its prior σ of ``NAME`` [SI]."""


@dataclass(frozen=True)
class Estimator:
    """An instance estimating parameters of another: its source and its priors [SI]."""

    instance: str
    source: str
    parameters: tuple[str, ...]
    prior: dict[str, float]


def estimators(scenario: Scenario) -> list[Estimator]:
    """Every estimating instance of the scenario, in scenario order, with its first source (scenario order)."""
    resolved = scenario.resolved_parameters(0)
    found = []
    for name, spec in scenario.instances.items():
        feeders = {c.source for c in scenario.connections if c.target == name}
        outputs = [v.name for v in spec.interface.recorded_outputs]
        estimated = [o.removeprefix("est_") for o in outputs if o.startswith("est_")
                     and f"sigma_{o.removeprefix('est_')}" in outputs]
        for source in (n for n in scenario.instances if n in feeders):
            declared = scenario.instances[source].interface.by_name
            mine = tuple(p for p in estimated if p in declared and declared[p].causality == "parameter")
            if mine:
                prior = {k.removeprefix(PRIOR_PREFIX): float(v) for k, v in resolved[name].items()
                         if k.startswith(PRIOR_PREFIX)}
                found.append(Estimator(name, source, mine, prior))
                break
    return found


@dataclass(frozen=True)
class SourceBound:
    """The bound of one source's test under one set of priors, and the estimators it applies to."""

    source: str
    model: str
    estimators: tuple[str, ...]
    parameters: tuple[str, ...]
    """the parameters the estimators estimate (the bound covers every sensor error of the model)"""
    bound: CalibrationBound


def scenario_bounds(scenario: Scenario, progress: Callable[[float, str], None] | None = None,
                    budget: bool = False) -> list[SourceBound]:
    """One :class:`SourceBound` per distinct (source, priors) of :func:`estimators`, each with its error
    budget when ``budget`` (:func:`~ginscal.components.estimation.calibration_bound.report_for`).

    Raises
    ------
    ValueError
        naming the source instance and its model, when the bound cannot be computed for it.
    """
    groups: dict[tuple, list[Estimator]] = {}
    for e in estimators(scenario):
        groups.setdefault((e.source, tuple(sorted(e.prior.items()))), []).append(e)
    resolved = scenario.resolved_parameters(0)
    out = []
    for (source, prior), mine in groups.items():
        model = scenario.instances[source].model
        try:
            bound = report_for(resolved[source], scenario.start, scenario.stop, scenario.step, dict(prior), progress, budget)
        except ValueError as error:
            raise ValueError(f"instance {source} (model {model}): {error}") from None
        names = tuple(dict.fromkeys(p for e in mine for p in e.parameters))
        out.append(SourceBound(source, model, tuple(e.instance for e in mine), names, bound))
    return out


def crb_curves(scenario: Scenario, times: np.ndarray) -> dict[tuple[str, str], np.ndarray]:
    """(estimator, parameter) → Bayesian CRB σ [SI] at ``times`` (T,) of the scenario's grid.

    Empty, with a one-line warning, when the scenario's bound cannot be computed.
    """
    try:
        bounds = scenario_bounds(scenario)
    except ValueError as error:
        warnings.warn(f"no Cramér–Rao bound in the summary: {error}", RuntimeWarning, stacklevel=2)
        return {}
    index = np.rint((np.asarray(times, dtype=float) - scenario.start) / scenario.step).astype(int)
    curves = {}
    for b in bounds:
        report = b.bound.report
        for instance in b.estimators:
            for parameter in b.parameters:
                if parameter in report.names:
                    curves[instance, parameter] = report.sigma_t[index, report.names.index(parameter)]
    return curves


def with_crb(rows: list, crb: dict[tuple[str, str], np.ndarray]) -> list:
    """Summary rows with ``crb_sigma`` (display unit), ``crb_over_prior`` and ``rms_over_crb`` at the end."""
    out = []
    for r in rows:
        sigma = crb.get((r.pair.instance, r.pair.parameter))
        if sigma is None:
            out.append(r)
            continue
        c = float(sigma[-1]) / DISPLAY_UNITS[r.pair.unit].factor
        out.append(dataclasses.replace(r, crb_sigma=c, crb_over_prior=c / r.prior_sigma if r.prior_sigma else math.nan,
                                       rms_over_crb=r.rms_error / c))
    return out
