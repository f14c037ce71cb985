"""FMI-free model code, in layers (docs/design.md §7; ``python -m ginscal.components._layout``):

- the base, this folder's modules: :mod:`.compiled` (numba, a leaf), :mod:`.units`,
  :mod:`.variables` (the declarations of models' variables), :mod:`.linalg`;
- :mod:`.physics`: the Earth, rotations, sensor errors, the INS and its
  tangent-linear model, the error model, the platform's declared parameters;
- :mod:`.estimation`: the Kalman numerics and filter steps, the batch
  estimator, the Cramér–Rao bound;
- :mod:`.models`: the :class:`~ginscal.components.variables.Model` classes of
  the FMUs and analyses, listed in :data:`MODELS`.

A layer imports only the layers before it, never one after it, not even
inside a function (``tests/test_layout.py``). Nothing here imports an FMI
library; the FMU slaves and the direct backend both drive the models.
Imports inside this package are relative, so that the FMUs can bundle it
under a name of their own.
"""
from .models.analyses import BatchCalibrationModel
from .models.calibration_filter import CalibrationFilterModel
from .models.platform import GinsPlatformModel, TrueModelModel

MODELS = {m.name: m for m in (GinsPlatformModel, TrueModelModel, CalibrationFilterModel, BatchCalibrationModel)}
"""Model identifier → model class: the co-simulation models the project ships as FMUs
(``kind == "cosim"``) and the post-run analyses (``kind == "analysis"``, not FMUs;
:mod:`.analyses`)."""
