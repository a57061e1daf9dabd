"""The scripted pilot: stick positions as a function of time, from the scenario's keyframes.

Sticks are normalized: roll, pitch, yaw in [-1, 1] (positive = roll right, nose up, yaw right),
throttle in [0, 1]. Before the first keyframe the sticks are centred with throttle 0; after the
last they hold it. ``codec.py`` maps them to RC channels 1-4 (AETR) in microseconds.
"""

from __future__ import annotations

import bisect

from sitl_mock.scenario import PilotConfig

Sticks = tuple[float, float, float, float]


class Pilot:
    """Evaluates the stick profile at a time."""

    def __init__(self, config: PilotConfig) -> None:
        self.config = config
        self._times = [k.t_s for k in config.keyframes]
        self._values = [(k.roll, k.pitch, k.yaw, k.throttle) for k in config.keyframes]

    def sticks(self, t_s: float) -> Sticks:
        i = bisect.bisect_right(self._times, t_s)
        if i == 0:
            return (0.0, 0.0, 0.0, 0.0)
        if i == len(self._times) or self.config.interpolation == "step":
            return self._values[i - 1]
        t0, t1 = self._times[i - 1], self._times[i]
        w = (t_s - t0) / (t1 - t0)
        a, b = self._values[i - 1], self._values[i]
        return tuple(x + (y - x) * w for x, y in zip(a, b))  # type: ignore[return-value]
