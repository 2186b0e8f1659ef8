"""``python -m selfplay``: the same as the ``selfplay`` command."""

import sys

from selfplay.cli import main

sys.exit(main())
