"""``python -m enclose``: the same as the ``enclose`` script."""

import sys

from enclose.cli import main

sys.exit(main())
