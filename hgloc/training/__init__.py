"""Training: ``hgloc train``, its configuration, loop, checkpoints and run folder.

:mod:`~hgloc.training.config` (``TrainConfig``), :mod:`~hgloc.training.train` (checks
and building), :mod:`~hgloc.training.loop` (epochs, steps, exact resume),
:mod:`~hgloc.training.checkpoints` (checkpoint policy), validation, divergence, precision,
distributed, signals (preemption) and the run folder.
"""
