"""Tests of comms.zenoh_bus (keys, settings and sessions in comms.zenoh_keys,
comms.zenoh_settings and comms.zenoh_session): the Zenoh star (router-mode relay,
client-mode vehicles).

Every session is closed in a fixture teardown or a ``finally``, every wait is
bounded, ports are picked free at test time, and the multi-process check starts its
child with ``subprocess`` (never fork: a process forked after opening a session hangs).
"""
from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from comms import zenoh_bus as zb
from comms import zenoh_keys as zk
from comms import zenoh_session as zsn
from comms import zenoh_settings as zst
from comms.messages import ACK, READY, RELEASE, STATE, GammaMessage, decode, encode

pytestmark = pytest.mark.timeout(30)

ROOT = Path(__file__).resolve().parent.parent
FLEET = "test"


def free_endpoint() -> str:
    """A loopback TCP endpoint on a port free right now (bound to 0, then released)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    return f"tcp/127.0.0.1:{port}"


@pytest.fixture
def links():
    """Opens links/sessions through ``open_*`` helpers; closes all of them at teardown."""
    opened = []

    class Opener:
        def router(self, ep, ids=(1, 2), fleet=FLEET):
            link = zb.RouterLink(fleet, [ep], ids)
            opened.append(link)
            return link

        def vehicle(self, ep, vid, fleet=FLEET, wait=True, **kw):
            link = zb.VehicleLink(fleet, vid, [ep], **kw)
            opened.append(link)
            if wait:
                assert link.wait_connected(5.0)
            return link

        def raw_client(self, ep):
            session = zsn.open_session(zst.zenoh_config("client", connect=[ep]), "raw client")
            opened.append(session)
            return session

    yield Opener()
    for link in reversed(opened):
        link.close()


def collect(link, n: int, timeout_s: float = 5.0) -> list:
    """Receive until n items or the deadline."""
    out: list = []
    deadline = time.monotonic() + timeout_s
    while len(out) < n:
        left = deadline - time.monotonic()
        if left <= 0:
            break
        out += link.receive(min(left, 0.5))
    return out


def wait_for(pred, timeout_s: float = 3.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.005)
    return True


def state(sender: int, seq: int, kind: int = STATE) -> bytes:
    return encode(GammaMessage(sender, seq, 0.1 * seq, 1.5 * seq, kind))


# --------------------------------------------------------------------- config

def test_config_router_and_client_keys():
    r = zst.zenoh_config("router", listen=["tcp/127.0.0.1:7447"])
    assert json.loads(r.get_json("mode")) == "router"
    assert json.loads(r.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7447"]
    assert json.loads(r.get_json("scouting/multicast/enabled")) is False
    assert json.loads(r.get_json("scouting/gossip/enabled")) is False
    assert json.loads(r.get_json("scouting/delay")) == 0
    c = zst.zenoh_config("client", connect="tcp/127.0.0.1:7447", connect_timeout_s=2.5)
    assert json.loads(c.get_json("mode")) == "client"
    assert json.loads(c.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7447"]
    assert json.loads(c.get_json("connect/timeout_ms")) == 2500
    assert json.loads(c.get_json("connect/exit_on_failure")) is True
    retry = json.loads(c.get_json("connect/retry"))
    assert retry["period_init_ms"] == zst.RETRY_PERIOD_INIT_MS
    assert retry["period_max_ms"] == zst.RETRY_PERIOD_MAX_MS
    for cfg in (r, c):   # what keeps a fleet served while one link is dead (test_netns_fleet.py)
        assert json.loads(cfg.get_json("transport/link/tx/lease")) == zst.LEASE_MS
        assert json.loads(cfg.get_json("transport/link/tcp/so_sndbuf")) == zst.TCP_SO_SNDBUF
    assert "rx: (handover" not in zst.ZENOH_RUNTIME and "rx: (worker_threads" in zst.ZENOH_RUNTIME


@pytest.mark.parametrize("kwargs, match", [
    (dict(mode="peer", listen=["tcp/127.0.0.1:7447"]), "mode 'peer'"),
    (dict(mode="router"), "at least one listen"),
    (dict(mode="client"), "at least one connect"),
    (dict(mode="client", listen=["tcp/127.0.0.1:1"], connect=["tcp/127.0.0.1:2"]),
     "no listen"),
    (dict(mode="client", connect=["127.0.0.1:7447"]), "proto/host:port"),
    (dict(mode="client", connect=["tcp/127.0.0.1"]), "proto/host:port"),
    (dict(mode="client", connect=["tcp/127.0.0.1:99999"]), "out of range"),
    (dict(mode="client", connect=["tcp/127.0.0.1:0"]), "out of range"),
    (dict(mode="client", connect=["udp/127.0.0.1:7447"]), "best effort"),
    (dict(mode="client", connect=["serial/127.0.0.1:7447"]), "not allowed"),
    (dict(mode="client", connect=[7447]), "expected a string"),
    (dict(mode="client", connect=["tcp/127.0.0.1:7447"], connect_timeout_s=0), "connect_timeout_s"),
])
def test_config_rejects_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        zst.zenoh_config(**kwargs)


def test_config_accepts_ipv6_and_hostnames():
    zst.zenoh_config("router", listen=["tcp/[::1]:7447", "tcp/localhost:0"])
    zst.zenoh_config("client", connect=["tcp/router-1.example:7447#iface=lo"])


def test_keys_and_id_validation():
    assert zk.tx_key("f1", 3) == "cpf/f1/tx/3"
    assert zk.rx_key("f1", 3) == "cpf/f1/rx/3"
    for bad in ("", "a/b", "a*", "a b", "$x"):
        with pytest.raises(ValueError, match="fleet name"):
            zk.tx_key(bad, 1)
    for bad in (0, -1, 65536, True, "1", 1.0):
        with pytest.raises(ValueError, match="vehicle id"):
            zk.rx_key("f", bad)
    with pytest.raises(ValueError, match="duplicate"):
        zb.RouterLink(FLEET, [free_endpoint()], [1, 1])
    with pytest.raises(ValueError, match="at least one vehicle"):
        zb.RouterLink(FLEET, [free_endpoint()], [])


# -------------------------------------------------------------------- traffic

def test_thousand_payloads_in_order_nothing_lost(links):
    ep = free_endpoint()
    router = links.router(ep)
    v1, v2 = links.vehicle(ep, 1), links.vehicle(ep, 2)
    assert router.wait_vehicles(5.0)
    sent = [state(1, k) for k in range(1000)]
    for p in sent:
        v1.send(p)
    got = collect(router, 1000)
    assert got == [(1, p) for p in sent]
    assert router.receive(0.05) == []  # nothing extra
    for _, p in got:
        router.deliver(2, p)
    assert collect(v2, 1000) == sent
    assert v1.receive(0.05) == [] and v2.receive(0.05) == []
    assert router.received == 1000 and router.delivered == 1000
    assert v1.sent == 1000 and v2.received == 1000
    assert not router.dropped


def test_per_key_order_of_interleaved_kinds(links):
    """Lockstep marks on the same key as the data always come after that data."""
    ep = free_endpoint()
    router = links.router(ep)
    v1, v2 = links.vehicle(ep, 1), links.vehicle(ep, 2)
    assert router.wait_vehicles(5.0)
    sent = []
    for tick in range(1, 201):
        sent += [state(1, 2 * tick), state(1, 2 * tick + 1, ACK), state(1, tick, READY)]
    for p in sent:
        v1.send(p)
    got = collect(router, len(sent))
    assert [p for _, p in got] == sent
    kinds = [decode(p).kind for _, p in got]
    assert kinds == [STATE, ACK, READY] * 200
    # router -> vehicle: data of tick k, then the RELEASE mark k
    out = []
    for tick in range(1, 201):
        out += [state(1, 2 * tick), encode(GammaMessage(0, tick, 0.1 * tick, 0.0, RELEASE))]
    for p in out:
        router.deliver(2, p)
    assert collect(v2, len(out)) == out


def test_unknown_sender_keys_are_dropped_and_counted(links):
    ep = free_endpoint()
    router = links.router(ep)
    raw = links.raw_client(ep)
    payload = state(9, 1)
    for key in ("tx/99", "tx/abc", "tx/01", "tx/0"):
        raw.put(f"cpf/{FLEET}/{key}", payload)
    raw.delete(f"cpf/{FLEET}/tx/1")
    raw.put(f"cpf/{FLEET}/tx/1", state(1, 7))  # a known key, after the bad ones
    got = collect(router, 1)
    assert got == [(1, state(1, 7))]
    # the same session's samples arrive in order: the bad ones were already handled
    assert router.dropped == {"unknown_key": 4, "delete": 1}
    assert set(router.dropped_keys) == {f"cpf/{FLEET}/{k}" for k in
                                        ("tx/99", "tx/abc", "tx/01", "tx/0", "tx/1")}
    assert router.receive(0.1) == []


def test_star_vehicle_hears_only_what_router_delivers(links):
    ep = free_endpoint()
    router = links.router(ep)
    v1, v2 = links.vehicle(ep, 1), links.vehicle(ep, 2)
    assert router.wait_vehicles(5.0)
    v1.send(state(1, 1))
    assert collect(router, 1) == [(1, state(1, 1))]
    assert v2.receive(0.3) == []  # router did not deliver: nothing arrives
    assert v1.receive(0.0) == []  # and nothing echoes back to the sender
    router.deliver(2, state(1, 1))
    assert v2.receive(2.0) == [state(1, 1)]
    assert v1.receive(0.1) == []


@pytest.mark.parametrize("enforce", [True, False])
def test_star_is_enforced_by_router_access_control(links, enforce):
    """The Zenoh router routes between clients: without the router's access control
    a raw client subscribed to a vehicle's tx key sees its traffic; with it (the
    default) no tx sample leaves the router, while delivery on rx still works."""
    ep = free_endpoint()
    router = zb.RouterLink(FLEET, [ep], [1, 2], enforce_star=enforce)
    try:
        v1, v2 = links.vehicle(ep, 1), links.vehicle(ep, 2)
        raw = links.raw_client(ep)
        seen: list = []
        for key in (zk.tx_key(FLEET, 1), f"cpf/{FLEET}/tx/**", "cpf/**"):
            raw.declare_subscriber(key, lambda s: seen.append(str(s.key_expr)))
        time.sleep(0.15)  # let the declarations reach the router (no readiness API)
        assert router.wait_vehicles(3.0)
        v1.send(state(1, 1))
        assert collect(router, 1) == [(1, state(1, 1))]  # the router still gets it
        tx1 = zk.tx_key(FLEET, 1)
        if enforce:
            time.sleep(0.2)
            assert seen == []
        else:
            assert wait_for(lambda: seen == [tx1] * 3, 2.0)
        router.deliver(2, state(1, 1))
        assert v2.receive(2.0) == [state(1, 1)]
        # rx is not hidden (no vehicle identities): the snooping "cpf/**" sees it too
        assert wait_for(lambda: zk.rx_key(FLEET, 2) in seen, 2.0)
    finally:
        router.close()


def test_vehicle_behind_a_second_router(links):
    """Multi-host layout: a vehicle connects to a plain relay router linked to the
    RouterLink's router; tx still reaches the RouterLink (ingress), rx gets back."""
    ep_a, ep_b = free_endpoint(), free_endpoint()
    router = links.router(ep_a)
    relay = zsn.open_session(zst.zenoh_config("router", listen=[ep_b], connect=[ep_a]), "relay")
    try:
        v1 = links.vehicle(ep_b, 1)
        assert router.wait_vehicles(5.0, [1])
        for k in range(100):
            v1.send(state(1, k))
        assert collect(router, 100) == [(1, state(1, k)) for k in range(100)]
        router.deliver(1, state(1, 0))
        assert v1.receive(2.0) == [state(1, 0)]
    finally:
        relay.close()


def test_bad_calls_raise_clear_errors(links):
    ep = free_endpoint()
    router = links.router(ep)
    v1 = links.vehicle(ep, 1)
    with pytest.raises(KeyError, match="not in this router's fleet"):
        router.deliver(3, b"x")
    with pytest.raises(ValueError, match="not in this router's fleet"):
        router.wait_vehicles(0.1, [3])
    with pytest.raises(TypeError, match="must be bytes"):
        v1.send("text")
    with pytest.raises(ValueError, match="timeout_s"):
        v1.receive(-1)


def test_fleets_are_isolated(links):
    ep = free_endpoint()
    router_a = links.router(ep, fleet="a")
    vb = links.vehicle(ep, 1, fleet="b", wait=False)  # same router, other fleet prefix
    # a router is reached (is_connected no longer asks matching_status, see its
    # docstring), but nothing of fleet b reaches fleet a's router
    assert vb.wait_connected(2.0) is True
    vb.send(state(1, 1))
    assert router_a.receive(0.2) == []
    assert not router_a.dropped  # tx/* of fleet b is not even subscribed


# -------------------------------------------------------------- connecting

def test_client_started_before_router_connects_when_it_comes_up(links):
    ep = free_endpoint()
    result: dict = {}

    def start_vehicle():
        t0 = time.monotonic()
        try:
            result["link"] = zb.VehicleLink(FLEET, 1, [ep], connect_timeout_s=5.0)
            result["t"] = time.monotonic() - t0
        except Exception as exc:  # noqa: BLE001 - reported below
            result["error"] = exc

    th = threading.Thread(target=start_vehicle, daemon=True)
    th.start()
    try:
        time.sleep(0.4)
        assert th.is_alive(), result  # still retrying, not failed at once
        router = links.router(ep)
        th.join(6.0)
        assert not th.is_alive()
        assert "error" not in result, result
        v1 = result["link"]
        assert 0.4 <= result["t"] < 0.4 + 2.0  # joined within a retry period or two
        assert v1.wait_connected(3.0)
        v1.send(state(1, 1))
        assert collect(router, 1) == [(1, state(1, 1))]
    finally:
        th.join(6.0)
        if "link" in result:
            result["link"].close()


def test_client_whose_router_never_comes_up_fails_in_bounded_time():
    ep = free_endpoint()
    t0 = time.monotonic()
    with pytest.raises(zsn.BusConnectError, match="no router reachable") as info:
        zb.VehicleLink(FLEET, 1, [ep], connect_timeout_s=0.8)
    elapsed = time.monotonic() - t0
    assert 0.7 <= elapsed < 3.0
    assert ep in str(info.value)
    assert isinstance(info.value, ConnectionError)


def test_router_port_in_use_fails_clearly(links):
    ep = free_endpoint()
    links.router(ep)
    with pytest.raises(zsn.BusConnectError, match="cannot listen"):
        zb.RouterLink(FLEET, [ep], [1])


def test_readiness_tracks_vehicles(links):
    ep = free_endpoint()
    router = links.router(ep)
    assert router.connected_vehicles() == frozenset()
    assert router.wait_vehicles(0.05) is False
    v2 = links.vehicle(ep, 2)
    assert router.wait_vehicles(3.0, [2])
    assert router.connected_vehicles() == {2}
    v2.close()
    assert wait_for(lambda: router.connected_vehicles() == frozenset(), 3.0)


# ------------------------------------------------------------ multi-process

CHILD = r"""
import sys, time
from comms.zenoh_bus import VehicleLink
fleet, ep, n = sys.argv[1], sys.argv[2], int(sys.argv[3])
with VehicleLink(fleet, 2, [ep], connect_timeout_s=5.0) as v:
    if not v.wait_connected(5.0):
        sys.exit(2)
    echoed, deadline = 0, time.monotonic() + 10.0
    while echoed < n and time.monotonic() < deadline:
        for p in v.receive(0.2):
            v.send(p)
            echoed += 1
sys.exit(0 if echoed == n else 3)
"""


def test_vehicle_in_subprocess_exchanges_with_router(links):
    ep = free_endpoint()
    router = links.router(ep)
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    n = 300
    child = subprocess.Popen([sys.executable, "-c", CHILD, FLEET, ep, str(n)], cwd=ROOT,
                             env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        assert router.wait_vehicles(10.0, [2]), "child vehicle never subscribed"
        sent = [state(1, k) for k in range(n)]
        for p in sent:
            router.deliver(2, p)
        assert collect(router, n, 10.0) == [(2, p) for p in sent]
        out, err = child.communicate(timeout=10.0)
        assert child.returncode == 0, err.decode(errors="replace")
    finally:
        if child.poll() is None:
            child.kill()
        child.communicate(timeout=5.0)


# ------------------------------------------------------------------- closing

def test_close_is_idempotent_and_link_unusable_after(links):
    ep = free_endpoint()
    router = links.router(ep)
    v1 = links.vehicle(ep, 1)
    v1.send(state(1, 1))
    assert collect(router, 1) == [(1, state(1, 1))]
    v1.close()
    v1.close()
    assert v1.closed and not v1.is_connected() and not v1.wait_connected(0.1)
    t0 = time.monotonic()
    assert v1.receive(1.0) == []  # never waits after close
    assert time.monotonic() - t0 < 0.5
    with pytest.raises(zsn.BusClosedError):
        v1.send(b"x")
    router.close()
    router.close()
    assert router.receive(1.0) == [] and router.connected_vehicles() == frozenset()
    with pytest.raises(zsn.BusClosedError):
        router.deliver(1, b"x")


def test_receive_after_close_returns_what_was_left(links):
    ep = free_endpoint()
    router = links.router(ep)
    v1 = links.vehicle(ep, 1)
    for k in range(5):
        v1.send(state(1, k))
    assert wait_for(lambda: router._queue.qsize() == 5, 3.0)
    router.close()
    assert router.receive(1.0) == [(1, state(1, k)) for k in range(5)]
    assert router.receive(1.0) == []


def test_close_wakes_a_blocked_receive(links):
    ep = free_endpoint()
    router = links.router(ep)
    v1 = links.vehicle(ep, 1)
    results: dict = {}

    def wait(name, link):
        t0 = time.monotonic()
        results[name] = (link.receive(10.0), time.monotonic() - t0)

    threads = [threading.Thread(target=wait, args=a, daemon=True)
               for a in (("router", router), ("vehicle", v1))]
    for th in threads:
        th.start()
    time.sleep(0.2)
    v1.close()
    router.close()
    for th in threads:
        th.join(3.0)
        assert not th.is_alive()
    for name in ("router", "vehicle"):
        got, waited = results[name]
        assert got == [] and waited < 2.0, (name, results[name])


def test_close_under_load_is_clean(links):
    """Closing the router while a vehicle floods it: no exception, no stuck thread."""
    ep = free_endpoint()
    router = links.router(ep)
    v1 = links.vehicle(ep, 1)
    threads_before = set(threading.enumerate())
    stop = threading.Event()
    errors: list = []

    def flood():
        k = 0
        try:
            while not stop.is_set():
                v1.send(state(1, k % 1000))
                k += 1
        except Exception as exc:  # noqa: BLE001 - reported below
            errors.append(exc)

    th = threading.Thread(target=flood, daemon=True)
    th.start()
    try:
        assert wait_for(lambda: router._queue.qsize() > 100, 3.0)
        router.close()  # late samples in flight must be ignored silently
        time.sleep(0.1)
    finally:
        stop.set()
        th.join(5.0)
    assert not th.is_alive() and not errors
    v1.close()  # publishing thread stopped first, as the module asks
    assert router.closed and v1.closed
    assert set(threading.enumerate()) <= threads_before | {threading.current_thread()}
