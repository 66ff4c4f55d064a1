"""The ``hgloc`` command.

The subcommands are :mod:`~hgloc.cli.main`'s; ``hgloc demo`` is :mod:`~hgloc.cli.demo`.
"""
