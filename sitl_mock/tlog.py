"""Telemetry logs (.tlog): each packet preceded by its time, 8 bytes big-endian microseconds.

That is the format pymavlink's ``mavlogfile`` (``mavutil.mavlink_connection("x.tlog")``),
MAVProxy and QGroundControl read. In lockstep the times come from the virtual clock
(microseconds since the simulator started), so equal runs give equal files.
"""

from __future__ import annotations

import struct
from pathlib import Path


class TlogWriter:
    """Appends timestamped packets to a .tlog file."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._file = open(self.path, "wb")

    def write(self, t_us: int, packet: bytes) -> None:
        self._file.write(struct.pack(">Q", t_us) + packet)

    def flush(self) -> None:
        self._file.flush()

    def close(self) -> None:
        self._file.close()
