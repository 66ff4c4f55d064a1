"""Deployment: the network with its preprocessing, ``hgloc export`` and ``hgloc localize``.

The network with its preprocessing is :mod:`~hgloc.deploy.model`; ``hgloc export`` is
:mod:`~hgloc.deploy.export` and ``hgloc localize`` :mod:`~hgloc.deploy.localize`.
"""
