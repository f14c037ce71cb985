"""Visualisation in Rerun: a run streamed as it goes, a Monte Carlo batch, their layouts.

Owns :mod:`.options` (where a recording goes; no Rerun import, so the CLI
can offer the options without importing Rerun, which is slow to import), :mod:`.stream`
(a recording to every output at once), :mod:`.arrow` (data in Arrow's memory),
:mod:`.display` (timeline, display units, colours), :mod:`.attitude`
(tilt exaggeration, attitude errors), :mod:`.plan` (what a run shows),
:mod:`.blueprint` (the default layouts), :mod:`.sink` (:class:`~.sink.RerunSink`,
a master sink), :mod:`.mc` (:class:`~.mc.McRecorder`, a batch) and
:mod:`.screenshot` (a saved recording rendered by a headless viewer).

May import: :mod:`ginscal.orchestrator.cosim` (the sink protocol, for types
only) and ``ginscal.components`` declarations (``MODELS``, ``units``) and
rotation math (``transform``); not the Monte Carlo or the CLI.
"""
