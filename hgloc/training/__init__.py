"""Training: :mod:`~hgloc.training.config` (``TrainConfig``), :mod:`~hgloc.training.train` (checks
and building), :mod:`~hgloc.training.loop` (epochs, steps, checkpoint policy, exact resume),
validation, divergence, precision, distributed, signals (preemption) and the run folder."""
