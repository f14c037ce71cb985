"""FMU ``GinsPlatform``: the gimballed INS under test (docs/design.md §3, §5)."""
from ginscal_fmu.components import GinsPlatformModel
from ginscal_fmu.slave import ModelSlave, keep_alive


class GinsPlatform(ModelSlave):
    """:class:`GinsPlatformModel` as an FMI 2.0 co-simulation slave."""

    model_class = GinsPlatformModel


keep_alive(globals())  # one reference per execution of this script (docs/hosts.md)
