"""Deployment: the network with its preprocessing (:mod:`~hgloc.deploy.model`), ``hgloc export``
(:mod:`~hgloc.deploy.export`) and ``hgloc localize`` (:mod:`~hgloc.deploy.localize`).
"""
