"""The GINS platform and the true model as co-simulation models (docs/design.md §3).

Both run :mod:`ginscal.components.physics.ins`; the GINS with its 11 sensor errors,
optional sensor white noise and Gauss–Markov bias instability, and quantized
velocity and position outputs, the true model error-free. Both take the same velocity-error injections: the
initial ``v0_north``/``v0_east`` and a schedule of up to four more
(:data:`INJECTION_PARAMETERS`). Defaults are the
paper's test: 36.4° N, 127.4° E, h = 0, −1500 ft/s injected on the east
channel.
"""
from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from ..compiled import Array
from ..physics import ins
from ..physics.parameters import (FEATURED_BY_INJECTION, INJECTION_PARAMETERS, NOISE_PARAMETERS, SENSOR_PARAMETERS,
                                  SITE_PARAMETERS)
from ..physics.sensors import (
    QUANTIZATION_DITHER,
    SENSOR_ERROR_NAMES,
    OutputQuantizer,
    SensorErrors,
    gauss_markov_coefficients,
    gauss_markov_step,
    noise_generator,
    quantize,
    with_bias_instability,
    with_white_noise,
)
from ..variables import Model, Variable, check_declared, output, parameter


def _ins_outputs(accel_doc: str) -> tuple[Variable, ...]:
    return (
        output("latitude", "rad", "Latitude computed by the navigation computer", "deg"),
        output("longitude", "rad", "Longitude computed by the navigation computer", "deg"),
        output("v_north", "m/s", "North velocity output of the navigation computer", "ft/s"),
        output("v_east", "m/s", "East velocity output of the navigation computer", "ft/s"),
        output("q0", "1", "Platform attitude quaternion q_p^n, scalar part (platform to true NED)"),
        output("q1", "1", "Platform attitude quaternion q_p^n, x part"),
        output("q2", "1", "Platform attitude quaternion q_p^n, y part"),
        output("q3", "1", "Platform attitude quaternion q_p^n, z part"),
        output("f_x", "m/s2", f"x {accel_doc}", "µg"),
        output("f_y", "m/s2", f"y {accel_doc}", "µg"),
        output("f_z", "m/s2", f"z {accel_doc}", "g"),
        output("tilt", "rad", "Angle between the platform z axis and true down", "deg"),
        output("azimuth", "rad", "Heading of the platform x axis from true north", "deg"),
    )


class InsModel(Model):
    """Shared run of GinsPlatform and TrueModel; subclasses choose the errors.

    Velocity-error injections (docs/design.md §3): ``v0_north``/``v0_east``
    are the initial velocity; each non-zero slot k adds
    (``injection{k}_v_north``, ``injection{k}_v_east``) to the computed
    velocity, V_N += Δ_N, V_E += Δ_E, at the first communication point t
    with t − t_start ≥ ``injection{k}_time`` − 1e-9 s (t_start the time of
    the first :meth:`do_step`), before the outputs at that point: the
    outputs there are post-injection. A slot at time 0 is added to the
    initial state (so v0_east = Δ and a slot (0, 0, Δ) give the same run
    bit for bit). The rule is :func:`~ginscal.components.physics.ins.apply_injections`.
    """

    def __init__(self, parameters: Mapping[str, Any] | None = None):
        self.parameters = self.with_defaults(parameters)
        p = check_declared(self.variables, self.parameters)
        self.site = ins.Site.at(p["latitude0"], p["longitude0"], p["height0"])
        self.errors = self._sensor_errors(p)
        self.max_step = p["max_step"]
        self.schedule = ins.injection_schedule(p)
        self.t_start: float | None = None  # time of the first communication point, known at the first do_step
        self.inputs: dict[str, float] = {}
        self._site_values = self.site.as_array()
        self._error_values = self.errors.as_array()
        self._step = ins.stepper()
        self._write_outputs = ins.output_writer()
        self._out = np.zeros(len(self.output_names()))
        x0 = ins.initial_state(self.site, p["v0_north"], p["v0_east"])
        self.x = np.array(ins.apply_injections(x0, self.schedule, None, 0.0), dtype=float)
        self.noise = self._next_noise()

    sensed_errors = False
    """Whether the accelerometer errors apply to the specific-force outputs (:func:`~ginscal.components.physics.ins.outputs_into`)."""

    def _sensor_errors(self, p: Mapping[str, Any]) -> SensorErrors:
        return SensorErrors()

    def _next_noise(self) -> Array:
        """Output noise (4,) of the next sample on (v_north, v_east, latitude, longitude)."""
        return np.zeros(4)

    def _noise_block(self, samples: int) -> Array | None:
        """The output noise (samples, 4) of the next ``samples`` samples at once, drawn as
        :meth:`_next_noise` would draw them one by one, or None when it cannot be (draws interleave)."""
        return np.zeros((samples, 4))

    def _step_error_values(self, h: float) -> Array | None:
        """The sensor errors (11,) for the next RK4 step of h, or None when they are the constant ones."""
        return None

    def _quantize(self, values: Array) -> Array:
        """The deterministic quantization of (latitude, longitude, v_north, v_east) (..., 4), in place:
        none here (the output noise, if any, is already in :meth:`_next_noise`)."""
        return values

    def do_step(self, t: float, h: float) -> None:
        """Advance the INS state from t to t + h (RK4, sub-stepped to ``max_step``), then inject what is due at t + h.

        One call of the compiled INS step (:func:`~ginscal.components.physics.ins.stepper`) per
        communication step, or one per sub-step when the errors change per sub-step
        (sensor white noise); the state is advanced in place.
        """
        if self.t_start is None:
            self.t_start = float(t)
        n = ins.substep_count(h, self.max_step)
        x = self.x
        values = self._step_error_values(h / n)
        if values is None:
            self._step(x, h, n, self._site_values, self._error_values, x)
        else:
            for k in range(n):
                if k > 0:
                    values = self._step_error_values(h / n)
                    assert values is not None  # the errors vary per sub-step: every sub-step has its own
                self._step(x, h / n, 1, self._site_values, values, x)
        if self.schedule:
            self.x = ins.apply_injections(x, self.schedule, t - self.t_start, t + h - self.t_start)
        self.noise = self._next_noise()

    def set_input_array(self, values: Array) -> None:
        """The INS models have no inputs: ``values`` must be empty."""
        if len(values):
            raise ValueError(f"{self.name} has no inputs, got {len(values)} values")

    def output_array(self) -> Array:
        """The outputs (13,) in :meth:`output_names` order (:func:`~ginscal.components.physics.ins.outputs_into`),
        in a buffer the next step overwrites."""
        out = self._write_outputs(self.x, self._site_values, self._error_values, self.sensed_errors, self.noise,
                                  self._out)
        self._quantize(out[:4])
        return out

    def simulate(self, t0: float, h: float, steps: int, inputs: Array, memo: dict[str, Any] | None = None) -> Array:
        """The whole record in one compiled call per stretch between injections (:meth:`Model.simulate`).

        Bit for bit the record of the stepping master: the same compiled step and
        output functions (:func:`~ginscal.components.physics.ins.record_into`), the output
        noise drawn in one block from the same stream (:meth:`_noise_block`), the
        injections applied at the points :meth:`do_step` applies them. Falls back
        to stepping when numba is unavailable or the noise draws interleave with
        the steps (sensor white noise, bias instability). A deterministic output
        quantization (:meth:`_quantize`) is applied to the block's rows as
        :meth:`output_array` applies it to one row.
        """
        record = ins.recorder()
        block = self._noise_block(steps) if record is not None else None
        if block is None:
            return super().simulate(t0, h, steps, inputs, memo)
        if self.t_start is None:
            self.t_start = float(t0)
        noise = np.vstack([self.noise[None, :], block])
        n = ins.substep_count(h, self.max_step)
        out = np.empty((steps + 1, len(self._out)))
        first = 0
        assert record is not None  # a block is drawn only with a recorder
        for last in [*self._injection_steps(t0, h, steps), steps]:
            record(self.x, h, n, self._site_values, self._error_values, self.sensed_errors,
                   noise[first:last + 1], out[first:last + 1])
            if last < steps:   # the injection due at t_last: the outputs there are post-injection
                t = t0 + (last - 1) * h
                self.x = ins.apply_injections(self.x, self.schedule, t - self.t_start, t + h - self.t_start)
                self._write_outputs(self.x, self._site_values, self._error_values, self.sensed_errors,
                                    noise[last], out[last])
            first = last
        self.noise = noise[-1].copy()
        self._quantize(out[:, :4])
        return out

    def _injection_steps(self, t0: float, h: float, steps: int) -> list[int]:
        """The steps k (1 … steps) at whose end t_k an injection is due (:func:`~ginscal.components.physics.ins.due_injections`
        with :meth:`do_step`'s times)."""
        if not self.schedule:
            return []
        assert self.t_start is not None  # set by simulate before the first step
        return [k + 1 for k in range(steps)
                if ins.due_injections(self.schedule, t0 + k * h - self.t_start, t0 + k * h + h - self.t_start)]

    def outputs(self) -> dict[str, float]:
        return dict(zip(self.output_names(), self.output_array().tolist()))

    def get_state(self) -> dict[str, Any]:
        return {"x": [float(v) for v in self.x], "noise": [float(v) for v in self.noise], "t_start": self.t_start}

    def set_state(self, state: dict[str, Any]) -> None:
        self.x = np.array(state["x"], dtype=float)
        self.noise = np.array(state["noise"], dtype=float)
        self.t_start = state["t_start"]


class GinsPlatformModel(InsModel):
    """The gimballed INS under test: sensor errors, sensor white noise, bias instability, quantized outputs.

    All its noise comes from one generator ``PCG64(seed)``, drawn in this
    order: at construction the stationary bias instability b_0 ~ N(0, σ²)
    (gyro x, y, z, only if ``gyro_bias_instability`` > 0; then accelerometer
    x, y, only if ``accel_bias_instability`` > 0; each σ times a standard
    normal) and then the output noise of t = 0; then in each communication
    step, for each RK4 sub-step of h_s = h / n, the gyro noise (x, y, z; only
    if ``gyro_random_walk`` > 0) and the accelerometer noise (x, y; only if
    ``accel_random_walk`` > 0), each a standard normal
    (:func:`~ginscal.components.physics.sensors.with_white_noise`), then the
    Gauss–Markov increments that take b to the next sub-step (gyro x, y, z,
    then accelerometer x, y, each only if its σ > 0; b ← a b + σ√(1 − a²) n,
    :func:`~ginscal.components.physics.sensors.gauss_markov_coefficients`),
    and after the step the output noise of t + h: v_north, v_east (only if
    ``velocity_quantum`` > 0), then latitude, longitude (only if
    ``position_quantum`` > 0), each uniform over its quantum. A noise that is
    zero draws nothing: with ``position_quantum`` = 0, both random walks 0 and
    both bias instabilities 0 the velocity draws are those of a GINS with
    velocity quantization only.

    Over a sub-step the sensor errors are the random constants plus b (held
    over the sub-step, :func:`~ginscal.components.physics.sensors.with_bias_instability`)
    plus the white noise. ``quantization_mode`` ``round`` or ``floor`` replaces
    the uniform output noise (which then draws nothing) by q·round(x/q) or
    q·floor(x/q) of each output with q > 0
    (:func:`~ginscal.components.physics.sensors.quantize`).
    """

    name = "GinsPlatform"
    description = ("Gimballed local-level INS at rest with an injected velocity error, "
                   "11 sensor error coefficients, optional sensor white noise and Gauss-Markov bias "
                   "instability, and quantized velocity and position outputs (ginscal)")
    featured = FEATURED_BY_INJECTION
    variables = (
        *SITE_PARAMETERS, *INJECTION_PARAMETERS, *SENSOR_PARAMETERS, *NOISE_PARAMETERS,
        parameter("seed", "1", "Seed of the output quantization, sensor white noise and bias instability", 0,
                  type="Integer", min=0, max=2**31 - 1),
        *_ins_outputs("accelerometer output (sensor errors included)"),
    )

    def __init__(self, parameters: Mapping[str, Any] | None = None):
        p = check_declared(self.variables, self.with_defaults(parameters))
        self.rng = noise_generator(p["seed"])
        self.gyro_random_walk = float(p["gyro_random_walk"])
        self.accel_random_walk = float(p["accel_random_walk"])
        self.gyro_bias_instability = float(p["gyro_bias_instability"])
        self.accel_bias_instability = float(p["accel_bias_instability"])
        self.gyro_bias_correlation_time = float(p["gyro_bias_correlation_time"])
        self.accel_bias_correlation_time = float(p["accel_bias_correlation_time"])
        self._markov = self.gyro_bias_instability > 0.0 or self.accel_bias_instability > 0.0
        # h_s -> the (a, σ_w) of both kinds
        self._markov_steps: dict[float, tuple[tuple[float, float], tuple[float, float]]] = {}
        self.bias_instability = np.zeros(5)
        """The Gauss–Markov biases b (5,) of the next sub-step: gyro x, y, z [rad/s], accelerometer x, y [m/s²]."""
        if self.gyro_bias_instability > 0.0:
            self.bias_instability[:3] = self.gyro_bias_instability * self.rng.standard_normal(3)
        if self.accel_bias_instability > 0.0:
            self.bias_instability[3:] = self.accel_bias_instability * self.rng.standard_normal(2)
        qv, qp = p["velocity_quantum"], p["position_quantum"]
        self.quantization_mode = int(p["quantization_mode"])
        self.output_quanta = (qp, qp, qv, qv)
        """The quanta of (latitude, longitude, v_north, v_east) [rad, rad, m/s, m/s]."""
        dither = self.quantization_mode == QUANTIZATION_DITHER
        self.quantizer = OutputQuantizer((qv, qv, qp, qp) if dither else (0.0,) * 4, self.rng)
        super().__init__(p)

    def _sensor_errors(self, p: Mapping[str, Any]) -> SensorErrors:
        return SensorErrors(**{name: float(p[name]) for name in SENSOR_ERROR_NAMES})

    sensed_errors = True

    def _next_noise(self) -> Array:
        return self.quantizer.sample()

    def _noise_block(self, samples: int) -> Array | None:
        if self.gyro_random_walk > 0.0 or self.accel_random_walk > 0.0 or self._markov:
            return None
        return self.quantizer.samples(samples)

    def _quantize(self, values: Array) -> Array:
        return quantize(values, self.output_quanta, self.quantization_mode)

    def _step_error_values(self, h: float) -> Array | None:
        white = self.gyro_random_walk > 0.0 or self.accel_random_walk > 0.0
        if not (white or self._markov):
            return None
        errors = self.errors
        if white:
            gyro = self.rng.standard_normal(3) if self.gyro_random_walk > 0.0 else np.zeros(3)
            accel = self.rng.standard_normal(2) if self.accel_random_walk > 0.0 else np.zeros(2)
        if self._markov:
            b = self.bias_instability
            errors = with_bias_instability(errors, b[:3], b[3:])
            self.bias_instability = self._markov_step(b, h)
        if white:
            errors = with_white_noise(errors, gyro, accel, self.gyro_random_walk, self.accel_random_walk, h)
        return errors.as_array()

    def _markov_step(self, b: Array, h: float) -> Array:
        """b after a sub-step of h: the Gauss–Markov increments drawn gyro x, y, z then accelerometer x, y,
        each kind only if its σ > 0 (that kind then stays 0)."""
        if h not in self._markov_steps:
            self._markov_steps[h] = (
                gauss_markov_coefficients(self.gyro_bias_instability, self.gyro_bias_correlation_time, h),
                gauss_markov_coefficients(self.accel_bias_instability, self.accel_bias_correlation_time, h))
        (a_g, w_g), (a_a, w_a) = self._markov_steps[h]
        out = b.copy()
        if self.gyro_bias_instability > 0.0:
            out[:3] = gauss_markov_step(b[:3], a_g, w_g, self.rng.standard_normal(3))
        if self.accel_bias_instability > 0.0:
            out[3:] = gauss_markov_step(b[3:], a_a, w_a, self.rng.standard_normal(2))
        return out

    def get_state(self) -> dict[str, Any]:
        return {**super().get_state(), "rng": self.rng.bit_generator.state,
                "bias_instability": [float(v) for v in self.bias_instability]}

    def set_state(self, state: dict[str, Any]) -> None:
        super().set_state(state)
        self.rng.bit_generator.state = state["rng"]
        self.bias_instability = np.array(state["bias_instability"], dtype=float)


class TrueModelModel(InsModel):
    """The error-free software copy of the same test (docs/design.md §1)."""

    name = "TrueModel"
    description = ("Error-free model of the same INS test: same injected velocity error, "
                   "no sensor errors, no quantization; reference for the calibration filter (ginscal)")
    variables = (*SITE_PARAMETERS, *INJECTION_PARAMETERS,
                 *_ins_outputs("specific force in platform axes"))
