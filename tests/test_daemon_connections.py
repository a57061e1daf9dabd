"""Connection strings as pymavlink and MAVProxy write them (no sockets)."""

from __future__ import annotations

import pytest

from mavguard.errors import LinkError
from mavguard.link import Endpoint, parse_connection


@pytest.mark.parametrize("text, want", [
    ("udpin:0.0.0.0:14550", Endpoint("udpin", "0.0.0.0", 14550, text="udpin:0.0.0.0:14550")),
    ("udp:127.0.0.1:14540", Endpoint("udpin", "127.0.0.1", 14540, text="udp:127.0.0.1:14540")),
    ("udpout:10.0.0.2:14550", Endpoint("udpout", "10.0.0.2", 14550, text="udpout:10.0.0.2:14550")),
    ("tcp:127.0.0.1:5760", Endpoint("tcp", "127.0.0.1", 5760, text="tcp:127.0.0.1:5760")),
    ("tcpin:0.0.0.0:5760", Endpoint("tcpin", "0.0.0.0", 5760, text="tcpin:0.0.0.0:5760")),
    ("/dev/ttyACM0,921600", Endpoint("serial", device="/dev/ttyACM0", baud=921600, text="/dev/ttyACM0,921600")),
    ("/dev/serial/by-id/usb-ArduPilot", Endpoint("serial", device="/dev/serial/by-id/usb-ArduPilot", baud=57600,
                                                 text="/dev/serial/by-id/usb-ArduPilot")),
    ("serial:/dev/ttyAMA0:115200", Endpoint("serial", device="/dev/ttyAMA0", baud=115200, text="serial:/dev/ttyAMA0:115200")),
])
def test_parses(text, want):
    assert parse_connection(text, default_baud=57600) == want


@pytest.mark.parametrize("text, pattern", [
    ("", "empty"),
    ("udpin:14550", "HOST:PORT"),
    ("udpout:host:99999", "outside 0..65535"),
    ("udpout:host:0", "cannot be reached"),
    ("tcp:host:port", "is not a number"),
    ("bogus:1:2", "unknown scheme"),
    ("ttyUSB0", "not a connection string"),
    ("/dev/ttyUSB0,fast", "baud rate 'fast'"),
])
def test_refuses_with_a_message(text, pattern):
    with pytest.raises(LinkError, match=pattern):
        parse_connection(text)
