"""The ``hgloc`` command: :mod:`~hgloc.cli.main` (the subcommands), :mod:`~hgloc.cli.argv` (a
configuration back into a command line) and :mod:`~hgloc.cli.demo` (``hgloc demo``)."""
