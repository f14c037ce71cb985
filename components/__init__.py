"""FMI-free model code: Earth model, INS run, sensor errors, calibration filters.

Nothing here imports an FMI library; the FMU slaves and the direct backend
both drive the :class:`~ginscal.components.variables.Model` classes listed in
:data:`MODELS`. Imports inside this package are relative, so that the FMUs can
bundle it under a name of their own.
"""
from .analyses import BatchCalibrationModel
from .filters import CalibrationFilterModel
from . import gain_sequence  # noqa: F401  with the package: the filters import it at construction, and an FMU's
# copy of this package must be whole while its folder exists (fmpy's simulate_fmu deletes it after the run)
from .platform_models import GinsPlatformModel, TrueModelModel

MODELS = {m.name: m for m in (GinsPlatformModel, TrueModelModel, CalibrationFilterModel, BatchCalibrationModel)}
"""Model identifier → model class: the co-simulation models the project ships as FMUs
(``kind == "cosim"``) and the post-run analyses (``kind == "analysis"``, not FMUs;
:mod:`.analyses`)."""
