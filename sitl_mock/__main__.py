"""``python -m sitl_mock`` is ``mavguard-sim``."""

from sitl_mock.cli import main

raise SystemExit(main())
