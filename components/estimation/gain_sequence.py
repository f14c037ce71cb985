"""The data-independent gain sequence of the linear calibration filters, cases 1 and 2 (docs/design.md §4, §5).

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

Every use first compares, step by step, the reference inputs (every ``ref_*``
input) and h with those the sequence was computed with; from the first step
that differs the sequence is recomputed (from the last checkpoint of P, kept
every :data:`CHECKPOINT` steps). Whatever the stepped filter would refuse (a
defect of P, S not positive definite, a non-finite measurement or estimate)
makes :func:`simulate` run the stepped filter instead, which raises as it does.

The stepped filter follows a sequence too (:class:`Follower`, used by
:meth:`~.filters.CalibrationFilterModel.do_step`): the process keeps the
sequences of the last :data:`REGISTRY_SIZE` configurations
(:func:`sequence_key`) in :data:`SEQUENCES`. A filter whose configuration
was seen before follows that sequence from its first step: while its
reference inputs equal the kept ones bit for bit (h is in the key), a step
is the state update above, a step past the sequence's end extends it, and
the outputs that depend on P are the kept ones. From the first step that
differs, or that the update refuses, P_k is recomputed from the checkpoint
before it and the filter steps as usual from then on (so a failure is raised
by the stepped filter itself, at the same step with the same message); a
filter that leaves the sequence does not change it (its steps are only
appended, never rewritten). The first filter of a configuration
steps as usual and only marks it as seen: the second builds the sequence,
the third and later follow it, so that configurations seen once (per-run
filter parameters) cost nothing extra. One lock serializes the registry and
every extension; the steps below a sequence's length never change, so
filters may step from several threads.
"""
from __future__ import annotations

import contextlib
import math
import threading
from collections import OrderedDict
from typing import NamedTuple

import numpy as np

from .. import compiled
from ..linalg import matmul, spd_solve
from ..variables import Model, raise_if_interrupted
from .filters import (
    MEASUREMENT_NOT_FINITE,
    STATE_NOT_FINITE,
    filter_step,
    linear_transition,
    measurement,
    reference_of,
)

CHECKPOINT = 64
"""Steps between two kept covariances P_k (the restart points of a recomputation)."""
SEQUENCE_KEY = "gain_sequence"
"""The key of the :class:`GainSequence` in the ``memo`` of :meth:`~.variables.Model.simulate`."""
REGISTRY_SIZE = 4
"""Configurations whose sequence the process keeps for stepped filters (the least recently used is dropped)."""
SEQUENCES: OrderedDict = OrderedDict()
"""The process's :func:`sequence_key` → :class:`GainSequence` of stepped filters (None: seen once), oldest first."""
_LOCK = threading.Lock()
REFERENCE_DIFFERS = -1
"""Status of :func:`follow_step`: a reference input differs from the kept one."""
_FOLLOWING = [True]


class SequenceArrays(NamedTuple):
    """The kept arrays of a :class:`GainSequence` as the kernels take them (steps k < its length).

    Attributes
    ----------
    ref_slots : (n_ref,) the input slots of the reference inputs; ref : (≥ steps, n_ref) their values at each t_k.
    gain : (≥ steps, N, 4) K_k; s : (≥ steps, 4, 4) S_k; phi : (≥ steps, n, N) Φ_k top rows.
    base : (≥ steps + 1, n_outputs) the P-dependent outputs after each step.
    """

    ref_slots: np.ndarray
    ref: np.ndarray
    gain: np.ndarray
    s: np.ndarray
    phi: np.ndarray
    base: np.ndarray


@compiled.jitable
def covariance_step(config, u, p, f, gain, s, phi):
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


def state_updates(config, u, x, arrays, est, innovation, nis):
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
def state_update(z, x, gain, s, phi, decay, innovation):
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
    nis = matmul(nu, spd_solve(s, nu))
    x[:] = x_new
    x[:n] = matmul(phi, x)
    if decay.shape[0] > 0:
        b = x.shape[0] - decay.shape[0]
        x[b:] = decay * x[b:]
    if not math.isfinite(x.sum()):
        return STATE_NOT_FINITE, nis
    innovation[:] = nu
    return 0, nis


def follow_step(k, u, config, arrays, x, innovation, out, slots):
    """Step k of a stepped filter along its sequence: the reference inputs checked, the state updated, the outputs
    written (:class:`Follower`).

    Parameters
    ----------
    k : the step; u : (n_inputs,) the filter's inputs at t_k.
    config : the filter's :class:`~.filters.FilterConfig`; arrays : the :class:`SequenceArrays` (k < its length).
    x : (N,) x̂ and innovation : (4,) ν of the filter, advanced in place when the step is taken.
    out : (n_outputs,) the filter's output buffer, written when the step is taken.
    slots : the filter's :class:`~.filters.OutputSlots` (where x̂, ν and NIS go in ``out``).

    Returns
    -------
    (status, NIS): status 0 (taken), :data:`REFERENCE_DIFFERS` (a reference input is not the kept one bit
    for bit) or that of :func:`state_update`; x, innovation and out are unchanged unless 0.
    """
    kept = arrays.ref[k]
    ref_slots = arrays.ref_slots
    for i in range(ref_slots.shape[0]):
        if not same_bits(u[ref_slots[i]], kept[i]):
            return REFERENCE_DIFFERS, 0.0
    trial = x.copy()
    status, nis = state_update(measurement(u) - config.z_mean, trial, arrays.gain[k], arrays.s[k], arrays.phi[k],
                               config.gm_decay, innovation)
    if status != 0:
        return status, nis
    x[:] = trial
    out[:] = arrays.base[k + 1]
    est = slots.est
    for i in range(est.shape[0]):
        out[est[i]] = x[i]
    for i in range(innovation.shape[0]):
        out[slots.innovation[i]] = innovation[i]
    out[slots.nis] = nis
    return 0, nis


@compiled.jitable
def same_bits(a: float, b: float) -> bool:
    """Whether two doubles are the same bits (``==`` but −0.0 ≠ 0.0 and NaN = the same NaN)."""
    return a == b and math.copysign(1.0, a) == math.copysign(1.0, b) or (a != a and b != b)


covariance_kernel = compiled.jit(covariance_step)
""":func:`covariance_step` compiled (the function itself without numba)."""
update_kernel = compiled.jit(state_updates)
""":func:`state_updates` compiled (the function itself without numba)."""
follow_kernel = compiled.jit(follow_step)
""":func:`follow_step` compiled (the function itself without numba)."""


class GainSequence:
    """S_k, K_k, Φ_k and the P-dependent outputs of one filter configuration, for steps 0 … :attr:`length` − 1.

    Parameters
    ----------
    model : a :class:`~.filters.CalibrationFilterModel` of case 1 or 2 as constructed (its P is P_0).
    h : communication step [s].
    """

    gain: np.ndarray
    """(steps, N, 4) K_k."""
    s: np.ndarray
    """(steps, 4, 4) innovation covariances S_k."""
    phi: np.ndarray
    """(steps, n_nav, N) the navigation rows of Φ_k."""
    ref: np.ndarray
    """(steps, n_ref) the true-model inputs of step k (the sequence holds only for these)."""
    base: np.ndarray
    """(steps + 1, n_outputs) the P-dependent outputs after k steps."""

    def __init__(self, model, h: float):
        self.key = sequence_key(model, h)
        self.h, self.case = h, model.case
        self.config = model._configuration(h)
        self.n_inputs = len(model.input_names())
        self.ref_slots = np.array([i for i, name in enumerate(model.input_names()) if name.startswith("ref_")])
        self.gins_slots = np.array([model.input_names().index("gins" + model.input_names()[i][3:])
                                    for i in self.ref_slots[:4]])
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
        self._arrays = SequenceArrays(self.ref_slots, self.ref, self.gain, self.s, self.phi, self.base)
        old = getattr(self, "checkpoints", None)
        self.checkpoints = np.empty((steps // CHECKPOINT + 1, size, size))
        if old is not None:
            self.checkpoints[:len(old)] = old[:len(self.checkpoints)]

    def ensure(self, inputs: np.ndarray, steps: int) -> int:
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

    def extend(self, u: np.ndarray) -> bool:
        """Compute and keep step :attr:`length` from the inputs ``u`` (n_inputs,) at it; False where the
        covariance path fails there (nothing kept)."""
        k = self.length
        if len(self.gain) <= k:  # room for a quarter more: copies amortized, at most 25 % unused
            self._allocate(max(k + k // 4, CHECKPOINT))
        p = self.p_end.copy()
        if self._run(p, u[None], k, k + 1, store=True) <= k:
            return False
        self.p_end, self.length = p, k + 1
        return True

    def _run(self, p: np.ndarray, inputs: np.ndarray, start: int, stop: int, store: bool) -> int:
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
        """The kept arrays as the kernels take them (as allocated now: an extension replaces them, and this
        record with them; built once per allocation, not per followed step)."""
        return self._arrays

    def _outputs(self, p: np.ndarray) -> np.ndarray:
        """The filter's outputs with covariance ``p`` (state, innovation and NIS zero)."""
        self.scratch.P = p
        return self.scratch.output_array()

    def covariance(self, k: int) -> np.ndarray:
        """P_k (k ≤ :attr:`length`), from the checkpoint before it and the kept reference inputs."""
        with _LOCK:  # P_length, not the P_length+1 of an extension in another thread
            if k == self.length:
                return self.p_end.copy()
        start = k - k % CHECKPOINT
        p = self.checkpoints[start // CHECKPOINT].copy()
        inputs = np.zeros((k - start, self.n_inputs))
        inputs[:, self.ref_slots] = self.ref[start:k]  # the GINS inputs do not matter: _run replaces them
        self._run(p, inputs, start, k, store=False)
        return p

    def reaches(self, k: int, u: np.ndarray) -> bool:
        """Whether the sequence holds step k, extended by it from the inputs ``u`` (n_inputs,) at it if k is
        :attr:`length` (:meth:`extend`); whether its reference inputs are ``u``'s is for the caller to check."""
        with _LOCK:
            return k < self.length or (k == self.length and self.extend(u))


def sequence_key(model, h: float) -> tuple:
    """What a gain sequence depends on besides the reference inputs: parameters, P_0 and h."""
    return tuple(sorted(model.parameters.items())), model.P.tobytes(), float(h)


def write_state_outputs(model, x, innovation, nis, out: np.ndarray) -> None:
    """The outputs of the state, innovation and NIS written into P-dependent outputs of :attr:`GainSequence.base`.

    Parameters
    ----------
    model : the filter (its output slots); x : (…, N); innovation : (…, 4); nis : (…) or a float.
    out : (…, n_outputs) rows of :attr:`GainSequence.base`, completed in place into the filter's outputs.
    """
    slots = model._slots
    out[..., slots.est] = x[..., :slots.est.shape[0]]
    out[..., slots.innovation] = innovation
    out[..., slots.nis] = nis


def registered(model, h: float) -> GainSequence | None:
    """The process's sequence of the configuration of ``model`` (as constructed) and step h, or None.

    None the first time a configuration is seen (it is marked: the next filter of it builds the sequence).
    Keeps :data:`REGISTRY_SIZE` configurations, the least recently used
    dropped (a filter following a dropped sequence keeps it until it is done).
    """
    key = sequence_key(model, h)
    with _LOCK:
        if key not in SEQUENCES:
            SEQUENCES[key] = None
            while len(SEQUENCES) > REGISTRY_SIZE:
                SEQUENCES.popitem(last=False)
            return None
        SEQUENCES.move_to_end(key)
        if SEQUENCES[key] is None:
            SEQUENCES[key] = GainSequence(model, h)
        return SEQUENCES[key]


def clear() -> None:
    """Forget every sequence of :data:`SEQUENCES`."""
    with _LOCK:
        SEQUENCES.clear()


def follower() -> Follower | None:
    """The :class:`Follower` of a new case-1 or case-2 filter; None within :func:`stepping_only`."""
    return Follower() if _FOLLOWING[0] else None


@contextlib.contextmanager
def stepping_only():
    """Within: the filters constructed here step as usual (no sequence looked up, built or followed)."""
    before, _FOLLOWING[0] = _FOLLOWING[0], False
    try:
        yield
    finally:
        _FOLLOWING[0] = before


class Follower:
    """Where a stepped case-1 or case-2 filter is on the process's gain sequence (module docstring).

    Attributes
    ----------
    steps : the steps made along :attr:`sequence` (all since the filter was constructed).
    sequence : the :class:`GainSequence` followed (None before the first step).
    """

    def __init__(self):
        self.steps, self.sequence = 0, None

    def step(self, model, h: float) -> bool:
        """:meth:`~.filters.CalibrationFilterModel.do_step` by the sequence: the state update of step
        :attr:`steps` from ``model``'s inputs, x̂, innovation and NIS updated; False (nothing changed) where
        the sequence does not hold or the update is refused: the filter must then step as usual."""
        k = self.steps
        if k == 0:
            self.sequence = registered(model, h)
        sequence = self.sequence
        if sequence is None or h != sequence.h or (k >= sequence.length and not sequence.reaches(k, model._u)):
            return False
        try:
            with model._errstate():
                status, nis = follow_kernel(k, model._u, sequence.config, sequence.arrays(), model.x,
                                            model.innovation, model._out, model._slots)
        except Exception as error:  # an overflowing innovation in the compiled solve: the full step says so
            raise_if_interrupted(error)
            return False
        if status != 0:
            return False
        model.nis = float(nis)
        self.steps = k + 1
        return True

    def covariance(self) -> np.ndarray:
        """(N, N) P after the steps made (C order)."""
        return self.sequence.covariance(self.steps)


def simulate(model, t0: float, h: float, steps: int, inputs: np.ndarray, memo: dict) -> np.ndarray:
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
    write_state_outputs(model, est, innovation, nis, out[1:])
    if steps:
        model.x, model.P = x, sequence.covariance(steps)
        model.innovation, model.nis = innovation[-1].copy(), float(nis[-1])
        model.set_input_array(inputs[steps - 1])
    return out
