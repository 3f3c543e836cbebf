"""Zenoh transport of the gamma messages (docs/design.md sections 2 and 7).

Topology: one router process per fleet opens a Zenoh session in **router** mode,
listening on explicit endpoints; every vehicle opens a **client**-mode session
connected to those endpoints. Multicast and gossip scouting are off, so a vehicle
only ever talks to the router: a star by construction, where no message can bypass
the router's channel model.

Key expressions, under one fleet prefix:

- ``cpf/<fleet>/tx/<id>``: everything vehicle ``<id>`` sends (vehicle -> router);
- ``cpf/<fleet>/rx/<id>``: everything delivered to vehicle ``<id>`` (router -> vehicle).

Every publisher is reliable, uses ``CongestionControl.BLOCK`` (the default DROP loses
messages at high rate) and one priority (``Priority.DATA``), so that Zenoh keeps
the order of everything one session sends (a vehicle's lockstep fence, put after
its subscription is declared, reaches the router after that declaration).

Payloads are opaque bytes here (the codec is ``comms.messages``); the router only
checks that a sample came in on ``tx/<id>`` of a known vehicle.

Star enforcement: the Zenoh router routes between its clients, so a raw client
subscribed to ``cpf/<fleet>/tx/*`` would see the vehicles' traffic directly. The
``RouterLink`` session therefore carries an access-control policy
(``star_access_control``) under which no ``tx`` sample leaves the router: vehicles
get only what the router delivers on ``rx/<id>``. ``VehicleLink`` subscribes only
to its own ``rx/<id>``.

Process rule: never fork a process after it opened a session (the child hangs);
start children with ``subprocess`` or the ``spawn`` method. Stop the threads that
send before closing a link; a send after close raises ``BusClosedError``.

This is the only module of the project that imports zenoh.
"""
from __future__ import annotations

import json
import math
import os
import queue
import re
import threading
import time
from collections import Counter
from collections.abc import Iterable
from typing import NamedTuple

#: Zenoh's tokio runtimes: by default rx, tx, net and acc each get their own worker
#: threads, so one sample crosses several threads in each process. Handing them all
#: over to the one ``app`` runtime halves the context switches of a lockstep run
#: (measured: 44 -> 23 per tick for 7 processes) and cuts the barrier's wall time
#: by about a third. Read once, when the first session opens; set ZENOH_RUNTIME
#: yourself to override.
ZENOH_RUNTIME = "(rx: (handover: app), tx: (handover: app), net: (handover: app), " \
                "acc: (handover: app))"
os.environ.setdefault("ZENOH_RUNTIME", ZENOH_RUNTIME)

import zenoh  # noqa: E402 - after ZENOH_RUNTIME is set

PREFIX = "cpf"
MODES = ("router", "client")
#: Link protocols accepted in endpoints. UDP is refused: a Zenoh unicast UDP link is
#: best effort, and this bus promises that nothing is lost.
PROTOCOLS = ("tcp", "tls", "quic", "ws")
DEFAULT_CONNECT_TIMEOUT_S = 10.0
#: Client connect retry policy (``connect/retry``): first retry after 50 ms, then
#: doubling up to 500 ms, so a client started before its router joins within about
#: half a second of the router coming up.
RETRY_PERIOD_INIT_MS = 50
RETRY_PERIOD_MAX_MS = 500
RETRY_PERIOD_INCREASE_FACTOR = 2.0
MAX_VEHICLE_ID = 0xFFFF  # the wire format's sender field is u16; 0 is the router
_POLL_S = 0.002  # readiness polling period [s]

_PRIORITY = zenoh.Priority.DATA
_CONGESTION = zenoh.CongestionControl.BLOCK
_RELIABILITY = zenoh.Reliability.RELIABLE

_FLEET_RE = re.compile(r"[A-Za-z0-9_.-]+")
_ENDPOINT_RE = re.compile(
    r"(?P<proto>[a-z][a-z0-9-]*)/"
    r"(?P<host>\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9](?:[A-Za-z0-9.-]*[A-Za-z0-9])?)"
    r":(?P<port>[0-9]{1,5})"
    r"(?P<config>#[^\s#]+)?")


class BusError(RuntimeError):
    """Base of the errors of this module."""


class BusConnectError(BusError, ConnectionError):
    """A session could not be opened: no router answered in time, or a listen
    endpoint could not be bound (port in use, bad address)."""


class BusClosedError(BusError):
    """send/deliver on a link that was closed."""


# --------------------------------------------------------------------------- keys

def check_fleet(fleet: str) -> str:
    if not isinstance(fleet, str) or not _FLEET_RE.fullmatch(fleet):
        raise ValueError(f"fleet name {fleet!r}: expected one key chunk of letters, digits, "
                         f"'_', '.' or '-' (no '/', '*', '$', '?', '#' or spaces)")
    return fleet


def check_vehicle_id(vehicle_id: int) -> int:
    if isinstance(vehicle_id, bool) or not isinstance(vehicle_id, int) \
            or not 1 <= vehicle_id <= MAX_VEHICLE_ID:
        raise ValueError(f"vehicle id {vehicle_id!r}: expected an int in 1..{MAX_VEHICLE_ID} "
                         f"(0 is the router)")
    return vehicle_id


def tx_key(fleet: str, vehicle_id: int) -> str:
    """Key of everything vehicle ``vehicle_id`` sends: ``cpf/<fleet>/tx/<id>``."""
    return f"{PREFIX}/{check_fleet(fleet)}/tx/{check_vehicle_id(vehicle_id)}"


def truth_key(fleet: str, vehicle_id: int) -> str:
    """``cpf/<fleet>/truth/<id>``: plant -> router ground truth (never leaves the router)."""
    return f"{PREFIX}/{check_fleet(fleet)}/truth/{check_vehicle_id(vehicle_id)}"


def rx_key(fleet: str, vehicle_id: int) -> str:
    """Key of everything delivered to vehicle ``vehicle_id``: ``cpf/<fleet>/rx/<id>``."""
    return f"{PREFIX}/{check_fleet(fleet)}/rx/{check_vehicle_id(vehicle_id)}"


# ------------------------------------------------------------------------- config

def check_endpoint(endpoint: str, *, for_connect: bool = False) -> str:
    """Validate ``proto/host:port`` (optionally ``#zenoh-endpoint-config``)."""
    if not isinstance(endpoint, str):
        raise ValueError(f"endpoint {endpoint!r}: expected a string 'proto/host:port'")
    m = _ENDPOINT_RE.fullmatch(endpoint)
    if m is None:
        raise ValueError(f"endpoint {endpoint!r}: expected 'proto/host:port', "
                         f"e.g. 'tcp/127.0.0.1:7447' (IPv6 hosts in brackets)")
    proto, port = m["proto"], int(m["port"])
    if proto not in PROTOCOLS:
        why = " (UDP links are best effort; this bus must not lose messages)" \
            if proto == "udp" else ""
        raise ValueError(f"endpoint {endpoint!r}: protocol {proto!r} not allowed{why}; "
                         f"allowed: {', '.join(PROTOCOLS)}")
    if port > 65535 or (for_connect and port == 0):
        lo = 1 if for_connect else 0
        raise ValueError(f"endpoint {endpoint!r}: port {port} out of range {lo}..65535")
    return endpoint


def _endpoints(value: str | Iterable[str], what: str, *, for_connect: bool) -> list[str]:
    if isinstance(value, str):
        value = (value,)
    try:
        items = list(value)
    except TypeError:
        raise ValueError(f"{what} endpoints {value!r}: expected a string or a list of "
                         f"strings") from None
    return [check_endpoint(e, for_connect=for_connect) for e in items]


def zenoh_config(mode: str, listen: str | Iterable[str] = (),
                 connect: str | Iterable[str] = (), *,
                 connect_timeout_s: float = DEFAULT_CONNECT_TIMEOUT_S,
                 auth: dict | None = None) -> zenoh.Config:
    """A Zenoh config for this bus: explicit endpoints, no multicast, no gossip.

    ``mode="router"`` needs at least one ``listen`` endpoint (it may also
    ``connect`` to other routers, which it retries in the background forever,
    Zenoh's router default); ``scouting/delay`` is 0 so the router opens in a few ms
    instead of about 0.5 s; a listen endpoint that cannot be bound fails the open at
    once (``listen/timeout_ms`` 0, ``listen/exit_on_failure`` true).

    ``mode="client"`` needs at least one ``connect`` endpoint and no ``listen``
    endpoint. Opening it retries the connection (50 ms, doubling up to 500 ms)
    for up to ``connect_timeout_s`` and then fails (``zenoh.open`` raises; the links
    wrap that in ``BusConnectError``), so a client may be started a moment before its
    router.
    """
    if mode not in MODES:
        raise ValueError(f"mode {mode!r}: expected one of {', '.join(MODES)}")
    listen_eps = _endpoints(listen, "listen", for_connect=False)
    connect_eps = _endpoints(connect, "connect", for_connect=True)
    if mode == "router" and not listen_eps:
        raise ValueError("mode 'router' needs at least one listen endpoint "
                         "(e.g. 'tcp/127.0.0.1:7447'); Zenoh's default would listen on "
                         "every interface")
    if mode == "client":
        if listen_eps:
            raise ValueError(f"mode 'client' takes no listen endpoints, got {listen_eps}")
        if not connect_eps:
            raise ValueError("mode 'client' needs at least one connect endpoint "
                             "(the router's, e.g. 'tcp/127.0.0.1:7447')")
    if isinstance(connect_timeout_s, bool) or not isinstance(connect_timeout_s, (int, float)) \
            or not math.isfinite(connect_timeout_s) or not 0 < connect_timeout_s <= 3600:
        raise ValueError(f"connect_timeout_s {connect_timeout_s!r}: expected a number of "
                         f"seconds in (0, 3600]")

    cfg = zenoh.Config()

    def put(key: str, value) -> None:
        cfg.insert_json5(key, json.dumps(value))

    put("mode", mode)
    put("listen/endpoints", listen_eps)
    put("connect/endpoints", connect_eps)
    put("scouting/multicast/enabled", False)
    put("scouting/gossip/enabled", False)
    put("scouting/delay", 0)
    # Low-latency unicast transport: a put is written to the link on the caller's
    # thread, no batching / TX queue task (messages here are 36 bytes, far below the
    # no-fragmentation limit). It needs QoS off on both ends: one priority, so the
    # order of everything a session sends is kept (a lockstep fence after the
    # subscription declared before it).
    # Every session of this project uses this config; an external Zenoh router
    # must be configured the same way.
    put("transport/unicast/lowlatency", True)
    put("transport/unicast/qos/enabled", False)
    if mode == "router":
        put("listen/timeout_ms", 0)
        put("listen/exit_on_failure", True)
    else:
        put("connect/timeout_ms", max(1, round(connect_timeout_s * 1000)))
        put("connect/exit_on_failure", True)
        # connect/retry must be inserted as a whole object: its fields are absent
        # (null) in a fresh Config and 'connect/retry/period_init_ms' is "unknown key".
        put("connect/retry", {"period_init_ms": RETRY_PERIOD_INIT_MS,
                              "period_max_ms": RETRY_PERIOD_MAX_MS,
                              "period_increase_factor": RETRY_PERIOD_INCREASE_FACTOR})
    for key, value in (auth or {}).items():   # comms/zenoh_auth.py: usrpwd, access control
        put(key, value)
    return cfg


def star_access_control(fleet: str) -> dict:
    """The router's Zenoh access-control block that makes the star an enforced one.

    Zenoh's router routes between its clients: without this, a client subscribed to
    ``cpf/<fleet>/tx/**`` would get the vehicles' messages straight from the router,
    bypassing the channel model. With it, the router refuses (a) to forward any
    put/delete on ``tx/**`` out of its links (egress), and (b) client subscriptions
    on ``tx/**`` (ingress). The router's own subscriber is local, not behind a link,
    so it still receives everything; everything else is allowed. A client can still
    subscribe to another vehicle's ``rx/<id>``: Zenoh knows no vehicle identities
    here (that would need per-vehicle authentication); ``VehicleLink`` subscribes
    only to its own.
    """
    tx = f"{PREFIX}/{check_fleet(fleet)}/tx/**"
    truth = f"{PREFIX}/{fleet}/truth/**"   # plants' ground truth: for the channel model only
    return {
        "enabled": True,
        "default_permission": "allow",
        "rules": [
            {"id": "tx_never_leaves_router", "permission": "deny", "flows": ["egress"],
             "messages": ["put", "delete"], "key_exprs": [tx, truth]},
            {"id": "no_client_subscribes_tx", "permission": "deny", "flows": ["ingress"],
             "messages": ["declare_subscriber"], "key_exprs": [tx, truth]},
        ],
        "subjects": [{"id": "every_link"}],  # no criteria: matches every remote
        "policies": [{"rules": ["tx_never_leaves_router", "no_client_subscribes_tx"],
                      "subjects": ["every_link"]}],
    }


def open_session(cfg: zenoh.Config, what: str = "zenoh session") -> zenoh.Session:
    """``zenoh.open(cfg)`` with a failure raised as ``BusConnectError`` naming ``what``.

    For tools and tests that need a raw session (e.g. to publish on a key no link
    uses); the caller closes it (``session.close()``)."""
    try:
        return zenoh.open(cfg)
    except zenoh.ZError as exc:
        raise BusConnectError(f"{what}: {exc}") from exc


def _open_client(connect_endpoints, connect_timeout_s: float, who: str,
                 auth: dict | None = None) -> zenoh.Session:
    """A client session to the router, retried for ``connect_timeout_s``."""
    eps = _endpoints(connect_endpoints, "connect", for_connect=True)
    cfg = zenoh_config("client", connect=eps, connect_timeout_s=connect_timeout_s, auth=auth)
    hint = " (or it refused this session's credentials)" if auth else ""
    return open_session(cfg, f"{who}: no router reachable at {eps} within "
                             f"{connect_timeout_s:g} s{hint}")


def _check_timeout(timeout_s: float) -> float:
    if isinstance(timeout_s, bool) or not isinstance(timeout_s, (int, float)) \
            or math.isnan(timeout_s) or timeout_s < 0:
        raise ValueError(f"timeout_s {timeout_s!r}: expected a number of seconds >= 0")
    return float(timeout_s)


_WAKE = object()  # put in a link's queue by close() to wake a blocked receive()


def _drain(q: queue.SimpleQueue, timeout_s: float, wait: bool) -> list:
    # ``empty()`` before each get: this thread is the only consumer, so a non-empty
    # queue gives an item without the cost of raising queue.Empty on every call
    out = []
    if wait and q.empty():
        if timeout_s <= 0:
            return out
        try:
            first = q.get(timeout=min(timeout_s, threading.TIMEOUT_MAX))
        except queue.Empty:
            return out
        if first is not _WAKE:
            out.append(first)
    while not q.empty():
        try:
            item = q.get_nowait()
        except queue.Empty:
            break
        if item is not _WAKE:
            out.append(item)
    return out


def _publisher(session: zenoh.Session, key: str) -> zenoh.Publisher:
    # express: sent at once, not held for batching: latency, not throughput, matters
    # (a lockstep tick waits for the gamma messages released to it).
    return session.declare_publisher(key, congestion_control=_CONGESTION, express=True,
                                     priority=_PRIORITY, reliability=_RELIABILITY)


def _matching(pub: zenoh.Publisher) -> bool:
    try:
        return bool(pub.matching_status.matching)
    except zenoh.ZError:  # session closed
        return False


class _Link:
    """Shared close/context-manager logic."""

    _session: zenoh.Session | None
    _entities: list
    _queue: queue.SimpleQueue

    def __init__(self) -> None:
        self._closed = False
        self._close_lock = threading.Lock()
        self._session = None
        self._entities = []
        self._queue = queue.SimpleQueue()

    @property
    def closed(self) -> bool:
        return self._closed

    def close(self) -> None:
        """Undeclare everything and close the session. Idempotent; never raises for
        an already closed session. Samples arriving meanwhile are ignored."""
        with self._close_lock:
            if self._closed:
                return
            self._closed = True  # callbacks check this first and return
            for entity in reversed(self._entities):
                try:
                    entity.undeclare()
                except zenoh.ZError:
                    pass
            self._entities.clear()
            if self._session is not None:
                try:
                    self._session.close()
                except zenoh.ZError:
                    pass
            self._queue.put(_WAKE)  # a receive() blocked in another thread returns now

    def __enter__(self):
        return self

    def __exit__(self, *_exc) -> None:
        self.close()

    def _put(self, pub: zenoh.Publisher, payload: bytes, what: str) -> None:
        if not isinstance(payload, (bytes, bytearray)):
            raise TypeError(f"{what}: payload must be bytes, got {type(payload).__name__}")
        if self._closed:
            raise BusClosedError(f"{what}: link closed")
        try:
            pub.put(payload)
        except zenoh.ZError as exc:
            if self._closed:
                raise BusClosedError(f"{what}: link closed") from exc
            raise BusError(f"{what}: {exc}") from exc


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

    The router cannot tell who published on ``tx/<id>`` (no authentication): the
    key names the sender, and the codec's sender field is checked downstream.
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
