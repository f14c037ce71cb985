"""Compile, or load from the cache, every kernel for the argument types the models pass (docs/design.md §5).

``ginscal build-fmus`` calls :func:`warm` for the package and for each FMU's
bundled copy, so that no run and no freshly unpacked FMU compiles. It lives
with the models because it drives them: each kernel is compiled from the
module that defines it (:mod:`..compiled`).
"""
from __future__ import annotations

import numpy as np

from .. import compiled
from ..estimation import filters, gain_sequence
from ..physics import ins, ins_tangent, sensors
from .calibration_filter import CalibrationFilterModel

KERNELS = {
    "ins_rk4": ins.ins_rk4, "ins_run": ins.ins_run, "ins_outputs": ins.ins_outputs, "ins_record": ins.ins_record,
    "tangent_step": ins_tangent.tangent_step, "sensitivity_run": ins_tangent.sensitivity_run,
    "filter_step": filters.filter_step_kernel, "filter_outputs": filters.filter_outputs_kernel,
    "filter_record": filters.filter_record_kernel, "covariance_kernel": gain_sequence.covariance_kernel,
    "update_kernel": gain_sequence.update_kernel,
}
"""Every compiled entry point, by name."""


def warm() -> dict[str, int]:
    """Compile (or load from the cache) every kernel of :data:`KERNELS` for the types the models pass.

    Returns
    -------
    kernel name → number of compiled signatures loaded from the cache
    (numba's dispatcher ``stats.cache_hits``; 0 when it was compiled now or
    numba is unavailable).
    """
    site = ins.Site.at(0.6, 2.2, 0.0)
    x = ins.initial_state(site, 0.0, -450.0)
    site_values, theta = site.as_array(), sensors.SensorErrors().as_array()
    ins.ins_rk4(x, 1.0, 1, site_values, theta, np.empty(8))
    for sensed in (True, False):
        ins.ins_outputs(x, site_values, theta, sensed, np.zeros(4), np.empty(ins.OUTPUT_COUNT))
        ins.ins_record(x.copy(), 1.0, 1, site_values, theta, sensed, np.zeros((3, 4)),
                       np.empty((3, ins.OUTPUT_COUNT)))
    ins_tangent.tangent_step(x, 1.0, 1, site_values, theta, np.empty(8), np.empty((8, 8)), np.empty((8, 11)))
    ins_tangent.sensitivity_run(1.0, 2, 1, site_values, theta, np.array([x, x, x]), np.zeros((3, 8, 11)))
    ins.ins_run(x, 1.0, 2, 1, site_values, theta, np.empty((3, 8)))
    for case, noise in ((1, 0.0), (2, 0.0), (3, 0.0), (1, 1e-9), (3, 1e-9)):
        model = CalibrationFilterModel({"case": case, "accel_random_walk": noise})
        model.do_step(0.0, 1.0)
        model.output_array()
        if case == 3:
            model.simulate(1.0, 1.0, 1, np.array([list(model.inputs.values())]))
    for case in (1, 2):  # the record backend's gain sequence
        model = CalibrationFilterModel({"case": case})
        model.simulate(0.0, 1.0, 2, np.tile(model._u, (2, 1)), {})
    if not compiled.AVAILABLE:
        return dict.fromkeys(KERNELS, 0)
    return {name: sum(kernel.stats.cache_hits.values())  # type: ignore[attr-defined]  # numba dispatchers
            for name, kernel in KERNELS.items()}
