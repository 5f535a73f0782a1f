"""``python -m marble``: the same as the ``marble`` command."""

import sys

from marble.cli import main

sys.exit(main())
