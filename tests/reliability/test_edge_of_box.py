"""At the edge of the trained box: a held 3.5 rad/s roll request in a lockstep sitl_mock flight with
the Monitor in the loop. The look-ahead holds the vehicle inside the box, the command changes
smoothly, and there is no alternation between a replacement and the fallback."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from mavguard.config import FilterConfig
from mavguard.monitor import MonitorSettings
from mavguard.setpoint_filter import edge_bounds

from .closed_loop import fly

pytestmark = [pytest.mark.integration]
HOLD = (1.0, 3.0)  # the request is held for 2 s


def _held(model, guard: bool):
    settings = MonitorSettings(filter=replace(FilterConfig(), edge_guard=guard))
    flight = fly(model, (3.5, 0.0, 0.0), *HOLD, duration_s=3.5, seed=11, settings=settings)
    flight.decisions = [x for x in flight.decisions if HOLD[0] <= x[0] < HOLD[1]]
    return flight


def test_the_held_roll_request_is_held_inside_the_box_smoothly(quadrotor_model):
    flight = _held(quadrotor_model, guard=True)
    hi = quadrotor_model.box.hi[0]
    roll = np.array([s[1] for s in flight.states])
    sent = np.array([s for _, _, s in flight.decisions])
    steps = np.abs(np.diff(sent[:, 0]))
    actions = [d.action for _, d, _ in flight.decisions]
    print(f"held 3.5 rad/s: max roll {roll.max():.4f} rad (box {hi:.4f}), switches replace<->fallback "
          f"{flight.switches()}, largest command step {steps.max():.3f} rad/s, "
          f"edge replacements {sum(d.reason == 'edge' for _, d, _ in flight.decisions)}")
    assert roll.max() < hi  # the true attitude, not the measured one
    assert roll.max() > hi - 0.1  # it did reach the edge
    assert flight.switches() == 0 and "fallback" not in actions
    assert steps.max() < 0.5  # no jump between the replacement and a level fallback
    assert abs(sent[-10:, 0]).max() < 0.2  # held: the roll rate is near zero at the edge


def test_without_the_look_ahead_the_same_flight_bounces_at_the_edge(quadrotor_model):
    """The flight above is one that needs the look-ahead: off, it leaves the box and alternates."""
    flight = _held(quadrotor_model, guard=False)
    roll = max(s[1] for s in flight.states)
    print(f"no look-ahead: max roll {roll:.4f} rad, switches {flight.switches()}")
    assert roll > quadrotor_model.box.hi[0] and flight.switches() >= 4


def test_edge_bounds_keep_the_predicted_attitude_inside():
    lo, hi = np.array([-1.0, -1.0, -3.0]), np.array([1.0, 1.0, 3.0])
    rate_lo, rate_hi = np.full(3, -4.0), np.full(3, 4.0)
    angles, rates = np.array([0.9, -0.95, 0.0]), np.array([2.0, -1.0, 0.5])
    c_lo, c_hi = edge_bounds(angles, rates, lo, hi, 0.2, 0.05, 0.03, rate_lo, rate_hi)
    g = 0.05 * (1 - np.exp(-0.2 / 0.05))
    for i in (0, 1):  # an angle predicted at the bound lands on the margin
        assert angles[i] + c_hi[i] * (0.2 - g) + rates[i] * g <= hi[i] - 0.03 + 1e-12
        assert angles[i] + c_lo[i] * (0.2 - g) + rates[i] * g >= lo[i] + 0.03 - 1e-12
    assert c_hi[0] < 0.0 < c_lo[1]  # both must turn back
    assert (c_lo[2], c_hi[2]) == (-4.0, 4.0)  # yaw wraps: not bounded
    far = edge_bounds(np.zeros(3), np.zeros(3), lo, hi, 0.2, 0.05, 0.03, rate_lo, rate_hi)
    np.testing.assert_array_equal(far[0], rate_lo) and np.testing.assert_array_equal(far[1], rate_hi)
