"""``python -m mtasp``: the same as the ``mtasp`` command."""

import sys

from mtasp.cli import main

sys.exit(main())
