"""The loopback ports the commands and the tests hand out (`mavguard.ports`)."""

from __future__ import annotations

import socket

from mavguard.ports import LOWEST, PortPicker, below_ephemeral, ephemeral_low


def test_the_slices_lie_below_the_ephemeral_range_and_do_not_overlap():
    low = ephemeral_low()
    whole, first, second = below_ephemeral(), below_ephemeral(0, 2), below_ephemeral(1, 2)
    if low is None or low - LOWEST < 2_000:
        assert whole is None and first is None
        return
    assert whole.start == LOWEST and whole.stop <= low
    assert first.start == LOWEST and first.stop == second.start and second.stop <= low
    assert not set(first) & set(second)


def test_a_bound_port_is_skipped_and_each_port_is_handed_out_once_per_pass():
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(3)]
    for s in socks:
        s.bind(("127.0.0.1", 0))
    first, taken, last = (s.getsockname()[1] for s in socks)
    socks[0].close(), socks[2].close()  # the middle one stays bound
    try:
        picker = PortPicker([first, taken, last], start=1)  # it starts at the taken one
        got = [picker.free(socket.SOCK_DGRAM) for _ in range(2)]
        every_one_taken = PortPicker([taken, taken]).free(socket.SOCK_DGRAM)
    finally:
        socks[1].close()
    assert got == [last, first]
    assert every_one_taken not in (taken, 0)  # bind(0)'s


def test_with_no_slice_a_port_comes_from_the_kernel_and_binds():
    port = PortPicker(None).free(socket.SOCK_STREAM)
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", port))
    assert port > 0
