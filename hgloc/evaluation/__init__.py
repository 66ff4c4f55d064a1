"""Evaluation: predictions over a prepared split, their scores and the files they write.

:mod:`~hgloc.evaluation.evaluate` (``predict``, ``evaluate``, ``hgloc eval``), its output files
(:mod:`~hgloc.evaluation.outputs`) and Monte Carlo dropout
(:mod:`~hgloc.evaluation.uncertainty`).
"""
