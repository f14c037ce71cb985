"""The slave scripts, one per FMU (docs/design.md §5).

Each script declares only its :class:`~ginscal.fmus.slave.ModelSlave`
subclass, named after the model identifier, and calls ``keep_alive``. The
scripts import ``ginscal_fmu``, the package the build bundles into each FMU,
so they run inside an FMU (or while it is built), not from the source tree.
File names are unique to the project because Python shares modules per
process (docs/hosts.md).
"""
