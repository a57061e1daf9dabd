"""mavguard: a learned safe-flight-envelope monitor and setpoint filter for MAVLink multirotors.

pymavlink picks its protocol from ``MAVLINK20`` when it is first imported; mavguard needs
MAVLink 2 (signing, STATUSTEXT chunks), so this is the one place it is set for the package.
"""

import os

os.environ.setdefault("MAVLINK20", "1")

__version__ = "0.1.0"
