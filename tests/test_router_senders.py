"""The real-time router's sender threads (comms/router_senders.py): a put that blocks holds
up only its own vehicle, order is kept per vehicle, and every copy that never reached
the link is counted. Every wait is bounded."""
from __future__ import annotations

import threading
import time

import pytest

from comms.router_senders import Senders


class FakeLink:
    """``deliver(dst, payload)`` that records, and blocks for the vehicles in ``stuck``
    until ``release`` is set; raises for the payloads in ``bad``."""

    def __init__(self, stuck=(), bad=()):
        self.got: dict[int, list] = {}
        self.stuck, self.bad = set(stuck), set(bad)
        self.release = threading.Event()
        self.entered = threading.Event()
        self.lock = threading.Lock()

    def deliver(self, dst, payload):
        if dst in self.stuck:
            self.entered.set()
            assert self.release.wait(10.0)
        if payload in self.bad:
            raise RuntimeError("the link refused it")
        with self.lock:
            self.got.setdefault(dst, []).append(payload)


def wait_for(pred, timeout_s=5.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.005)
    return pred()


def stuck_senders(first: bytes, capacity: int = 512):
    """Senders for vehicles 1 and 2 whose thread for 2 is inside a put (of ``first``)
    that blocks until ``link.release`` is set."""
    link = FakeLink(stuck={2})
    senders = Senders(link.deliver, [1, 2], capacity=capacity)
    senders.deliver(2, first)
    assert link.entered.wait(5.0)
    return link, senders


def test_every_copy_reaches_its_vehicle_in_the_order_it_was_handed_over():
    link = FakeLink()
    senders = Senders(link.deliver, [1, 2, 3])
    for n in range(200):
        senders.deliver(1 + n % 3, b"%d" % n)
    assert wait_for(senders.idle)
    senders.close()
    for dst in (1, 2, 3):
        assert link.got[dst] == [b"%d" % n for n in range(200) if 1 + n % 3 == dst]
    assert senders.stats() == {"sender_dropped": {}, "sender_unsent": {}, "sender_errors": {},
                               "sender_most_queued": senders.most_queued}


def test_a_put_that_blocks_holds_up_only_its_own_vehicle():
    link, senders = stuck_senders(b"to the dead link")
    try:
        t0 = time.monotonic()
        for n in range(50):
            senders.deliver(1, b"%d" % n)
            senders.deliver(2, b"queued %d" % n)
        handing_over = time.monotonic() - t0
        assert wait_for(lambda: len(link.got.get(1, [])) == 50), link.got
        assert handing_over < 1.0   # deliver never waited on vehicle 2's put
        assert 2 not in link.got
    finally:
        link.release.set()
    assert wait_for(senders.idle)
    assert link.got[2] == [b"to the dead link"] + [b"queued %d" % n for n in range(50)]
    senders.close()


def test_a_full_queue_drops_its_oldest_copies_and_counts_them():
    link, senders = stuck_senders(b"first", capacity=4)   # its thread blocks on "first"
    for n in range(10):
        senders.deliver(2, b"%d" % n)
    assert senders.dropped[2] == 6 and senders.most_queued == 4
    link.release.set()
    assert wait_for(senders.idle)
    assert link.got[2] == [b"first", b"6", b"7", b"8", b"9"]   # gamma is a state: the newest
    senders.close()
    assert senders.stats()["sender_dropped"] == {"2": 6}


def test_close_gives_up_on_a_blocked_put_within_its_wait_and_counts_what_is_left():
    link, senders = stuck_senders(b"blocked")
    try:
        senders.deliver(2, b"waiting 1")
        senders.deliver(2, b"waiting 2")
        senders.deliver(1, b"fine")
        t0 = time.monotonic()
        senders.close(wait_s=0.3)
        took = time.monotonic() - t0
    finally:
        link.release.set()
    assert 0.25 <= took < 2.0, took
    assert senders.unsent == {2: 3}   # two queued and the put under way
    assert link.got[1] == [b"fine"]
    with pytest.raises(RuntimeError, match="closed"):
        senders.deliver(1, b"late")
    senders.close()   # idempotent


def test_a_put_that_raises_is_counted_and_the_next_copies_still_go():
    link = FakeLink(bad={b"poison"})
    senders = Senders(link.deliver, [7])
    for payload in (b"a", b"poison", b"b"):
        senders.deliver(7, payload)
    assert wait_for(senders.idle)
    senders.close()
    assert link.got[7] == [b"a", b"b"]
    assert senders.stats()["sender_errors"] == {"7": 1}


@pytest.mark.parametrize("dst", [0, 4, -1, "1", None, 1.5])
def test_a_copy_for_a_vehicle_outside_the_fleet_is_refused_at_once(dst):
    senders = Senders(FakeLink().deliver, [1, 2, 3])
    try:
        with pytest.raises(KeyError, match="not in this router's fleet"):
            senders.deliver(dst, b"x")
    finally:
        senders.close()


@pytest.mark.parametrize("capacity", [0, -5])
def test_a_queue_without_room_is_refused(capacity):
    with pytest.raises(ValueError, match="capacity"):
        Senders(FakeLink().deliver, [1], capacity=capacity)
