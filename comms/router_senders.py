"""The real-time router's senders: one thread per vehicle puts that vehicle's copies on
``rx/<id>``, so a put that blocks holds up only its own vehicle (docs/deployment.md,
"Across hosts: links that fail").

A put on Zenoh's low-latency transport is written to the link's socket on the caller's
thread. While a boat's link is cut, its dead session is closed on the lease's expiry,
and that close can hold the session for up to SO_LINGER (10 s, comms/zenoh_settings.py);
a put to that boat meanwhile may wait for it. Put on the delivery loop's own thread, such
a put kept the router from hearing and serving the other boats (measured once in a
fresh-clone CI run: boat 1 unheard for 2.66 s, until boat 2's link came back).

``Senders.deliver(dst, payload)`` never blocks: it queues the copy for ``dst``'s thread,
which puts in order (per destination, the order the router released them). A queue that
is full (its thread blocked for ``capacity`` copies) drops its oldest copy, counted in
``dropped`` per vehicle: gamma is a state, the newest one matters. ``close`` waits (a
bounded time) for the queues to empty and counts what was still queued in ``unsent``.
Nothing is dropped without a count; lockstep keeps delivering on its own thread (a tick
waits for its copies anyway).
"""
from __future__ import annotations

import threading
import time
from collections import Counter, deque

#: Copies queued per vehicle before the oldest is dropped: about 50 s of continuous
#: communication to one neighbour at 10 Hz, far more than a lease's worth.
CAPACITY = 512
#: How long ``close`` waits for the queues to empty [s].
CLOSE_WAIT_S = 2.0


class Senders:
    """One sender thread per vehicle in front of ``put(dst, payload)`` (a RouterLink's
    ``deliver``): the delivery loop hands copies over and never waits on a link."""

    def __init__(self, put, vehicle_ids, *, capacity: int = CAPACITY):
        if capacity < 1:
            raise ValueError(f"capacity {capacity!r}: expected at least 1")
        self._put = put
        self.capacity = capacity
        self._queues = {i: deque() for i in vehicle_ids}
        # one lock; each thread waits on its own condition (a copy wakes only its sender),
        # ``close`` on ``_drained`` (told after every put)
        self._lock = threading.Lock()
        self._wake = {i: threading.Condition(self._lock) for i in self._queues}
        self._drained = threading.Condition(self._lock)
        self._closing = False
        self._busy: set[int] = set()   # vehicles whose thread is inside a put
        self.dropped: Counter[int] = Counter()   # oldest copies dropped from a full queue
        self.unsent: Counter[int] = Counter()    # still queued when close gave up waiting
        self.errors: Counter[int] = Counter()    # puts that raised (the link closed, say)
        self.most_queued = 0
        self._threads = [threading.Thread(target=self._run, args=(i,), daemon=True,
                                          name=f"router-sender-{i}") for i in self._queues]
        for t in self._threads:
            t.start()

    def deliver(self, dst: int, payload: bytes) -> None:
        """Queue ``payload`` for ``dst`` (``KeyError`` for a vehicle not in the fleet,
        ``RuntimeError`` after close); never waits on the link."""
        q = self._queues.get(dst)
        if q is None:
            raise KeyError(f"vehicle {dst!r} is not in this router's fleet "
                           f"{tuple(self._queues)}")
        with self._lock:
            if self._closing:
                raise RuntimeError(f"deliver to vehicle {dst}: the senders are closed")
            if len(q) >= self.capacity:
                q.popleft()
                self.dropped[dst] += 1
            q.append(payload)
            self.most_queued = max(self.most_queued, len(q))
            self._wake[dst].notify()

    def _run(self, dst: int) -> None:
        q, wake = self._queues[dst], self._wake[dst]
        while True:
            with self._lock:
                while not q and not self._closing:
                    wake.wait()
                if not q:   # closing, and nothing left for this vehicle
                    return
                payload = q.popleft()
                self._busy.add(dst)
            try:
                self._put(dst, payload)
            except Exception:  # noqa: BLE001 - counted; the other vehicles go on
                self.errors[dst] += 1
            finally:
                with self._lock:
                    self._busy.discard(dst)
                    self._drained.notify_all()

    def idle(self) -> bool:
        """Nothing queued, no put under way."""
        with self._lock:
            return not self._busy and not any(self._queues.values())

    def close(self, wait_s: float = CLOSE_WAIT_S) -> None:
        """Let the threads send what is queued, for at most ``wait_s``; what is left (and a
        put still under way then) is counted in ``unsent`` and dropped. Idempotent. Close
        the link after this."""
        deadline = time.monotonic() + wait_s
        with self._lock:
            if self._closing:
                return
            self._closing = True
            for wake in self._wake.values():
                wake.notify()
            while (self._busy or any(self._queues.values())) and \
                    (left := deadline - time.monotonic()) > 0:
                self._drained.wait(left)
            for i, q in self._queues.items():
                left_over = len(q) + (i in self._busy)   # a put still under way counts
                if left_over:
                    self.unsent[i] += left_over
                q.clear()
            for wake in self._wake.values():   # a thread waiting for work now returns
                wake.notify()

    def stats(self) -> dict:
        """For raw/router.json: per vehicle id (as a string), what never reached Zenoh."""
        return {"sender_dropped": {str(i): n for i, n in sorted(self.dropped.items())},
                "sender_unsent": {str(i): n for i, n in sorted(self.unsent.items())},
                "sender_errors": {str(i): n for i, n in sorted(self.errors.items())},
                "sender_most_queued": self.most_queued}
