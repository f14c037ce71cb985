"""Seeded random parameters of a scenario's runs (docs/design.md §6).

Run ``k`` of a scenario whose ``random`` section has base seed ``s`` draws
from ``numpy.random.default_rng(SeedSequence(s, spawn_key=(k,)))``, which is
the generator of ``SeedSequence(s).spawn(N)[k]`` for any ``N > k``: the same
run index always gives the same draws, however many runs there are. From it,
in this order: one standard normal per ``normal`` entry (in the order listed)
times its 1σ (plus its mean, when it has one), then one integer in
[0, 2³¹ − 1) per ``seeds`` entry, then one uniform number in [low, high) per
``uniform`` entry. ``fixed`` entries draw nothing: their value is recorded
with the drawn ones. Entries added after the first two kinds leave the
draws of those unchanged, bit for bit.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SEED_BOUND = 2**31 - 1
"""Drawn integer seeds are in [0, SEED_BOUND)."""

ParameterKey = tuple[str, str]
"""(instance name, parameter name)."""


@dataclass(frozen=True)
class RandomSpec:
    """The resolved ``random`` section of a scenario.

    Attributes
    ----------
    seed : base seed (≥ 0).
    normal : ((instance, parameter), σ [SI]) in file order; the draw is N(mean, σ²).
    seeds : (instance, parameter) of Integer parameters drawn as seeds, in file order.
    means : (instance, parameter) → mean [SI] of the ``normal`` entries that have one (else 0).
    uniform : ((instance, parameter), low, high [SI]) in file order; the draw is U[low, high).
    fixed : ((instance, parameter), value [SI]): the same value in every run, recorded as drawn.
    """

    seed: int
    normal: tuple[tuple[ParameterKey, float], ...] = ()
    seeds: tuple[ParameterKey, ...] = ()
    means: tuple[tuple[ParameterKey, float], ...] = ()
    uniform: tuple[tuple[ParameterKey, float, float], ...] = ()
    fixed: tuple[tuple[ParameterKey, float], ...] = ()

    @property
    def sigmas(self) -> np.ndarray:
        """The 1σ of the ``normal`` entries [SI], shape (len(normal),)."""
        return np.array([sigma for _, sigma in self.normal], dtype=float)

    def describe(self, key: ParameterKey) -> str:
        """How ``key`` is drawn, for the resolved scenario: ``"1-sigma 0.1"``, ``"uniform in [a, b]"``, ..."""
        means = dict(self.means)
        for k, sigma in self.normal:
            if k == key:
                return (f"mean {means[key]!r}, " if key in means else "") + f"1-sigma {sigma!r}"
        for k, low, high in self.uniform:
            if k == key:
                return f"uniform in [{low!r}, {high!r})"
        return "fixed" if key in dict(self.fixed) else "seed"


def run_generator(seed: int, run_index: int) -> np.random.Generator:
    """The generator of run ``run_index``: ``SeedSequence(seed, spawn_key=(run_index,))``."""
    if run_index < 0:
        raise ValueError(f"run index must be >= 0, got {run_index}")
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(run_index,)))


def draw_parameters(spec: RandomSpec, run_index: int) -> dict[ParameterKey, float | int]:
    """The parameter values drawn for run ``run_index`` (pure function of its inputs).

    Returns
    -------
    dict
        (instance, parameter) → value: float [SI] for ``normal`` entries,
        int for ``seeds`` entries, in draw order.
    """
    rng = run_generator(spec.seed, run_index)
    normal = rng.standard_normal(len(spec.normal)) * spec.sigmas
    seeds = rng.integers(0, SEED_BOUND, len(spec.seeds))
    means = dict(spec.means)
    drawn: dict[ParameterKey, float | int] = {
        key: float(value) + means[key] if key in means else float(value)
        for (key, _), value in zip(spec.normal, normal)}
    drawn.update({key: int(value) for key, value in zip(spec.seeds, seeds)})
    if spec.uniform:
        uniform = rng.uniform([low for _, low, _ in spec.uniform], [high for _, _, high in spec.uniform])
        drawn.update({key: float(value) for (key, _, _), value in zip(spec.uniform, uniform)})
    drawn.update({key: float(value) for key, value in spec.fixed})
    return drawn
