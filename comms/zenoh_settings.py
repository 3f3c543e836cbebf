"""Zenoh session settings of the gamma bus (docs/design.md section 7).

Every session has explicit endpoints (TCP, TLS, QUIC or WebSocket; UDP is refused),
no multicast and no gossip scouting, so a vehicle only ever talks to the router;
the transport runs in low-latency mode with QoS off. ``zenoh_config`` builds a
router's or a client's config; ``star_access_control`` is the router's access-control
block under which no ``tx`` sample leaves the router. Setting ``ZENOH_RUNTIME`` here
(unless it is already set) hands Zenoh's tokio runtimes over to one.
"""
from __future__ import annotations

import json
import math
import os
import re
from collections.abc import Iterable

from comms.zenoh_keys import PREFIX, check_fleet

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
