"""What ``report.md`` needs beyond the recording (:class:`~..results.report.ReportInputs`), computed here.

- The residuals z − h(θ̂) of each estimator: z − h(θ̂) = (GINS − true) − (x(θ̂) − x(0)) = GINS − x(θ̂) (the
  true model cancels), x(θ̂) the scenario's GINS model run with the estimated sensor errors and no noise
  (quantization and sensor white noise off, no draws): a co-simulation of that one instance.
- The weakest directions of the test: the bound of ``ginscal observability`` (docs/design.md §4b).
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

NOISE_PARAMETERS = {"position_quantum": 0.0, "velocity_quantum": 0.0, "gyro_random_walk": 0.0,
                    "accel_random_walk": 0.0}
CHANNELS = ("latitude", "longitude", "v_north", "v_east")


def _model_outputs(scenario, instance: str, theta: dict[str, float], backend: str) -> np.ndarray | None:
    from ..cosim.records import make_master
    from ..scenario.spec import InstanceSpec

    spec = scenario.instances[instance]
    declared = spec.interface.by_name
    parameters = dict(spec.parameters)
    parameters.update({k: v for k, v in NOISE_PARAMETERS.items() if k in declared})
    parameters.update(theta)
    one = dataclasses.replace(scenario, instances={instance: InstanceSpec(instance, spec.interface, parameters)},
                              connections=(), random=None, warnings=())
    with make_master(one, "direct" if backend == "fmu" else backend) as master:
        run = master.run(0)
    if not run.ok:
        return None
    return np.column_stack([run.column(f"{instance}.{c}") for c in CHANNELS])


def report_inputs(result, model_scenario, backend: str):
    """The :class:`~..results.report.ReportInputs` of a run (``model_scenario``: the scenario before a record
    replaced its GINS instance)."""
    from ..montecarlo.bound import scenario_bounds
    from ..montecarlo.bound_files import direction
    from ..results.estimates import estimates
    from ..results.report import ReportInputs

    inputs = ReportInputs()
    table = estimates(result)
    sources = list(dict.fromkeys(r.source for r in table))
    if not sources:
        return inputs
    source = sources[0]
    p = model_scenario.resolved_parameters(result.run_index)[source]
    qp, qv = float(p.get("position_quantum", 0.0)), float(p.get("velocity_quantum", 0.0))
    inputs.noise_sigma = np.array([qp, qp, qv, qv]) / math.sqrt(12.0)
    inputs.latitude = float(p.get("latitude0", 0.0))
    recorded = np.column_stack([result.column(f"{source}.{c}") for c in CHANNELS])
    final = dict(zip(result.columns, result.values[-1]))
    for instance in dict.fromkeys(r.instance for r in table):
        theta = {r.parameter: float(final[f"{instance}.est_{r.parameter}"]) for r in table if r.instance == instance}
        model = _model_outputs(model_scenario, source, theta, backend)
        if model is None or model.shape != recorded.shape:
            continue
        residual = recorded - model
        residual[:, 1] = (residual[:, 1] + math.pi) % (2 * math.pi) - math.pi
        inputs.residuals[instance] = residual
    try:
        bounds = scenario_bounds(model_scenario)
    except ValueError as error:
        inputs.weakest = [f"(no bound: {error})"]
        return inputs
    for b in bounds:
        r, bound = b.bound.report, b.bound.report.bound
        inputs.weakest.append(f"Instance {b.source} as estimated by {', '.join(b.estimators)}; coordinates θ_i/prior σ_i, "
                              f"condition number of D J D {bound.condition:.3g}:")
        inputs.weakest.append("")
        for k in range(min(3, len(r.names))):
            lam = bound.eigenvalues[k]
            inputs.weakest.append(f"- λ = {lam:.3g} (σ along it {1.0 / math.sqrt(lam + 1.0):.2g} prior): "
                                  f"{direction(r.names, bound.eigenvectors[:, k])}")
    return inputs
