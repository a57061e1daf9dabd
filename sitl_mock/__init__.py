"""sitl_mock: a mocked MAVLink quadrotor with seeded sensor noise and faults.

The independent oracle for mavguard's tests: it has its own kinematics and
imports neither ``mavguard`` nor ``training``.

Layers, from the inside out:

- ``scenario``   typed, validated configuration loaded from YAML (``Scenario``).
- ``vehicle``    attitude kinematics, the rate loop and the modes (``Vehicle``); pure.
- ``sensors``    what the vehicle reports: noise and scheduled faults (``Sensors``); pure.
- ``pilot``      the scripted RC sticks (``Pilot``); pure.
- ``simulation`` one object stepped on a tick clock that ties the above together,
                 takes decoded messages and returns messages to send (``Simulation``).
- ``truth``      the ground-truth JSON-lines file (``TruthWriter``; schema in its docstring).
- ``codec``      MAVLink bytes <-> the SI-unit messages of ``messages`` (pymavlink as codec only).
- ``transport``, ``tlog``, ``server``   sockets, telemetry logs, the real-time and lockstep loops.
- ``cli``        ``mavguard-sim``.
"""

import os

# pymavlink chooses MAVLink 1 or 2 at import time from this variable; it must be
# set before anything imports pymavlink.
os.environ.setdefault("MAVLINK20", "1")

from sitl_mock.errors import ConnectionStringError, ScenarioError, SimError  # noqa: E402
from sitl_mock.scenario import Scenario, load_scenario, scenario_from_dict  # noqa: E402
from sitl_mock.server import LockstepRunner, RealtimeServer  # noqa: E402
from sitl_mock.simulation import Simulation  # noqa: E402
from sitl_mock.tlog import TlogWriter  # noqa: E402
from sitl_mock.transport import open_link, parse_connection  # noqa: E402
from sitl_mock.truth import TruthWriter, read_truth  # noqa: E402
from sitl_mock.vehicle import Vehicle  # noqa: E402

__all__ = [
    "ConnectionStringError",
    "LockstepRunner",
    "RealtimeServer",
    "Scenario",
    "ScenarioError",
    "SimError",
    "Simulation",
    "TlogWriter",
    "TruthWriter",
    "Vehicle",
    "load_scenario",
    "open_link",
    "parse_connection",
    "read_truth",
    "scenario_from_dict",
]
