"""The pilot's sticks: RC_CHANNELS deflections → demanded body rates, and the envelope warning.

Like an ACRO rate map: ``(1 - expo) x + expo x^3`` of each deflection times the full-stick
rates. In a mode that flies the sticks as rates (``RcConfig.rate_modes``), armed, in the trained
box, a demand the selector would not certify (or whose SVM decision is below
``AlarmConfig.envelope_margin``; with one SVM per QoI, the least part's, in its own SVM's units)
is warned once per excursion, before the vehicle gets there.
"""

from __future__ import annotations

import numpy as np

from .alarms import Event
from .config import RcConfig
from .decode import Sticks
from .errors import SingularAttitudeError
from .kinematics import body_to_euler_rates


class PilotSticks:
    """``update(sticks, t_s, armed, custom_mode, state)`` → events; ``rates_rad_s`` the latest demand."""

    def __init__(self, settings: RcConfig, envelope_margin: float, selector):
        self.settings = settings
        self.envelope_margin = float(envelope_margin)
        self.selector = selector
        self._rates: np.ndarray | None = None
        self._warned = False

    @property
    def rates_rad_s(self) -> np.ndarray | None:
        """The pilot's demanded body rates from the last RC_CHANNELS (rad/s), if any."""
        return None if self._rates is None else self._rates.copy()

    def flies_rates(self, custom_mode: int | None) -> bool:
        """The vehicle's mode flies the sticks as body rates."""
        return custom_mode is not None and custom_mode in self.settings.rate_modes

    def flown_rates_rad_s(self, custom_mode: int | None) -> np.ndarray | None:
        """The demand if the mode flies it, else None (what the health checks take as the pilot's)."""
        return self._rates if self._rates is not None and self.flies_rates(custom_mode) else None

    def update(self, sticks: Sticks | None, t_s: float, armed: bool, custom_mode: int | None, state) -> list[Event]:
        """``sticks`` None: a channel is missing, no demand. ``state`` is the latest `VehicleState`."""
        rc = self.settings
        if sticks is None:
            self._rates = None
            return []
        shaped = [(1.0 - rc.expo) * x + rc.expo * x ** 3 for x in (sticks.roll, sticks.pitch, sticks.yaw)]
        if rc.reverse_pitch:
            shaped[1] = -shaped[1]
        self._rates = np.array(shaped) * np.asarray(rc.max_rates_rad_s, float)
        if not (armed and self.flies_rates(custom_mode) and state is not None and state.in_box):
            self._warned = False
            return []
        angles = state.angles_rad
        try:
            euler = body_to_euler_rates(angles[0], angles[1], *self._rates)
        except SingularAttitudeError:
            return []
        check = self.selector.check(np.concatenate([angles, np.asarray(euler, float)]))
        leaves = (not check.certified) or check.decision < self.envelope_margin
        if leaves and not self._warned:
            self._warned = True
            r = self._rates
            return [Event("envelope", f"MG stick demand leaves envelope {r[0]:.1f} {r[1]:.1f} {r[2]:.1f}", t_s,
                          {"demand_rad_s": [round(float(v), 4) for v in r], "decision": round(check.decision, 4)})]
        if not leaves:
            self._warned = False
        return []
