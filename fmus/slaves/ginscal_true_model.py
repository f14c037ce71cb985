"""FMU ``TrueModel``: the error-free model of the same INS test (docs/design.md §1, §5)."""
from ginscal_fmu.components import TrueModelModel
from ginscal_fmu.slave import ModelSlave, keep_alive


class TrueModel(ModelSlave):
    """:class:`TrueModelModel` as an FMI 2.0 co-simulation slave."""

    model_class = TrueModelModel


keep_alive(globals())  # one reference per execution of this script (docs/hosts.md)
