"""``python -m mavguard``: the ``mavguard`` command line."""

import sys

from .cli import main

sys.exit(main())
