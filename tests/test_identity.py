"""One identity, one session (comms/zenoh_auth.py; docs/deployment.md, "What credentials
protect"): against a real Zenoh router with the fleet's access control, every client
bound to its Zenoh id (zid):

- a second session with vehicle 1's credential and zid, while vehicle 1 is connected,
  is refused by Zenoh's transport, whether its transport config differs from the
  first's or equals it (as across hosts), and vehicle 1 goes on publishing throughout;
- vehicle 1's password under another zid (or none: a random one) is let in by the
  authenticator but can put on tx/1 and read rx/1 nothing; vehicle 2's password with
  vehicle 1's zid neither (Zenoh ANDs a subject's usernames and zids);
- what is left: a stolen bundle speaks for its vehicle while the vehicle is away (and
  then locks the genuine one out until it leaves); a vehicle killed and started again
  is let in at once; credentials made before zids still work, unbound, and the router
  says so;
- a garbage zid file is a clear error naming the file, exit status 2, before any session.
"""
from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time

import pytest

from comms.zenoh_auth import (CredentialsError, check_credentials, client_auth, generate,
                              new_zid, router_auth, zid)
from comms.zenoh_bus import RouterLink, VehicleLink
from comms.zenoh_keys import tx_key
from comms.zenoh_session import BusConnectError, open_session
from comms.zenoh_settings import zenoh_config
from conftest import PAPER, ROOT
from cpf.cli import main
from runtime.config import load_scenario
from runtime.errors import ConfigError
from runtime.ports import free_port_base

FLEET = "identfleet"
IDS = (1, 2)
REFUSED_S = 1.0        # the connect timeout of a session that is to be refused
NO_SHM = "transport/shared_memory/enabled"   # off: a session's transport config as across hosts
LEASE = "transport/link/tx/lease"            # [ms] the lease a client announces to the router
HELLO = b"hello"


@pytest.fixture
def bound_star(tmp_path):
    """A router with the fleet's access control, every client user bound to its zid."""
    cred = tmp_path / "cred"
    generate(cred, IDS)
    ep = f"tcp/127.0.0.1:{free_port_base(list(IDS))}"
    router = RouterLink(FLEET, [ep], IDS, auth=router_auth(cred, FLEET, IDS))
    yield router, ep, cred
    router.close()


def _collect(router, seconds: float, want: int | None = None) -> list:
    """What the router gets within ``seconds`` (or once it has ``want``), hellos aside."""
    out, deadline = [], time.monotonic() + seconds
    while time.monotonic() < deadline and (want is None or len(out) < want):
        out += [item for item in router.receive(0.05) if item[1] != HELLO]
    return out


def _drain(link, seconds: float = 0.5) -> list:
    out, deadline = [], time.monotonic() + seconds
    while time.monotonic() < deadline:
        out += link.receive(0.05)
    return out


def _heard(link, router, vehicle: int, timeout_s: float = 5.0) -> None:
    """``link`` says hello until the router hears it (a client learns of the router's
    subscription a moment after it connects), then the hellos still in flight are taken."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        link.send(HELLO)
        if any(item == (vehicle, HELLO) for item in router.receive(0.05)):
            _collect(router, 0.2)
            return
    raise AssertionError(f"the router never heard vehicle {vehicle} within {timeout_s} s")


def _refused(ep: str, auth: dict) -> None:
    with pytest.raises(BusConnectError):
        VehicleLink(FLEET, 1, [ep], connect_timeout_s=REFUSED_S, auth=auth).close()


def test_a_second_session_of_a_connected_vehicle_is_refused_and_it_goes_on_publishing(bound_star):
    router, ep, cred = bound_star
    auth = client_auth(cred, "vehicle-1")
    assert auth["id"] == zid(cred, "vehicle-1")
    genuine = VehicleLink(FLEET, 1, [ep], auth={**auth, NO_SHM: False})
    sent, stop = [], threading.Event()

    def publish():
        while not stop.is_set():
            payload = b"genuine-%d" % len(sent)
            genuine.send(payload)
            sent.append(payload)
            stop.wait(0.02)
    sender = threading.Thread(target=publish, daemon=True)
    try:
        assert router.wait_vehicles(10.0, [1])
        _heard(genuine, router, 1)
        sender.start()
        # the stolen bundle, as it is (its transport config differs from the genuine's:
        # Zenoh refuses a new transport for a zid it has), and with the genuine's config
        # exactly (no shared memory: Zenoh refuses a second link into the genuine's)
        for second in (auth, {**auth, NO_SHM: False}):
            _refused(ep, second)
        stop.set()
        sender.join(5.0)
        assert not sender.is_alive()
        got = _collect(router, 5.0, want=len(sent))
        assert len(sent) > 40 and got == [(1, p) for p in sent]   # every one, in order
        router.deliver(1, b"for-1")
        assert _drain(genuine) == [b"for-1"]
        assert router.dropped == {}
    finally:
        stop.set()
        genuine.close()


def test_vehicle_1s_password_under_another_zid_can_put_and_read_nothing(bound_star):
    router, ep, cred = bound_star
    password = {"transport/auth/usrpwd": client_auth(cred, "vehicle-1")["transport/auth/usrpwd"]}
    # vehicle 2's password with vehicle 1's zid (vehicle 1 away): it is neither of them
    crossed = open_session(zenoh_config("client", connect=[ep],
                                        auth={**client_auth(cred, "vehicle-2"),
                                              "id": zid(cred, "vehicle-1")}))
    try:
        time.sleep(0.3)
        crossed.put(tx_key(FLEET, 1), b"crossed-on-1")
        crossed.put(tx_key(FLEET, 2), b"crossed-on-2")
        assert _collect(router, 0.5) == []
    finally:
        crossed.close()
    genuine = VehicleLink(FLEET, 1, [ep], auth=client_auth(cred, "vehicle-1"))
    others = []
    try:
        # let in by the authenticator (the password is right), matched by no subject
        others += [VehicleLink(FLEET, 1, [ep], auth={**password, "id": new_zid()}),
                   VehicleLink(FLEET, 1, [ep], auth=password)]   # a random zid: before zids
        assert router.wait_vehicles(10.0, [1])
        _heard(genuine, router, 1)
        for other in others:
            for _ in range(5):
                other.send(b"forged")
        genuine.send(b"genuine")
        assert _collect(router, 1.0) == [(1, b"genuine")]   # the forged ones never reach it
        router.deliver(1, b"for-1")
        assert _drain(genuine) == [b"for-1"]
        assert all(_drain(other, 0.3) == [] for other in others)
    finally:
        for link in [genuine, *others]:
            link.close()


def test_a_stolen_bundle_speaks_for_its_vehicle_only_while_it_is_away(bound_star):
    router, ep, cred = bound_star
    auth = client_auth(cred, "vehicle-1")
    genuine = VehicleLink(FLEET, 1, [ep], auth=auth)
    assert router.wait_vehicles(10.0, [1])
    _heard(genuine, router, 1)
    genuine.close()
    thief = VehicleLink(FLEET, 1, [ep], connect_timeout_s=5.0, auth=auth)   # vehicle 1 away
    try:
        _heard(thief, router, 1)
        thief.send(b"forged")
        assert _collect(router, 1.0, want=1) == [(1, b"forged")]
        _refused(ep, auth)            # the genuine one back: locked out while the thief is on
    finally:
        thief.close()
    back = VehicleLink(FLEET, 1, [ep], connect_timeout_s=5.0, auth=auth)
    try:
        _heard(back, router, 1)
    finally:
        back.close()


VEHICLE = """
import json, sys, time
from comms.zenoh_bus import VehicleLink
link = VehicleLink(sys.argv[1], 1, [sys.argv[2]], connect_timeout_s=10.0,
                   auth=json.loads(sys.stdin.readline()))
print("UP", flush=True)
deadline = time.monotonic() + 30
while time.monotonic() < deadline:
    link.send(b"child")
    time.sleep(0.05)
"""


def test_a_vehicle_killed_and_started_again_is_let_in_at_once(bound_star):
    """Its old session ends with its process (the kernel closes the socket), so the zid
    is free again at once; a link that goes silent instead holds it until the router's
    lease (10 s) expires (docs/deployment.md)."""
    router, ep, cred = bound_star
    auth = client_auth(cred, "vehicle-1")
    proc = subprocess.Popen([sys.executable, "-c", VEHICLE, FLEET, ep], cwd=ROOT, text=True,
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            env={**os.environ, "PYTHONPATH": str(ROOT)})
    try:
        proc.stdin.write(json.dumps(auth) + "\n")   # never on the command line
        proc.stdin.flush()
        up = []
        reader = threading.Thread(target=lambda: up.append(proc.stdout.readline()), daemon=True)
        reader.start()
        reader.join(20.0)
        assert up == ["UP\n"]
        assert _collect(router, 5.0, want=1)[:1] == [(1, b"child")]
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
        t0 = time.monotonic()
        again = VehicleLink(FLEET, 1, [ep], connect_timeout_s=10.0, auth=auth)
        took = time.monotonic() - t0
        try:
            assert took < 3.0, took           # measured: 0.01 s
            _heard(again, router, 1)
        finally:
            again.close()
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.communicate(timeout=10)


class FreezingProxy:
    """One TCP connection relayed to ``target``; ``freeze()`` stops relaying but keeps
    both sockets open, as a link that goes silent (no FIN, no RST)."""

    def __init__(self, target_port: int):
        self.frozen = threading.Event()
        self.listener = socket.create_server(("127.0.0.1", 0))
        self.listener.settimeout(10.0)
        self.port = self.listener.getsockname()[1]
        self.sockets = [self.listener]
        self.target_port = target_port
        threading.Thread(target=self._serve, daemon=True).start()

    def _serve(self) -> None:
        try:
            client, _ = self.listener.accept()
            server = socket.create_connection(("127.0.0.1", self.target_port), timeout=10.0)
        except OSError:
            return
        self.sockets += [client, server]
        for a, b in ((client, server), (server, client)):
            threading.Thread(target=self._pump, args=(a, b), daemon=True).start()

    def _pump(self, a, b) -> None:
        try:
            a.settimeout(None)
            while True:
                data = a.recv(65536)
                if not data or self.frozen.is_set():
                    return                      # frozen: nothing more is relayed
                b.sendall(data)
        except OSError:
            return

    def close(self) -> None:
        for sock in self.sockets:
            sock.close()


def test_a_silent_link_holds_its_zid_until_the_lease_expires(bound_star):
    """The router keeps a session whose link went silent until the lease its client
    announced expires (Zenoh's default 10 s; 1 s here): until then the same identity is
    refused, then let in."""
    router, ep, cred = bound_star
    auth = client_auth(cred, "vehicle-1")
    proxy = FreezingProxy(int(ep.rsplit(":", 1)[1]))
    try:
        genuine = VehicleLink(FLEET, 1, [f"tcp/127.0.0.1:{proxy.port}"], connect_timeout_s=5.0,
                              auth={**auth, LEASE: 1000})
        try:
            _heard(genuine, router, 1)
            proxy.frozen.set()
            t0 = time.monotonic()
            again = VehicleLink(FLEET, 1, [ep], connect_timeout_s=10.0, auth=auth)
            took = time.monotonic() - t0
            again.close()
            assert 0.5 < took < 5.0, took         # refused for about the lease, then let in
        finally:
            genuine.close()
    finally:
        proxy.close()


def test_credentials_made_before_zids_still_work_unbound_and_the_router_says_so(tmp_path,
                                                                                 capsys):
    cred = tmp_path / "cred"
    generate(cred, IDS)
    for path in cred.glob("*.zid"):
        path.unlink()
    auth = router_auth(cred, FLEET, IDS)
    err = capsys.readouterr().err
    assert "warning" in err and "vehicle-1, plant-1, vehicle-2, plant-2" in err
    assert "a second session with one of their credentials is let in" in err
    assert not any("zids" in s for s in auth["access_control"]["subjects"])
    assert "id" not in client_auth(cred, "vehicle-1")
    ep = f"tcp/127.0.0.1:{free_port_base(list(IDS))}"
    router = RouterLink(FLEET, [ep], IDS, auth=auth)
    links = []
    try:
        links += [VehicleLink(FLEET, 1, [ep], auth=client_auth(cred, "vehicle-1"))
                  for _ in range(2)]                      # both let in: nothing binds them
        for link in links:
            _heard(link, router, 1)
        for n, link in enumerate(links):
            link.send(b"one of two %d" % n)
        assert sorted(_collect(router, 2.0, want=2)) == [(1, b"one of two 0"),
                                                         (1, b"one of two 1")]
    finally:
        for link in links:
            link.close()
        router.close()


# ---- a garbage zid file (unit: no session may open) ----------------------------------------

GARBAGE = {
    "empty": b"",
    "not-hex": b"not a zenoh id\n",
    "leading-zero": b"0" + b"a" * 31 + b"\n",       # Zenoh refuses leading zeros
    "short": b"a" * 31 + b"\n",
    "long": b"a" * 33 + b"\n",
    "upper-case": b"A" * 32 + b"\n",
    "two-lines": b"a" * 32 + b"\n" + b"b" * 32 + b"\n",
    "a-credential": b"vehicle-1:s3cretpassw0rd\n",
    "not-utf8": b"\xff\xfe\xfd\n",
}


@pytest.mark.parametrize("case", sorted(GARBAGE) + ["dev-zero", "directory"])
def test_a_garbage_zid_file_is_a_clear_error_naming_it(tmp_path, case):
    cred = tmp_path / "cred"
    generate(cred, IDS)
    path = cred / "vehicle-1.zid"
    path.unlink()
    if case == "dev-zero":
        path.symlink_to("/dev/zero")
    elif case == "directory":
        path.mkdir()
    else:
        path.write_bytes(GARBAGE[case])
    for reads_it in (lambda: client_auth(cred, "vehicle-1"),
                     lambda: router_auth(cred, FLEET, IDS)):   # the router reads every zid
        with pytest.raises(CredentialsError) as err:
            reads_it()
        message = str(err.value)
        assert str(path) in message and "zenoh identity file" in message, message
        assert "s3cret" not in message and "not a zenoh id\n" not in message
    assert client_auth(cred, "vehicle-2")["id"] == zid(cred, "vehicle-2")   # others unaffected


def test_a_node_without_its_zid_file_says_so(tmp_path, capsys):
    from comms.zenoh_auth import node_auth
    cred = tmp_path / "cred"
    generate(cred, (1, 2, 3))
    (cred / "vehicle-1.zid").unlink()
    scenario = tmp_path / "s.toml"
    scenario.write_text(f'base = "{PAPER / "strategy2-event.toml"}"\n'
                        '[zenoh]\nauth = "files"\ncredentials_dir = "cred"\n')
    loaded = load_scenario(scenario)
    check_credentials(loaded, "autopilot", 1)                    # allowed: unbound
    assert "id" not in node_auth(loaded, tmp_path / "run", "vehicle-1")
    err = capsys.readouterr().err
    assert f"{cred.resolve()} has no vehicle-1.zid" in err and "not bound" in err
    assert node_auth(loaded, tmp_path / "run", "vehicle-2")["id"] == zid(cred, "vehicle-2")
    assert capsys.readouterr().err == ""


def test_a_node_with_a_garbage_zid_file_exits_2_before_any_session(tmp_path, capsys, handlers):
    cred = tmp_path / "cred"
    generate(cred, (1, 2, 3))                                    # the paper scenario's fleet
    (cred / "vehicle-1.zid").write_text("vehicle-1:s3cretpassw0rd\n")
    scenario = tmp_path / "s.toml"
    scenario.write_text(f'base = "{PAPER / "strategy2-event.toml"}"\n'
                        '[zenoh]\nauth = "files"\ncredentials_dir = "cred"\n')
    run = tmp_path / "run"
    for role in (["autopilot", "--vehicle", "1"], ["router"]):
        assert main([*role, "--scenario", str(scenario), "--run-dir", str(run)]) == 2
        err = capsys.readouterr().err
        assert "zenoh.credentials_dir = 'cred'" in err and str(cred / "vehicle-1.zid") in err
        assert "is not a Zenoh id" in err and "s3cret" not in err and "Traceback" not in err
        assert not run.exists()                                  # nothing written
    loaded = load_scenario(scenario)
    check_credentials(loaded, "autopilot", 2)                    # vehicle 2 reads only its own
    with pytest.raises(ConfigError, match="vehicle-1.zid"):
        check_credentials(loaded)                                # cpf run: every process's


# ---- the router's log (multiprocess: a router process) -------------------------------------

ROUTER = """
import sys, time
import zenoh
zenoh.init_log_from_env_or(sys.argv[4])     # before router_auth: this spec, not its own
from comms.zenoh_auth import router_auth
from comms.zenoh_bus import RouterLink
cred, ep, fleet = sys.argv[1:4]
link = RouterLink(fleet, [ep], [1, 2], auth=router_auth(cred, fleet, [1, 2]))
print("READY", flush=True)
deadline = time.monotonic() + 60
while time.monotonic() < deadline:
    for vid, payload in link.receive(0.1):
        if payload == b"bye":
            link.close()
            sys.exit(0)
sys.exit(3)
"""
#: comms/zenoh_session.py REFUSALS_LOG with the transport manager's TRACE added (a change
#: proposed for that file): one line per connection attempt, none per message
MANAGER_LOG = ("zenoh_transport::unicast::establishment::accept=debug,"
               "zenoh_transport::unicast::manager=trace")


def test_the_transport_managers_trace_names_a_refused_second_session(tmp_path):
    cred = tmp_path / "cred"
    generate(cred, IDS)
    ep = f"tcp/127.0.0.1:{free_port_base(list(IDS))}"
    proc = subprocess.Popen([sys.executable, "-c", ROUTER, str(cred), ep, FLEET, MANAGER_LOG],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env={**{k: v for k, v in os.environ.items() if k != "RUST_LOG"},
                                 "PYTHONPATH": str(ROOT), "NO_COLOR": "1"})
    lines, ready = [], threading.Event()

    def read():
        for line in proc.stdout:
            lines.append(line)
            if line.strip() == "READY":
                ready.set()
    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        assert ready.wait(30.0), lines
        auth = client_auth(cred, "vehicle-1")
        genuine = VehicleLink(FLEET, 1, [ep], connect_timeout_s=10.0, auth=auth)
        try:
            _refused(ep, auth)
            genuine.send(b"bye")
            proc.wait(30)
        finally:
            genuine.close()
        reader.join(10.0)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
    printed = "".join(lines)
    assert proc.returncode == 0, printed
    assert f"Transport with peer {auth['id']} already exist" in printed
    passwords = [(cred / f).read_text().strip().split(":")[1] for f in os.listdir(cred)
                 if f.endswith(".cred")]
    assert not any(p in printed for p in passwords)
