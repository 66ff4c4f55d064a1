"""``python -m hgloc``: the same as the ``hgloc`` command (needed under torchrun)."""

import sys

from hgloc.cli.main import main

sys.exit(main())
