"""The data-independent gain sequence of the linear calibration filters, cases 1 and 2 (docs/design.md §4.5).

Cases 1 and 2 linearize about the true-model trajectory: Φ_k and Q_k (from
the reference inputs at t_k and h), S_k = P_k[:4, :4] + R,
K_k = P_k Hᵀ S_k⁻¹ and the covariance P_k do not depend on the GINS data,
only on the reference inputs, the step and the parameters (prior, R, Q, the
site). A :class:`GainSequence` computes them once, by the filter's own step
(:func:`~.filters.filter_step`, compiled, on a zero state and a zero measurement: its
covariance path is the one every run takes), and keeps S_k, K_k, Φ_k and the
P-dependent outputs (σ, correlations) in preallocated arrays. :func:`simulate`
then runs only the data-dependent part of each step,

    ν_k = z_k − x[:4],  x ← x + K_k ν_k,  NIS_k = ν_kᵀ S_k⁻¹ ν_k,  x[:n] ← Φ_k x,  x_b ← a x_b,

with the operations of :func:`~.kalman.joseph_form` and
:func:`~.filters.filter_step` in their order, compiled as they are, so the
estimates, innovations, NIS, σ and correlations are those of the stepped
filter bit for bit.

The sequence lives in the ``memo`` that the caller of
:meth:`~.variables.Model.simulate` keeps for one instance (the record
backend keeps one per instance across the runs of a batch): nothing is
shared between instances or kept by the process. Every use first compares,
step by step, the reference inputs (every ``ref_*`` input) and h with those
the sequence was computed with; from the first step that differs the
sequence is recomputed (from the last checkpoint of P, kept every
:data:`CHECKPOINT` steps). Whatever the stepped filter would refuse (a
defect of P, S not positive definite, a non-finite measurement or estimate)
makes :func:`simulate` run the stepped filter instead, which raises as it does.
"""
from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

from .. import compiled
from ..compiled import Array
from ..linalg import matmul, spd_solve
from ..variables import Model, raise_if_interrupted
from .filters import (
    MEASUREMENT_NOT_FINITE,
    STATE_NOT_FINITE,
    FilterConfig,
    OutputSlots,
    filter_step,
    linear_transition,
    measurement,
    reference_of,
)

CHECKPOINT = 64
"""Steps between two kept covariances P_k (the restart points of a recomputation)."""
SEQUENCE_KEY = "gain_sequence"
"""The key of the :class:`GainSequence` in the ``memo`` of :meth:`~.variables.Model.simulate`."""


class SequenceArrays(NamedTuple):
    """The kept arrays of a :class:`GainSequence` as :func:`state_updates` takes them (steps k < its length).

    Attributes
    ----------
    gain : (≥ steps, N, 4) K_k; s : (≥ steps, 4, 4) S_k; phi : (≥ steps, n, N) Φ_k top rows.
    """

    gain: Array
    s: Array
    phi: Array


@compiled.jitable
def covariance_step(config: FilterConfig, u: Array, p: Array, f: Array, gain: Array, s: Array, phi: Array) -> int:
    """One step of the covariance path: S_k, K_k, Φ_k written, P ← P_{k+1} (docs/design.md §4).

    Parameters
    ----------
    config : the filter's :class:`~.filters.FilterConfig` (case 1 or 2).
    u : (15,) inputs at t_k whose GINS inputs equal the reference ones (z = 0).
    p : (N, N) P_k before the update at t_k, replaced by the propagated, symmetrized P_{k+1}.
    f : (N, N) work array of F.
    gain : (N, 4) K_k; s : (4, 4) S_k; phi : (n, N) Φ_k top rows (with the Gauss–Markov columns): written.

    Returns
    -------
    The status of :func:`~.filters.filter_step` (0: healthy).

    Raises
    ------
    numpy.linalg.LinAlgError
        S not positive definite.
    """
    r = config.r
    m = r.shape[0]
    s[:] = p[:m, :m] + r
    gain[:] = spd_solve(s, np.ascontiguousarray(p[:m])).T
    phi[:] = linear_transition(config, reference_of(config.site, u), f)
    status, _ = filter_step(config, u, np.zeros(p.shape[0]), p, f, np.zeros(m))
    return status


def state_updates(config: FilterConfig, u: Array, x: Array, arrays: SequenceArrays, est: Array, innovation: Array,
                  nis: Array) -> tuple[int, int]:
    """The data-dependent part of the steps k = 0 … len(nis) − 1 (module docstring).

    Parameters
    ----------
    config : the filter's :class:`~.filters.FilterConfig` (its ``z_mean`` and ``gm_decay``).
    u : (≥ steps, 15) inputs at each t_k; x : (N,) state at t_0, advanced in place.
    arrays : the :class:`SequenceArrays` (``gain``, ``s``, ``phi`` of each step).
    est : (steps, N) x after step k; innovation : (steps, 4) ν_k; nis : (steps,) NIS_k: written.

    Returns
    -------
    (status, k): 0 and the number of steps, or :data:`~.filters.MEASUREMENT_NOT_FINITE` /
    :data:`~.filters.STATE_NOT_FINITE` and the step where it was found.
    """
    for k in range(nis.shape[0]):
        status, nis[k] = state_update(measurement(u[k]) - config.z_mean, x, arrays.gain[k], arrays.s[k],
                                      arrays.phi[k], config.gm_decay, innovation[k])
        if status != 0:
            return status, k
        est[k] = x
    return 0, nis.shape[0]


@compiled.jitable
def state_update(z: Array, x: Array, gain: Array, s: Array, phi: Array, decay: Array,
                 innovation: Array) -> tuple[int, float]:
    """The data-dependent part of one step (module docstring): ν = z − x[:4], x ← x + Kν, x[:n] ← Φx,
    then x_b ← a x_b for the Gauss–Markov states.

    Parameters
    ----------
    z : (4,) measurement less its known mean [rad, rad, m/s, m/s]; x : (N,) state, advanced in place.
    gain : (N, 4) K_k; s : (4, 4) S_k; phi : (n, N) Φ_k; decay : (B,) a of the last B states;
    innovation : (4,) ν written (when healthy).

    Returns
    -------
    (status, NIS = νᵀ S⁻¹ ν): status 0, or :data:`~.filters.MEASUREMENT_NOT_FINITE` (nothing changed) /
    :data:`~.filters.STATE_NOT_FINITE` (x left non-finite).
    """
    m = s.shape[0]
    n = phi.shape[0]
    if not math.isfinite(z.sum()):
        return MEASUREMENT_NOT_FINITE, 0.0
    nu = z - x[:m]
    x_new = x + matmul(gain, nu)
    nis = float(matmul(nu, spd_solve(s, nu)))
    x[:] = x_new
    x[:n] = matmul(phi, x)
    if decay.shape[0] > 0:
        b = x.shape[0] - decay.shape[0]
        x[b:] = decay * x[b:]
    if not math.isfinite(x.sum()):
        return STATE_NOT_FINITE, nis
    innovation[:] = nu
    return 0, nis


covariance_kernel = compiled.jit(covariance_step)
""":func:`covariance_step` compiled (the function itself without numba)."""
update_kernel = compiled.jit(state_updates)
""":func:`state_updates` compiled (the function itself without numba)."""


class GainSequence:
    """S_k, K_k, Φ_k and the P-dependent outputs of one filter configuration, for steps 0 … :attr:`length` − 1.

    Parameters
    ----------
    model : a :class:`~..models.calibration_filter.CalibrationFilterModel` of case 1 or 2 as constructed (its P
        is P_0).
    h : communication step [s].
    """

    gain: Array
    """(steps, N, 4) K_k."""
    s: Array
    """(steps, 4, 4) innovation covariances S_k."""
    phi: Array
    """(steps, n_nav, N) the navigation rows of Φ_k."""
    ref: Array
    """(steps, n_ref) the true-model inputs of step k (the sequence holds only for these)."""
    base: Array
    """(steps + 1, n_outputs) the P-dependent outputs after k steps."""
    checkpoints: Array
    """(steps // CHECKPOINT + 1, N, N) P_k at every k multiple of :data:`CHECKPOINT`."""

    def __init__(self, model: Any, h: float):
        self.key = sequence_key(model, h)
        self.h, self.case = h, model.case
        self.config: FilterConfig = model._configuration(h)
        names = model.input_names()
        self.n_inputs = len(names)
        self.ref_slots = np.array([i for i, name in enumerate(names) if name.startswith("ref_")])
        self.gins_slots = np.array([names.index("gins" + names[i][3:]) for i in self.ref_slots[:4]])
        self.scratch = type(model)(model.parameters)  # its output_array gives the P-dependent outputs
        self.size, self.n_nav = model.x.size, model.n_nav
        self.length = 0
        self.p_end = np.array(model.P, order="C")
        self._allocate(0)
        self.base[0] = self._outputs(self.p_end)

    def _allocate(self, steps: int) -> None:
        """Room for ``steps`` steps, the computed ones kept."""
        n, size, outputs = self.n_nav, self.size, len(self.scratch.output_names())
        shapes = {"gain": (size, 4), "s": (4, 4), "phi": (n, size), "ref": (len(self.ref_slots),),
                  "base": (outputs,)}
        for name, shape in shapes.items():
            new = np.empty((steps + (name == "base"), *shape))
            old = getattr(self, name, None)
            if old is not None:
                new[:len(old)] = old[:len(new)]
            setattr(self, name, new)
        old = getattr(self, "checkpoints", None)
        self.checkpoints = np.empty((steps // CHECKPOINT + 1, size, size))
        if old is not None:
            self.checkpoints[:len(old)] = old[:len(self.checkpoints)]

    def ensure(self, inputs: Array, steps: int) -> int:
        """Make steps 0 … steps − 1 those of ``inputs`` (steps, 15): reuse each step whose reference inputs equal
        the kept ones, recompute from the first that differs; the number of valid steps (< steps: the
        covariance path fails there)."""
        ref = inputs[:steps, self.ref_slots]
        common = min(self.length, steps)
        same = (self.ref[:common] == ref[:common]).all(axis=1)
        first = common if same.all() else int(np.argmin(same))
        if first >= steps:
            return steps
        if len(self.gain) < steps:
            self._allocate(steps)
        if first == self.length:
            start, p = first, self.p_end
        else:
            start = first - first % CHECKPOINT
            p = self.checkpoints[start // CHECKPOINT].copy()
        reached = self._run(p, inputs[start:steps], start, steps, store=True)
        if reached == steps:
            self.length, self.p_end = steps, p
        else:  # P is left half-way through the failed step: keep what precedes its checkpoint
            self.length = reached - reached % CHECKPOINT
            self.p_end = self.checkpoints[self.length // CHECKPOINT].copy()
        return reached

    def _run(self, p: Array, inputs: Array, start: int, stop: int, store: bool) -> int:
        """Steps start … stop − 1 of the covariance path from P_start = ``p`` (advanced in place), ``inputs``
        (stop − start, n_inputs) their inputs; the step reached (< stop: it fails there)."""
        u = np.empty(inputs.shape[1])
        f = np.zeros((self.size, self.size))
        gain, s, phi = np.empty((self.size, 4)), np.empty((4, 4)), np.empty((self.n_nav, self.size))
        for k in range(start, stop):
            if store:
                if k % CHECKPOINT == 0:
                    self.checkpoints[k // CHECKPOINT] = p
                gain, s, phi = self.gain[k], self.s[k], self.phi[k]
                self.ref[k] = inputs[k - start, self.ref_slots]
            u[:] = inputs[k - start]
            u[self.gins_slots] = u[self.ref_slots[:4]]
            try:
                status = covariance_kernel(self.config, u, p, f, gain, s, phi)
            except Exception as error:  # S not positive definite, math on absurd inputs: the stepped filter says so
                raise_if_interrupted(error)
                return k
            if status != 0:
                return k
            if store:
                self.base[k + 1] = self._outputs(p)
        return stop

    def arrays(self) -> SequenceArrays:
        """The kept arrays as :func:`state_updates` takes them (as allocated now)."""
        return SequenceArrays(self.gain, self.s, self.phi)

    def _outputs(self, p: Array) -> Array:
        """The filter's outputs with covariance ``p`` (state, innovation and NIS zero)."""
        self.scratch.P = p
        outputs: Array = self.scratch.output_array()
        return outputs

    def covariance(self, k: int) -> Array:
        """P_k (k ≤ :attr:`length`), from the checkpoint before it and the kept reference inputs."""
        if k == self.length:
            return self.p_end.copy()
        start = k - k % CHECKPOINT
        p: Array = self.checkpoints[start // CHECKPOINT].copy()
        inputs = np.zeros((k - start, self.n_inputs))
        inputs[:, self.ref_slots] = self.ref[start:k]  # the GINS inputs do not matter: _run replaces them
        self._run(p, inputs, start, k, store=False)
        return p


def sequence_key(model: Any, h: float) -> tuple[Any, ...]:
    """What a gain sequence depends on besides the reference inputs: parameters, P_0 and h."""
    return tuple(sorted(model.parameters.items())), model.P.tobytes(), float(h)


def write_state_outputs(slots: OutputSlots, x: Array, innovation: Array, nis: Array | float, out: Array) -> None:
    """The outputs of the state, innovation and NIS written into P-dependent outputs of :attr:`GainSequence.base`.

    Parameters
    ----------
    slots : the filter's :class:`~.filters.OutputSlots`; x : (…, N); innovation : (…, 4); nis : (…) or a float.
    out : (…, n_outputs) rows of :attr:`GainSequence.base`, completed in place into the filter's outputs.
    """
    out[..., slots.est] = x[..., :slots.est.shape[0]]
    out[..., slots.innovation] = innovation
    out[..., slots.nis] = nis


def simulate(model: Any, t0: float, h: float, steps: int, inputs: Array, memo: dict[str, Any]) -> Array:
    """:meth:`~.variables.Model.simulate` of a case-1 or case-2 filter through the gain sequence in ``memo``.

    The sequence kept in ``memo`` (:data:`SEQUENCE_KEY`) is reused where it fits
    (:meth:`GainSequence.ensure`), else computed and kept there. The model
    is left at t_{steps} (x̂, P, innovation, NIS). Where the sequence or the
    state update meets what the stepped filter refuses, the stepped filter
    runs instead (and raises as it does).
    """
    h = float(h)
    sequence = memo.get(SEQUENCE_KEY)
    if sequence is None or sequence.key != sequence_key(model, h):
        try:
            if not h >= 0.0:
                raise ValueError(h)
            sequence = GainSequence(model, h)
        except ValueError:  # a step the stepped filter refuses: it says why
            return Model.simulate(model, t0, h, steps, inputs, memo)
        memo[SEQUENCE_KEY] = sequence
    inputs = np.ascontiguousarray(inputs[:steps], dtype=float)
    if sequence.ensure(inputs, steps) < steps:
        return Model.simulate(model, t0, h, steps, inputs, memo)
    x = model.x.copy()
    est, innovation, nis = np.empty((steps, x.size)), np.empty((steps, 4)), np.empty(steps)
    status, _ = update_kernel(sequence.config, inputs, x, sequence.arrays(), est, innovation, nis)
    if status != 0:
        return Model.simulate(model, t0, h, steps, inputs, memo)
    out = sequence.base[:steps + 1].copy()
    out[0] = model.output_array()
    write_state_outputs(model._slots, est, innovation, nis, out[1:])
    if steps:
        model.x, model.P = x, sequence.covariance(steps)
        model.innovation, model.nis = innovation[-1].copy(), float(nis[-1])
        model.set_input_array(inputs[steps - 1])
    return out
