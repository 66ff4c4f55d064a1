"""Experiments: the machinery behind ``recipes/`` (:mod:`~hgloc.experiments.recipe`,
:mod:`~hgloc.experiments.variants`) and ``--jobs`` (:mod:`~hgloc.experiments.jobs`).
"""
