"""The ground-truth file: one JSON object per line, flushed as it is written.

Schema version 1. Every line has ``"kind"`` and ``"t_s"`` (seconds since the simulator
started, on its own clock: the virtual clock in lockstep, elapsed wall time in real time).
In real-time mode every line also has ``"wall_s"`` (Unix time when it was written).
Angles are in rad, rates in rad/s, thrust normalized; non-finite numbers are written as
``null`` (and, for setpoints, named in ``"nonfinite"``), so the file is strict JSON.
Lines appear in time order. Kinds:

``start`` (first line)
    ``schema`` (1), ``scenario`` (name), ``seed``, ``lockstep`` (bool), ``autopilot``
    (``px4``/``ardupilot``), ``sysid``, ``compid``, ``physics_rate_hz``, ``attitude_rate_hz``,
    ``rate_time_constant_s`` ([roll, pitch, yaw]), ``offboard_timeout_s``,
    ``sensors`` ({``gyro_noise_rad_s``, ``attitude_noise_rad``}), ``faults`` (the schedule:
    list of {``index``, ``fault``, ``start_s``, ``end_s``, ...the fault's parameters}).
``state`` (one per ATTITUDE sample, including samples suppressed by a dropout)
    ``armed``, ``mode``, ``control`` (``disarmed`` | ``offboard`` | ``offboard_timeout`` |
    ``stabilized`` | ``acro``), ``true`` ({``roll_rad``, ``pitch_rad``, ``yaw_rad``,
    ``p_rad_s``, ``q_rad_s``, ``r_rad_s``}), ``euler_rates`` ({``roll_rad_s``,
    ``pitch_rad_s``, ``yaw_rad_s``} or null at gimbal lock), ``cmd`` ({``p_rad_s``,
    ``q_rad_s``, ``r_rad_s``}: the rate loop's command), ``thrust``, ``meas`` (the six
    fields as sent in ATTITUDE, or null when none was sent), ``sent`` (bool), ``sticks``
    ({``roll``, ``pitch``, ``yaw``, ``throttle``}).
``setpoint`` (every SET_ATTITUDE_TARGET received, and every scripted one)
    ``source`` (``link``/``script``), ``sysid``, ``compid`` (the sender's),
    ``target_system``, ``target_component``, ``type_mask``, ``q`` ([w, x, y, z]),
    ``p_rad_s``, ``q_rad_s``, ``r_rad_s``, ``thrust``, ``thrust_body`` ([x, y, z]),
    ``sender_time_s`` (its ``time_boot_ms`` / 1000), ``fields`` (the message's raw fields,
    MAVLink names and units), ``nonfinite`` (names of NaN/inf fields), ``accepted`` (taken
    as the offboard setpoint), ``reason`` (why or why not), ``in_control`` (accepted while
    armed in the offboard mode, so it drives the vehicle).
``command`` (every COMMAND_LONG/COMMAND_INT/SET_MODE handled)
    ``source``, ``sysid``, ``compid``, ``command`` (MAV_CMD id; 11 for SET_MODE), ``name``,
    ``params`` (7 numbers), ``result`` (MAV_RESULT), ``reason``.
``armed``
    ``armed`` (bool), ``source``, ``sysid``, ``compid`` (who asked).
``mode``
    ``mode`` (name), ``previous``, ``custom_mode`` (as in HEARTBEAT), ``source``, ``sysid``,
    ``compid``.
``control``
    ``control``, ``previous``: what the vehicle does changed, e.g. to ``offboard_timeout``
    when setpoints stopped for ``offboard_timeout_s`` (it levels).
``fault``
    ``phase`` (``start``/``end``), ``index``, ``fault`` (``noise`` | ``bias`` | ``drift`` |
    ``stuck`` | ``dropout`` | ``spoof``), ``scheduled_s`` (the scenario's ``start_s`` or
    ``end_s`` for this phase; ``t_s`` is the first physics tick at or after it), ``start_s``,
    ``end_s``, and the fault's parameters
    (``sensor``, ``axes`` names, ``factor``, ``value``, ``rate``, ``sysid``, ``compid``, ...).
``spoof``
    ``sysid``, ``compid``, ``message`` (``ATTITUDE``/``HEARTBEAT``): one per spoofed message.
``peer``
    ``sysid``, ``compid``, ``mav_type``, ``autopilot``: first HEARTBEAT from a new sender.
``end`` (last line, when the run stops cleanly)
    ``reason`` (``duration``/``signal``/``shutdown``), ``counts`` (messages sent and received).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Callable

SCHEMA_VERSION = 1


def strict_json(value: Any) -> Any:
    """``value`` with non-finite floats replaced by None and tuples by lists."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: strict_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [strict_json(v) for v in value]
    return value


class TruthWriter:
    """Appends records to a JSON-lines file, one flush per line.

    ``wall_clock`` (e.g. ``time.time``) adds ``wall_s`` to each record; leave it None in
    lockstep so that the file depends only on the scenario and seed.
    """

    def __init__(self, path: str | Path, wall_clock: Callable[[], float] | None = None) -> None:
        self.path = Path(path)
        self.wall_clock = wall_clock
        self._file = open(self.path, "w", encoding="utf-8")

    def __call__(self, record: dict[str, Any]) -> None:
        self.write(record)

    def write(self, record: dict[str, Any]) -> None:
        if self._file.closed:
            return
        if self.wall_clock is not None:
            record = {**record, "wall_s": self.wall_clock()}
        self._file.write(json.dumps(strict_json(record), allow_nan=False,
                                    separators=(",", ":")) + "\n")
        self._file.flush()

    def close(self) -> None:
        self._file.close()


def read_truth(path: str | Path) -> list[dict[str, Any]]:
    """All records of a truth file (a partial last line, from a live writer, is skipped)."""
    records = []
    for line in Path(path).read_text(encoding="utf-8").splitlines():
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return records
