"""Experiments: the machinery behind ``recipes/`` and ``--jobs``.

The recipes' runs and reports are :mod:`~hgloc.experiments.recipe` and
:mod:`~hgloc.experiments.variants`; ``--jobs`` is :mod:`~hgloc.experiments.jobs`.
"""
