"""The ``hgloc`` command: :mod:`~hgloc.cli.main` (the subcommands) and :mod:`~hgloc.cli.demo` (``hgloc demo``)."""
