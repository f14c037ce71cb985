"""The co-simulation models and analyses (:class:`~ginscal.components.variables.Model` classes), and the kernels' warm-up (docs/design.md §5); the top layer."""
