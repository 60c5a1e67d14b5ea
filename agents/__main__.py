"""``python -m agents``: the ``drone-rad`` command line."""

import sys

from agents.cli import main

sys.exit(main())
