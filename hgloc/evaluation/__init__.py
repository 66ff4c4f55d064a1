"""Evaluation: :mod:`~hgloc.evaluation.evaluate` (``predict``, ``evaluate``, ``hgloc eval``), its
output files (:mod:`~hgloc.evaluation.outputs`) and Monte Carlo dropout
(:mod:`~hgloc.evaluation.uncertainty`).
"""
