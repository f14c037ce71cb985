"""Goodness of fit of every estimate of a run: does the record fit the scenario's model? (docs/design.md §4a)

Two statistics, each tested against its 99.9 % interval (:data:`LEVEL`):

- the batch estimator's MAP cost at θ̂ (``cost``: the whitened residuals'
  squares plus the prior term θ̂ᵀP_θ⁻¹θ̂). Its degrees of freedom are the
  scalar measurements, m·(N+1) (m = 4 measured outputs, N+1 samples), plus the
  p = 11 prior pseudo-measurements, minus the p estimated parameters: m·(N+1).
- each filter's NIS summed over its updates (``nis``, one update per step
  after the first): a χ² of m·N degrees of freedom when the filter's model fits.

The measurement noise of the model is uniform quantization noise of width q
(R = q²/12 per channel, docs/design.md §4.1), not Gaussian. A whitened
uniform residual w has E[w²] = 1 but Var[w²] = E[w⁴] − 1 = 9/5 − 1 = 4/5,
not the Gaussian 2. The batch cost at θ̂ is made of these residuals alone (the
parameter error takes p of m·(N+1) degrees of freedom): its distribution is
that of a sum of d = dof squared whitened uniforms, mean d, variance 0.8·d,
and the test uses the χ² with the same two moments (Welch–Satterthwaite):
cost ≈ c·χ²(ν), c = 0.4, ν = 2.5·d. The χ²(d) interval would be 1.6 times
too wide (a false-alarm rate of ~1e-7 instead of 1e-3, a test blind to a
10 % excess of noise). A filter's innovation is the prediction error
(Gaussian when θ is drawn from the Gaussian prior) plus the uniform noise,
its squares' variance between 0.8 and 2 per scalar: the χ²(m·N) interval,
the wider, is used. With process noise (``gyro_random_walk``,
``accel_random_walk``, ``gyro_bias_instability`` or ``accel_bias_instability``
> 0) the batch estimator is the iterated smoother (docs/design.md §4c), whose
cost J also holds the noise path's terms; at the MAP of a linear-Gaussian
model J is a sum of the squared normalized innovations of its forward
filter, m·(N+1) of them (the prior pseudo-measurements of every control —
θ, b_0, each w_k — cancel its unknowns), so its degrees of freedom are the
same m·(N+1); an innovation is the uniform noise plus a Gaussian prediction
error, so the wider χ²(m·(N+1)) interval is used, as for the filters.

Verdict of the run: the record fits the scenario's model when at least one
estimator's statistic is inside its interval (an estimator whose statistic
is outside while another's is inside has a model that does not hold for this
test — cases 1 and 2 linearize about the true trajectory, which a 1500 ft/s
injection leaves far behind — and its row says so); it does not fit when
none is (a batch that did not converge counts as not fitting).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .recording import Recording

LEVEL = 0.999
"""The probability of the interval: a good record is refused once in 1000 by one test."""
UNIFORM_SQUARE_VARIANCE = 0.8
"""Var[w²] of a whitened uniform w (E[w⁴] = 9/5 for w uniform on [−√3, √3])."""
PROCESS_NOISE = ("gyro_random_walk", "accel_random_walk", "gyro_bias_instability", "accel_bias_instability")
"""The batch estimator's parameters that make it the iterated smoother when > 0 (docs/design.md §4c)."""
CAUSES = ("the sign or unit of a column, the quantization mode, the noise levels, the site or the injection")
"""What makes a record not fit, most likely first (the message's tail)."""


@dataclass(frozen=True)
class Fit:
    """The goodness of fit of one estimator.

    Attributes
    ----------
    instance, model : the estimator.
    statistic : "cost" (batch MAP cost) or "NIS" (sum of a filter's NIS).
    value : the statistic; dof : its degrees of freedom; normalized = value / dof.
    low, high : the 99.9 % interval of ``normalized``; None when not tested (``note`` says why).
    converged : the batch estimator converged (None for a filter).
    iterations : the batch estimator's iterations (None for a filter).
    noise : "uniform" (the moment-matched χ² of squared uniforms) or "gaussian" (χ²(dof)).
    """

    instance: str
    model: str
    statistic: str
    value: float
    dof: int
    low: float | None
    high: float | None
    converged: bool | None = None
    iterations: int | None = None
    noise: str = "gaussian"
    note: str = ""

    @property
    def normalized(self) -> float:
        return self.value / self.dof if self.dof > 0 else math.nan

    @property
    def tested(self) -> bool:
        return self.low is not None

    @property
    def ok(self) -> bool:
        """Inside the interval (and converged); True when not tested."""
        if self.converged is False:
            return False
        if not self.tested:
            return True
        return bool(self.low <= self.normalized <= self.high)

    @property
    def half_width(self) -> float:
        """Y of "1 ± Y": the larger distance of the interval's ends from 1."""
        return max(1.0 - self.low, self.high - 1.0) if self.tested else math.nan

    @property
    def verdict(self) -> str:
        if self.converged is False:
            return "not converged"
        if not self.tested:
            return "not tested"
        return "fits" if self.ok else "misfit"

    def line(self) -> str:
        """``normalized cost X (expected 1 ± Y)`` or ``the batch estimator did not converge ...``."""
        if self.converged is False:
            return (f"the batch estimator {self.instance} did not converge in {self.iterations} iterations "
                    f"(normalized cost {self.normalized:.4g})")
        name = "normalized cost" if self.statistic == "cost" else f"normalized NIS of {self.instance}"
        return f"{name} {self.normalized:.4g} (expected 1 ± {self.half_width:.2g})"


def interval(dof: int, noise: str, level: float = LEVEL) -> tuple[float, float]:
    """The ``level`` two-sided interval of statistic/dof: χ²(dof)/dof, or c·χ²(ν)/dof for squared uniforms."""
    from scipy.stats import chi2

    tail = (1.0 - level) / 2.0
    if noise == "uniform":
        c = UNIFORM_SQUARE_VARIANCE / 2.0
        nu = dof / c
    else:
        c, nu = 1.0, float(dof)
    return float(c * chi2.ppf(tail, nu) / dof), float(c * chi2.ppf(1.0 - tail, nu) / dof)


def _measured(scenario, instance: str) -> int:
    """How many measured outputs feed the estimator (its ``gins_*`` inputs)."""
    return sum(1 for c in scenario.connections if c.target == instance and c.input.startswith("gins_"))


def fits(result: Recording) -> list[Fit]:
    """The :class:`Fit` of every estimator of a whole run (one with outputs ``cost`` and ``converged``, or ``nis``)."""
    s = result.scenario
    if s is None or len(result.time) < 2 or not result.ok:
        return []
    failed = {f.instance for f in result.failures}
    rows = len(result.time)
    out = []
    for name, spec in s.instances.items():
        outputs = {v.name for v in spec.interface.recorded_outputs}
        m = _measured(s, name)
        if name in failed or m == 0:
            continue
        p = result.parameters.get(name, {})
        if {"cost", "converged"} <= outputs and f"{name}.cost" in result.columns:
            value = float(result.column(f"{name}.cost")[-1])
            dof = m * rows
            noisy = [n for n in PROCESS_NOISE if float(p.get(n, 0.0) or 0.0) > 0.0]
            converged = bool(result.column(f"{name}.converged")[-1] == 1.0)
            iterations = int(result.column(f"{name}.iterations")[-1]) if f"{name}.iterations" in result.columns \
                else None
            noise = "gaussian" if noisy else "uniform"
            low, high = interval(dof, noise)
            out.append(Fit(name, spec.model, "cost", value, dof, low, high, converged, iterations, noise))
        elif "nis" in outputs and f"{name}.nis" in result.columns:
            nis = result.column(f"{name}.nis")
            value = float(np.sum(nis[1:]))
            dof = m * (rows - 1)
            low, high = interval(dof, "gaussian")
            out.append(Fit(name, spec.model, "NIS", value, dof, low, high))
    return out


def misfit(found: list[Fit]) -> Fit | None:
    """The fit the run's verdict names when the record does not fit (None: it fits, or nothing was tested).

    None when some tested estimator fits; else the batch estimator's (the first), or the filter whose
    statistic is nearest its interval.
    """
    decisive = [f for f in found if f.tested or f.converged is False]
    if not decisive or any(f.ok and f.tested for f in decisive):
        return None
    batch = [f for f in decisive if f.statistic == "cost"]
    if batch:
        return batch[0]
    return min(decisive, key=lambda f: abs(math.log(f.normalized)) if f.normalized > 0 else math.inf)


def misfit_message(source: str, fit: Fit) -> str:
    """The one line of a record or run that does not fit, or whose batch estimator did not converge."""
    if fit.converged is False:
        return (f"{source}: {fit.line()}, so its estimates are not the solution; allow more iterations "
                f"(max_iterations) or check the record: {CAUSES}")
    return f"{source} does not fit the scenario's model: {fit.line()}; likely causes, in order: {CAUSES}"


def fit_rows(found: list[Fit]) -> list[dict]:
    """The fits as JSON-able rows (summary.json ``fit``)."""
    return [{"instance": f.instance, "model": f.model, "statistic": f.statistic, "value": f.value, "dof": f.dof,
             "normalized": f.normalized, "interval": None if not f.tested else [f.low, f.high],
             "level": LEVEL, "noise": f.noise, "converged": f.converged, "iterations": f.iterations,
             "verdict": f.verdict, **({"note": f.note} if f.note else {})} for f in found]


def judge(result: Recording, source: str) -> Fit | None:
    """Test the fit of a whole run in place: ``result.fits`` set; when the record does not fit, its status
    ``misfit`` and its failure the one line (:func:`misfit_message`, naming ``source``). Returns the deciding
    :class:`Fit`, or None when the run fits (or was not whole: nothing to test)."""
    from .recording import Failure

    found = fits(result)
    result.fits = tuple(found)
    bad = misfit(found)
    if bad is not None:
        result.status = "misfit"
        result.failure = Failure(bad.instance, float(result.time[-1]), misfit_message(source, bad))
    return bad
