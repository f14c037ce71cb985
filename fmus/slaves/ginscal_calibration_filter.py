"""FMU ``CalibrationFilter``: the calibration Kalman filter (docs/design.md §4, §5)."""
from ginscal_fmu.components.models.calibration_filter import CalibrationFilterModel
from ginscal_fmu.slave import ModelSlave, keep_alive


class CalibrationFilter(ModelSlave):
    """:class:`CalibrationFilterModel` as an FMI 2.0 co-simulation slave."""

    model_class = CalibrationFilterModel


keep_alive(globals())  # one reference per execution of this script (docs/hosts.md)
