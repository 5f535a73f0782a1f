"""``python -m marble``: the same as the ``marble`` command."""

import sys

from marble.tools.cli import main

sys.exit(main())
