"""Zenoh session settings of the gamma bus (docs/design.md section 7).

Every session has explicit endpoints (TCP, TLS, QUIC or WebSocket; UDP is refused),
no multicast and no gossip scouting, so a vehicle only ever talks to the router;
the transport runs in low-latency mode with QoS off. ``zenoh_config`` builds a
router's or a client's config; ``star_access_control`` is the router's access-control
block under which no ``tx`` sample leaves the router. Setting ``ZENOH_RUNTIME`` here
(unless it is already set) hands Zenoh's tokio runtimes but rx over to one. The TCP
send buffer, the lease and rx's own workers are what keep a fleet served while one of
its links is dead (docs/deployment.md, "Across hosts: links that fail").
"""
from __future__ import annotations

import json
import math
import os
import re
from collections.abc import Iterable

from comms.zenoh_keys import PREFIX, check_fleet

#: Zenoh's tokio runtimes: by default rx, tx, net and acc each get their own worker
#: threads. tx, net and acc are handed over to the one ``app`` runtime (fewer threads
#: a sample crosses); rx keeps a runtime of its own with RX_WORKER_THREADS workers,
#: because a session that dies is closed on an rx worker *blocking it*: its TCP socket
#: has SO_LINGER 10 s (fixed in zenoh-link-tcp), so the close() at the lease's expiry
#: waits until what the dead link never acknowledged is delivered, or 10 s. With rx
#: handed over to ``app`` too (one worker) that froze every session of the process:
#: a router whose boat's link was cut for 15 s heard none of the other boats from the
#: lease's expiry until the link came back (measured: 5-10 s), declared them all lost
#: at once and ended the run (docs/deployment.md, "Across hosts: links that fail").
#: With its own workers, each close holds one worker and the rest serve the live
#: sessions: up to RX_WORKER_THREADS - 1 sessions may die at once. Idle workers cost
#: next to nothing per message (measured on a 5200-tick lockstep run of the paper
#: scenario, 7 processes: 8.7-9.0 voluntary context switches per tick against 8.5-8.8
#: with rx handed over too, CPU within the machine's noise).
#: Read once, when the first session opens; set ZENOH_RUNTIME yourself to override.
RX_WORKER_THREADS = 8
ZENOH_RUNTIME = f"(rx: (worker_threads: {RX_WORKER_THREADS}), tx: (handover: app), " \
                f"net: (handover: app), acc: (handover: app))"
os.environ.setdefault("ZENOH_RUNTIME", ZENOH_RUNTIME)

import zenoh  # noqa: E402 - after ZENOH_RUNTIME is set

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
#: TCP send buffer of every link (``transport/link/tcp/so_sndbuf``; Linux doubles it and
#: caps it at net.core.wmem_max). In the low-latency transport a put is written to the
#: socket on the caller's thread and congestion control does not apply, so once a dead
#: link's send buffer is full a put blocks its caller (the router's delivery loop, a
#: vehicle's tick) until the link comes back, and the lease cannot close the session
#: meanwhile (the blocked write holds the link): measured, a router delivering 100
#: puts/s to a boat cut for 15 s blocked 26 s with Linux's default 16 KiB, with
#: CongestionControl.DROP as with BLOCK. 1 MiB (2 MiB as Linux counts it; 416 KiB where
#: wmem_max is Linux's default 212992) holds a lease's worth of thousands of messages
#: a second (measured: 900 deliveries/s to a boat cut for 15 s, none blocked); the
#: lease then closes the dead session and later puts go nowhere.
TCP_SO_SNDBUF = 1 << 20
#: Session lease (``transport/link/tx/lease``): a session that hears nothing for this
#: long is closed, on both ends; keep-alives go out 4 times a lease (Zenoh's
#: ``keep_alive`` 4: every second). Zenoh's default is 10 s; 4 s is shorter than the
#: router's default ``run.vehicle_timeout_s`` (5 s), so by the time the router declares
#: a vehicle lost its dead session is gone with what it had buffered, and the vehicle
#: comes back on a fresh session within RETRY_PERIOD_MAX_MS of its link's return
#: instead of replaying up to 10 s of stale messages over the old one.
LEASE_MS = 4000

_ENDPOINT_RE = re.compile(
    r"(?P<proto>[a-z][a-z0-9-]*)/"
    r"(?P<host>\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9](?:[A-Za-z0-9.-]*[A-Za-z0-9])?)"
    r":(?P<port>[0-9]{1,5})"
    r"(?P<config>#[^\s#]+)?")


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
    put("transport/link/tcp/so_sndbuf", TCP_SO_SNDBUF)
    put("transport/link/tx/lease", LEASE_MS)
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
