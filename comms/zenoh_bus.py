"""Zenoh transport of the gamma messages (docs/design.md sections 2 and 7).

Topology: one router process per fleet opens a Zenoh session in **router** mode,
listening on explicit endpoints; every vehicle opens a **client**-mode session
connected to those endpoints. Multicast and gossip scouting are off, so a vehicle
only ever talks to the router: a star by construction, where no message can bypass
the router's channel model.

Key expressions (``cpf/<fleet>/tx/<id>``, ``rx/<id>``, ``truth/<id>``) are in
comms/zenoh_keys.py, the session settings in comms/zenoh_settings.py, sessions and
what the links share in comms/zenoh_session.py. Payloads are opaque bytes here (the
codec is ``comms.messages``); the router only checks that a sample came in on
``tx/<id>`` of a known vehicle.

Star enforcement: the Zenoh router routes between its clients, so a raw client
subscribed to ``cpf/<fleet>/tx/*`` would see the vehicles' traffic directly. The
``RouterLink`` session therefore carries an access-control policy
(``star_access_control``) under which no ``tx`` sample leaves the router: vehicles
get only what the router delivers on ``rx/<id>``. ``VehicleLink`` subscribes only
to its own ``rx/<id>``.

Process rule: never fork a process after it opened a session (the child hangs);
start children with ``subprocess`` or the ``spawn`` method. Stop the threads that
send before closing a link; a send after close raises ``BusClosedError``.

This module, comms/zenoh_settings.py and comms/zenoh_session.py are the only ones of
the project that import zenoh.
"""
from __future__ import annotations

import json
import threading
import time
from collections import Counter
from collections.abc import Iterable
from typing import NamedTuple

from comms.zenoh_keys import PREFIX, check_fleet, check_vehicle_id, rx_key, truth_key, tx_key
# comms.zenoh_settings sets ZENOH_RUNTIME before zenoh is imported
from comms.zenoh_settings import (DEFAULT_CONNECT_TIMEOUT_S, _endpoints, star_access_control,
                                  zenoh_config)
from comms.zenoh_session import (_WAKE, _check_timeout, _drain, _Link, _matching, _open_client,
                                 _publisher, open_session)

import zenoh  # after ZENOH_RUNTIME is set

_POLL_S = 0.002  # readiness polling period [s]


# ------------------------------------------------------------------------- router

class Truth(NamedTuple):
    """A plant's ground-truth sample as the router receives it (``RouterLink(truth=True)``)."""

    vehicle_id: int
    payload: bytes


class RouterLink(_Link):
    """The router process's side: router-mode session, all ``tx/*`` in, one
    publisher per ``rx/<id>`` out.

    ``receive`` yields ``(vehicle_id, payload)`` in arrival order (per vehicle, the
    order the vehicle sent). Samples on a key that is not ``tx/<id>`` of one of
    ``vehicle_ids`` (``tx/99``, ``tx/abc``, ``tx/01``) are dropped and counted in
    ``dropped["unknown_key"]`` (the offending keys in ``dropped_keys``, at most
    ``MAX_DROPPED_KEYS`` distinct); DELETE samples in ``dropped["delete"]``.

    With ``enforce_star`` (default) the router session carries
    ``star_access_control(fleet)``: nothing sent on ``tx/**`` ever leaves the
    router except through ``deliver``. ``connect_endpoints`` links this router to
    other Zenoh routers (multi-host); they retry in the background.

    With authentication (``auth``, comms/zenoh_auth.py) the router's access control lets
    only vehicle i put on ``tx/<i>``; without it (``zenoh.auth = "off"``) anyone may, and
    only the key names the sender. Either way the codec's sender field is checked against
    the key downstream (comms/router.py).
    """

    MAX_DROPPED_KEYS = 64

    def __init__(self, fleet: str, listen_endpoints: str | Iterable[str],
                 vehicle_ids: Iterable[int], *, connect_endpoints: str | Iterable[str] = (),
                 enforce_star: bool = True, truth: bool = False, auth: dict | None = None):
        super().__init__()
        self.fleet = check_fleet(fleet)
        ids = tuple(vehicle_ids)
        if not ids:
            raise ValueError("vehicle_ids: expected at least one vehicle id")
        for i in ids:
            check_vehicle_id(i)
        if len(set(ids)) != len(ids):
            raise ValueError(f"vehicle_ids {ids}: duplicate ids")
        self.vehicle_ids = tuple(sorted(ids))
        self.dropped: Counter[str] = Counter()
        self.dropped_keys: Counter[str] = Counter()
        self.received = 0   # items handed out by receive()
        self.delivered = 0  # payloads put on rx keys
        self.handler_error: BaseException | None = None
        self._drop_lock = threading.Lock()
        self._handler_lock = threading.Lock()
        self._handler = None
        self._tx_ids = {tx_key(fleet, i): i for i in self.vehicle_ids}
        eps = _endpoints(listen_endpoints, "listen", for_connect=False)
        cfg = zenoh_config("router", eps, _endpoints(connect_endpoints, "connect",
                                                     for_connect=True), auth=auth)
        self.enforce_star = bool(enforce_star)
        if self.enforce_star and not (auth and "access_control" in auth):   # auth: per-user ACL
            cfg.insert_json5("access_control", json.dumps(star_access_control(fleet)))
        t0 = time.perf_counter()
        self._session = open_session(cfg, f"router of fleet {fleet!r} cannot listen on {eps}")
        self.open_time_s = time.perf_counter() - t0
        try:
            self._entities.append(self._session.declare_subscriber(
                f"{PREFIX}/{fleet}/tx/*", self._on_sample))
            if truth:  # ground truth from the plants: receive() then also yields Truth items
                self._truth_ids = {truth_key(fleet, i): i for i in self.vehicle_ids}
                self._entities.append(self._session.declare_subscriber(
                    f"{PREFIX}/{fleet}/truth/*", self._on_truth))
            self._pubs = {i: _publisher(self._session, rx_key(fleet, i))
                          for i in self.vehicle_ids}
            self._entities.extend(self._pubs.values())
        except BaseException:
            self.close()
            raise

    def _on_sample(self, sample: zenoh.Sample) -> None:
        # Runs on Zenoh's threads; must never raise.
        if self._closed:
            return
        try:
            key = str(sample.key_expr)
            vid = self._tx_ids.get(key)
            if vid is None:
                self._drop("unknown_key", key)
            elif sample.kind != zenoh.SampleKind.PUT:
                self._drop("delete", key)
            else:
                self._take((vid, sample.payload.to_bytes()))
        except Exception:  # noqa: BLE001 - a callback must not raise into Zenoh
            self._drop("callback_error", "")

    def _on_truth(self, sample: zenoh.Sample) -> None:
        if self._closed:
            return
        try:
            vid = self._truth_ids.get(str(sample.key_expr))
            if vid is None:
                self._drop("unknown_key", str(sample.key_expr))
            else:
                self._take(Truth(vid, sample.payload.to_bytes()))
        except Exception:  # noqa: BLE001 - a callback must not raise into Zenoh
            self._drop("callback_error", "")

    def _take(self, item) -> None:
        with self._handler_lock:
            if self._handler is None:
                self._queue.put(item)
                return
            self.received += 1
            try:
                self._handler(item)
            except BaseException as exc:  # noqa: BLE001 - kept for the owner's thread
                self.handler_error = exc
                self._handler = None
                self._queue.put(_WAKE)

    def handle_in_callbacks(self, handler) -> None:
        """From now on call ``handler(item)`` for each item right on Zenoh's thread
        (items queued so far first), instead of queueing them for ``receive``.

        Saves the hand-over to the owner's thread (a wake-up and a GIL switch per
        sample): the lockstep router answers the last READY of a tick from the
        thread that read it. Calls are serialized by a lock. A handler that raises
        is dropped (later items queue again); the exception is kept in
        ``handler_error`` and wakes a blocked ``receive``.
        """
        with self._handler_lock:
            for item in _drain(self._queue, 0.0, wait=False):
                self.received += 1
                handler(item)
            self._handler = handler

    def _drop(self, reason: str, key: str) -> None:
        with self._drop_lock:
            self.dropped[reason] += 1
            if key and (key in self.dropped_keys
                        or len(self.dropped_keys) < self.MAX_DROPPED_KEYS):
                self.dropped_keys[key] += 1

    def receive(self, timeout_s: float) -> list[tuple[int, bytes]]:
        """Wait up to ``timeout_s`` for the first ``(vehicle_id, payload)``, then
        return it with everything already queued (no further waiting); [] on timeout.

        After ``close()`` it never waits: it returns what had arrived before the
        close and was not yet taken, then [].
        """
        timeout_s = _check_timeout(timeout_s)
        out = _drain(self._queue, timeout_s, wait=not self._closed)
        self.received += len(out)
        return out

    def deliver(self, vehicle_id: int, payload: bytes) -> None:
        """Put ``payload`` on ``rx/<vehicle_id>``. Raises ``KeyError`` for a vehicle
        not in ``vehicle_ids``, ``BusClosedError`` after close. Delivering to a
        vehicle that is not (yet) subscribed silently goes nowhere: wait for
        ``wait_vehicles`` first."""
        pub = self._pubs.get(vehicle_id)
        if pub is None:
            raise KeyError(f"vehicle {vehicle_id!r} is not in this router's fleet "
                           f"{self.vehicle_ids}")
        self._put(pub, payload, f"deliver to vehicle {vehicle_id}")
        self.delivered += 1

    def connected_vehicles(self) -> frozenset[int]:
        """Vehicles whose ``rx/<id>`` has a subscriber known to the router now.

        For tests and tools: it asks ``matching_status``, which leaves a zenoh 1.10
        session several times slower per message afterwards (see
        ``VehicleLink.is_connected``); the node processes never call it."""
        if self._closed:
            return frozenset()
        return frozenset(i for i, pub in self._pubs.items() if _matching(pub))

    def wait_vehicles(self, timeout_s: float, vehicle_ids: Iterable[int] | None = None) -> bool:
        """Wait until every vehicle of ``vehicle_ids`` (default: all) has subscribed
        to its ``rx`` key, so that ``deliver`` reaches it. False on timeout."""
        deadline = time.monotonic() + _check_timeout(timeout_s)
        want = frozenset(self.vehicle_ids if vehicle_ids is None else vehicle_ids)
        unknown = want - set(self.vehicle_ids)
        if unknown:
            raise ValueError(f"vehicles {sorted(unknown)} are not in this router's fleet "
                             f"{self.vehicle_ids}")
        while True:
            if want <= self.connected_vehicles():
                return True
            if self._closed or time.monotonic() >= deadline:
                return False
            time.sleep(_POLL_S)


# ------------------------------------------------------------------------ vehicle

class VehicleLink(_Link):
    """A vehicle's side: client-mode session, publisher on ``tx/<id>``, subscriber
    on ``rx/<id>``.

    The constructor blocks until the router is reached, retrying for up to
    ``connect_timeout_s`` (so it may start before its router), and raises
    ``BusConnectError`` if no router answered in that time.
    """

    def __init__(self, fleet: str, vehicle_id: int, connect_endpoints: str | Iterable[str],
                 *, connect_timeout_s: float = DEFAULT_CONNECT_TIMEOUT_S, auth: dict | None = None):
        super().__init__()
        self.fleet = check_fleet(fleet)
        self.vehicle_id = check_vehicle_id(vehicle_id)
        self.sent = 0
        self.received = 0
        self.dropped: Counter[str] = Counter()  # "delete", "callback_error" samples
        self._rx_key = rx_key(fleet, vehicle_id)
        t0 = time.perf_counter()
        self._session = _open_client(connect_endpoints, connect_timeout_s,
                                     f"vehicle {vehicle_id} of fleet {fleet!r}", auth)
        self.open_time_s = time.perf_counter() - t0
        try:
            self._entities.append(self._session.declare_subscriber(self._rx_key,
                                                                   self._on_sample))
            self._pub = _publisher(self._session, tx_key(fleet, vehicle_id))
            self._entities.append(self._pub)
        except BaseException:
            self.close()
            raise

    def _on_sample(self, sample: zenoh.Sample) -> None:
        if self._closed:
            return
        try:
            if sample.kind == zenoh.SampleKind.PUT:
                self._queue.put(sample.payload.to_bytes())
            else:
                self.dropped["delete"] += 1  # only Zenoh's one rx thread gets here
        except Exception:  # noqa: BLE001 - a callback must not raise into Zenoh
            self.dropped["callback_error"] += 1

    def send(self, payload: bytes) -> None:
        """Put ``payload`` on ``tx/<id>``; ``BusClosedError`` after close."""
        self._put(self._pub, payload, f"vehicle {self.vehicle_id} send")
        self.sent += 1

    def receive(self, timeout_s: float) -> list[bytes]:
        """Wait up to ``timeout_s`` for the first payload delivered to this vehicle,
        then return it with everything already queued; [] on timeout. After
        ``close()`` it never waits (returns what was left, then [])."""
        timeout_s = _check_timeout(timeout_s)
        out = _drain(self._queue, timeout_s, wait=not self._closed)
        self.received += len(out)
        return out

    def is_connected(self) -> bool:
        """A router is connected to this session.

        Deliberately not ``Publisher.matching_status``: on zenoh 1.10 asking for it
        once leaves the session about 4x slower per message for good (measured: a
        3-vehicle lockstep barrier went from ~100 to ~470 us a tick). A put sent
        before the router's subscription reaches this client may still be dropped,
        so the lockstep protocol re-sends READY until the router answers."""
        if self._closed:
            return False
        try:
            return bool(self._session.info.routers_zid())
        except zenoh.ZError:
            return False

    def wait_connected(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` for ``is_connected()``; False on timeout.

        The router side of readiness (this vehicle's ``rx`` subscriber known to the
        router) is ``RouterLink.wait_vehicles``."""
        deadline = time.monotonic() + _check_timeout(timeout_s)
        while True:
            if self.is_connected():
                return True
            if self._closed or time.monotonic() >= deadline:
                return False
            time.sleep(_POLL_S)


class TruthPublisher(_Link):
    """A plant's client session that publishes its ground truth to the router (for
    distance-dependent delays); nothing is received."""

    def __init__(self, fleet: str, vehicle_id: int, connect_endpoints: str | Iterable[str],
                 *, connect_timeout_s: float = DEFAULT_CONNECT_TIMEOUT_S, auth: dict | None = None):
        super().__init__()
        self._session = _open_client(connect_endpoints, connect_timeout_s,
                                     f"plant {vehicle_id} of fleet {fleet!r}", auth)
        try:
            self._pub = _publisher(self._session, truth_key(fleet, vehicle_id))
            self._entities.append(self._pub)
        except BaseException:
            self.close()
            raise

    def send(self, payload: bytes) -> None:
        self._put(self._pub, payload, "truth")
