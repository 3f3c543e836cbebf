"""A link that fails does not fail its node: a send that the network refuses (no route,
network down, a full buffer) is counted by reason and the next one goes; a vehicle's
ground-station socket is bound to the address that reaches the ground station."""
from __future__ import annotations

import errno

import pytest

from comms import mavlink_udp
from comms.mavlink_udp import UdpEndpoint, source_address_for


class FlakySocket:
    """A socket whose sends fail with ``errnos`` in turn, then succeed."""

    def __init__(self, real, errnos):
        self.real, self.errnos = real, list(errnos)

    def sendto(self, data, address):
        if self.errnos:
            code = self.errnos.pop(0)
            raise OSError(code, "refused by the test")
        return self.real.sendto(data, address)

    def __getattr__(self, name):
        return getattr(self.real, name)


@pytest.mark.parametrize("codes", [[errno.ENETUNREACH], [errno.EHOSTUNREACH, errno.ENETDOWN],
                                   [errno.ENOBUFS] * 3, [errno.EPERM]])
def test_failed_sends_are_counted_and_the_link_goes_on(codes):
    rx = UdpEndpoint("127.0.0.1", 0)
    tx = UdpEndpoint("127.0.0.1", 0, "127.0.0.1", rx.port)
    try:
        tx._sock = FlakySocket(tx._sock, codes)
        for _ in codes:
            tx.send(b"lost")                                   # no exception
        tx.send(b"through")
        assert [d for d in rx.recv(2.0)] == [b"through"]
        expected = {}
        for code in codes:
            expected["send_" + errno.errorcode[code]] = expected.get("send_" + errno.errorcode[code], 0) + 1
        assert {k: v for k, v in tx.counters.items() if k.startswith("send_")} == expected
        assert tx.counters["sent"] == 1
    finally:
        tx.close()
        rx.close()


def test_the_source_address_is_the_one_that_reaches_the_host():
    assert source_address_for("127.0.0.1") == "127.0.0.1"
    assert source_address_for("localhost").startswith("127.")


def test_no_route_now_binds_any_address(monkeypatch):
    class NoRoute:
        def __init__(self, *a):
            pass

        def connect(self, address):
            raise OSError(errno.ENETUNREACH, "Network is unreachable")

        def close(self):
            pass
    monkeypatch.setattr(mavlink_udp.socket, "socket", NoRoute)
    assert source_address_for("192.0.2.1") == "0.0.0.0"   # TEST-NET: never sent to
