"""The namespace harness behind tools/netns_fleet.py: a bridge and one Linux network
namespace per host (``shore``, ``boat1`` ... ``boatN``, and ``gcs``), each with a veth on
the bridge and an address on a private /24 (10.77.<random>.0/24: shore .1, boat i
.(10 + i), gcs .100), loopback up; the nodes started in them; links cut and restored
(``ip link set dev cpf0 down`` inside a boat's namespace); nodes killed and restarted.

Importable by the tests (tests/test_netns_fleet.py): ``namespaces_available`` says
whether this host can do it (root, ``ip netns add`` works) and why not; ``NetnsFleet``
is the harness, a context manager that removes every namespace, veth and bridge it
made and stops every process it started (SIGTERM, then SIGKILL after a timeout), also
when the body raises. Names carry a random suffix, so runs do not collide. Standard
library only; needs root and iproute2 (``ip``). ``tc netem`` is not used.
"""
from __future__ import annotations

import atexit
import functools
import os
import random
import shutil
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
IFACE = "cpf0"            # every namespace's link to the bridge is called this inside
SHORE_HOST = 1            # host parts of the /24: shore .1, boat i .(10 + i), gcs .100
BOAT_HOST0 = 10
GCS_HOST = 100
IP_TIMEOUT_S = 10.0       # one ``ip`` command
STOP_TIMEOUT_S = 10.0     # SIGTERM, then SIGKILL after this


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    """Run ``ip ARGS`` (bounded); on failure with ``check`` a RuntimeError with its stderr."""
    done = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=IP_TIMEOUT_S)
    if check and done.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: exit {done.returncode}: {done.stderr.strip()}")
    return done


@functools.cache
def namespaces_available() -> tuple[bool, str]:
    """(True, "") if this process can make network namespaces, veths and a bridge here;
    else (False, why): not root, no ``ip``, or ``ip netns add`` / veth refused."""
    if os.geteuid() != 0:
        return False, "network namespaces need root (ip netns add)"
    if shutil.which("ip") is None:
        return False, "iproute2's ip command is not installed"
    probe = f"cpfprobe{random.randrange(16**6):06x}"
    try:
        done = _ip("netns", "add", probe, check=False)
        if done.returncode != 0:
            return False, f"ip netns add refused: {done.stderr.strip()}"
        done = _ip("-n", probe, "link", "add", "p0", "type", "veth", "peer", "name", "p1",
                   check=False)
        if done.returncode != 0:
            return False, f"no veth in a namespace: {done.stderr.strip()}"
        done = _ip("-n", probe, "link", "add", "b0", "type", "bridge", check=False)
        if done.returncode != 0:
            return False, f"no bridge: {done.stderr.strip()}"
        return True, ""
    except (OSError, subprocess.SubprocessError) as exc:
        return False, f"ip failed: {exc}"
    finally:
        try:
            _ip("netns", "del", probe, check=False)
        except (OSError, subprocess.SubprocessError):
            pass


@dataclass
class Node:
    """One process started in a namespace; ``stdout``/``stderr`` are files (appended to
    over restarts, each start headed by a ``=== start`` line)."""

    name: str
    ns: str
    argv: list[str]
    env: dict[str, str]
    stdout: Path
    stderr: Path
    popen: subprocess.Popen | None = None
    starts: list[float] = field(default_factory=list)   # time.monotonic() of each start
    ends: list[float] = field(default_factory=list)     # time.monotonic() of each end
    exits: list[int | None] = field(default_factory=list)   # each ended start's exit code

    @property
    def pid(self) -> int | None:
        return None if self.popen is None else self.popen.pid

    def alive(self) -> bool:
        return self.popen is not None and self.popen.poll() is None

    def returncode(self) -> int | None:
        return None if self.popen is None else self.popen.poll()

    def ran_s(self) -> float | None:
        """How long the last start ran; None while it runs."""
        if not self.starts or len(self.ends) < len(self.starts):
            return None
        return self.ends[-1] - self.starts[-1]

    def output(self) -> str:
        return self.stdout.read_text(errors="replace") if self.stdout.exists() else ""

    def errors(self) -> str:
        return self.stderr.read_text(errors="replace") if self.stderr.exists() else ""


class NetnsFleet:
    """A bridge and namespaces ``shore``, ``boat1`` .. ``boatN`` (and ``gcs``) with their
    processes. Use as a context manager (``with NetnsFleet(3, workdir) as fleet:``), or
    call ``up()`` and, always, ``down()``.

    Host names (``"shore"``, ``"boat2"``, ``"gcs"``) are the handles: ``ns(host)`` is the
    namespace's real name, ``address(host)`` its IPv4 address. Nodes are named by the
    caller (``start("router", "shore", argv)``)."""

    def __init__(self, boats: int, workdir: Path | str, *, gcs: bool = False,
                 subnet: int | None = None, suffix: str | None = None):
        if not 1 <= boats <= 80:
            raise ValueError(f"boats {boats}: expected 1..80 (host .{BOAT_HOST0} + i of a /24)")
        self.boats = boats
        self.suffix = suffix or f"{random.randrange(16**5):05x}"
        # 10.77.<subnet>.0/24; the namespaces are isolated, the bridge has no address, so
        # nothing on the host routes into it, whatever its own networks
        self.subnet = random.randrange(1, 255) if subnet is None else subnet
        self.bridge = f"cpfbr{self.suffix}"
        self.hosts = ["shore", *(f"boat{i}" for i in range(1, boats + 1))] + (["gcs"] if gcs else [])
        self.workdir = Path(workdir)
        self.logdir = self.workdir / "logs"
        self.nodes: dict[str, Node] = {}
        self.events: list[dict] = []        # what the harness did, and when (t0-relative)
        self.t0 = time.monotonic()
        self._made: list[tuple[str, str]] = []   # ("netns" | "link", name): what down() removes
        self._lock = threading.Lock()

    # ---- names ---------------------------------------------------------------------------

    def ns(self, host: str) -> str:
        if host not in self.hosts:
            raise KeyError(f"host {host!r}: expected one of {self.hosts}")
        return f"cpf{self.suffix}-{host}"

    def address(self, host: str) -> str:
        if host == "shore":
            part = SHORE_HOST
        elif host == "gcs":
            part = GCS_HOST
        elif host.startswith("boat"):
            part = BOAT_HOST0 + int(host[4:])
        else:
            raise KeyError(f"host {host!r}")
        self.ns(host)   # checks it is one of ours
        return f"10.77.{self.subnet}.{part}"

    def _root_veth(self, host: str) -> str:
        tag = "s" if host == "shore" else "g" if host == "gcs" else host[4:]
        return f"cpfv{self.suffix}{tag}"[:15]

    def note(self, what: str, **extra) -> None:
        entry = {"t_s": round(time.monotonic() - self.t0, 3), "event": what, **extra}
        self.events.append(entry)
        print(f"netns_fleet: {entry['t_s']:7.2f} s  {what} {extra if extra else ''}".rstrip(),
              flush=True)

    # ---- the network ---------------------------------------------------------------------

    def up(self) -> "NetnsFleet":
        ok, why = namespaces_available()
        if not ok:
            raise RuntimeError(f"network namespaces unavailable: {why}")
        self.logdir.mkdir(parents=True, exist_ok=True)
        atexit.register(self.down)
        try:
            _ip("link", "add", self.bridge, "type", "bridge")
            self._made.append(("link", self.bridge))
            _ip("link", "set", self.bridge, "up")
            for host in self.hosts:
                ns, veth = self.ns(host), self._root_veth(host)
                _ip("netns", "add", ns)
                self._made.append(("netns", ns))
                _ip("link", "add", veth, "type", "veth", "peer", "name", IFACE, "netns", ns)
                self._made.append(("link", veth))
                _ip("link", "set", veth, "master", self.bridge, "up")
                _ip("-n", ns, "addr", "add", f"{self.address(host)}/24", "dev", IFACE)
                _ip("-n", ns, "link", "set", "lo", "up")
                _ip("-n", ns, "link", "set", IFACE, "up")
        except BaseException:
            self.down()
            raise
        self.t0 = time.monotonic()
        self.note("up", bridge=self.bridge, subnet=f"10.77.{self.subnet}.0/24")
        return self

    def cut(self, host: str) -> None:
        """The host's link down, inside its namespace (its address and routes go with it)."""
        _ip("-n", self.ns(host), "link", "set", "dev", IFACE, "down")
        self.note("cut", host=host)

    def restore(self, host: str) -> None:
        """The host's link up again (the kernel puts its address's routes back)."""
        _ip("-n", self.ns(host), "link", "set", "dev", IFACE, "up")
        self.note("restore", host=host)

    def link_up(self, host: str) -> bool:
        out = _ip("-n", self.ns(host), "-o", "link", "show", "dev", IFACE).stdout
        return "state UP" in out or ",UP" in out.split(">")[0]

    # ---- processes -----------------------------------------------------------------------

    def start(self, name: str, host: str, argv: list[str], env: dict[str, str] | None = None,
              cwd: Path | str | None = None) -> Node:
        """Start ``argv`` in ``host``'s namespace as node ``name`` (stdout and stderr to
        ``logs/<name>.out`` / ``.err``), in a session of its own. ``ip netns exec`` and
        ``env`` exec, so the node's pid is the program's."""
        if name in self.nodes and self.nodes[name].alive():
            raise RuntimeError(f"node {name!r} is running")
        env = dict(env or {})
        node = self.nodes.get(name) or Node(name, self.ns(host), list(argv), env,
                                            self.logdir / f"{name}.out",
                                            self.logdir / f"{name}.err")
        self.nodes[name] = node
        self._spawn(node, cwd)
        return node

    def _spawn(self, node: Node, cwd) -> None:
        full = ["ip", "netns", "exec", node.ns, "env", *(f"{k}={v}" for k, v in node.env.items()),
                *node.argv]
        with self._lock:
            stamp = f"=== start {len(node.starts) + 1} at {time.monotonic() - self.t0:.3f} s\n"
            with node.stdout.open("a") as out, node.stderr.open("a") as err:
                out.write(stamp)
                err.write(stamp)
                out.flush()
                err.flush()
                node.popen = subprocess.Popen(full, stdout=out, stderr=err, stdin=subprocess.DEVNULL,
                                              cwd=cwd or ROOT, start_new_session=True)
            node.starts.append(time.monotonic())
        threading.Thread(target=self._reap, args=(node, node.popen), daemon=True,
                         name=f"reap-{node.name}").start()
        self.note("start", node=node.name, pid=node.pid)

    def _reap(self, node: Node, popen: subprocess.Popen) -> None:
        """When this start of ``node`` ends: its time in ``node.ends``, and a note."""
        code = popen.wait()
        node.ends.append(time.monotonic())
        self.note("exit", node=node.name, code=code)

    def restart(self, name: str, cwd: Path | str | None = None) -> Node:
        """Start node ``name`` again with the same command (after it ended or was killed)."""
        node = self.nodes[name]
        if node.alive():
            raise RuntimeError(f"node {name!r} is still running")
        node.exits.append(node.returncode())
        self._spawn(node, cwd)
        return node

    def kill(self, name: str, sig: int = signal.SIGKILL, wait_s: float = STOP_TIMEOUT_S) -> int | None:
        """Send ``sig`` to node ``name`` (its pid only) and wait up to ``wait_s`` for it."""
        node = self.nodes[name]
        if node.alive():
            try:
                os.kill(node.pid, sig)
            except ProcessLookupError:
                pass
            self.note("signal", node=name, signal=signal.Signals(sig).name)
        try:
            return node.popen.wait(wait_s) if node.popen else None
        except subprocess.TimeoutExpired:
            return None

    def wait(self, names=None, timeout_s: float = 60.0) -> dict[str, int | None]:
        """Wait until nodes ``names`` (default all) have ended, at most ``timeout_s`` in all;
        their exit codes (None: still running)."""
        names = list(self.nodes) if names is None else list(names)
        deadline = time.monotonic() + timeout_s
        out = {}
        for n in names:
            p = self.nodes[n].popen
            try:
                out[n] = p.wait(max(0.0, deadline - time.monotonic())) if p else None
            except subprocess.TimeoutExpired:
                out[n] = None
        return out

    def stop_all(self, timeout_s: float = STOP_TIMEOUT_S) -> dict[str, int | None]:
        """SIGTERM every running node, SIGKILL those still running after ``timeout_s``;
        every node's exit code."""
        running = [n for n in self.nodes.values() if n.alive()]
        for node in running:
            try:
                os.kill(node.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + timeout_s
        for node in running:
            try:
                node.popen.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                try:
                    os.kill(node.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                try:
                    node.popen.wait(5.0)
                except subprocess.TimeoutExpired:
                    pass
                self.note("killed after SIGTERM timeout", node=node.name)
        return {n: node.returncode() for n, node in self.nodes.items()}

    def down(self) -> None:
        """Stop every node, then remove the namespaces, veths and bridge. Idempotent;
        never raises (what it could not remove is printed)."""
        try:
            self.stop_all()
        except Exception as exc:   # noqa: BLE001 - removal goes on
            print(f"netns_fleet: stopping nodes: {exc}", file=sys.stderr)
        while self._made:
            kind, name = self._made.pop()
            try:
                if kind == "netns":
                    _ip("netns", "del", name, check=False)   # takes its veth end and the peer
                else:
                    _ip("link", "del", name, check=False)
            except (OSError, subprocess.SubprocessError) as exc:
                print(f"netns_fleet: could not remove {kind} {name}: {exc}", file=sys.stderr)
        try:
            atexit.unregister(self.down)
        except Exception:   # noqa: BLE001
            pass

    def leftovers(self) -> list[str]:
        """Namespaces and links of this fleet that still exist (for tests of the cleanup)."""
        found = []
        names = _ip("netns", "list", check=False).stdout
        found += [line.split()[0] for line in names.splitlines()
                  if line.startswith(f"cpf{self.suffix}-")]
        links = _ip("-o", "link", "show", check=False).stdout
        found += [w for line in links.splitlines() for w in line.split()[1:2]
                  if self.suffix in w]
        return found

    def __enter__(self) -> "NetnsFleet":
        return self.up()

    def __exit__(self, *_exc) -> None:
        self.down()

    # ---- cpf nodes -----------------------------------------------------------------------

    def cpf(self, role: str, scenario: Path | str, run_dir: Path | str, *, vehicle: int | None = None,
            sets: list[str] = (), python: str = sys.executable, mode: str = "realtime") -> list[str]:
        """The argv of ``python -m cpf ROLE`` for this fleet: the router's address is
        the shore's (``endpoints.router_host``), plants and autopilots on the boat's
        loopback (the scenario's ``plant_host`` / ``autopilot_host``, 127.0.0.1 by default)."""
        argv = [python, "-m", "cpf", role, "--scenario", str(scenario), "--mode", mode,
                "--run-dir", str(run_dir), "--set", f"endpoints.router_host={self.address('shore')}"]
        if vehicle is not None:
            argv += ["--vehicle", str(vehicle)]
        for s in sets:
            argv += ["--set", s]
        return argv

    def start_fleet(self, scenario, run_dir, *, sets=(), python: str = sys.executable,
                    env: dict | None = None, gcs_port: int | None = None) -> None:
        """The router on the shore, then plant i and autopilot i on boat i; with a GCS
        namespace and ``gcs_port``, a UDP sink there and ``endpoints.gcs`` pointing at it."""
        env = {"PYTHONPATH": str(ROOT), "PYTHONUNBUFFERED": "1", **(env or {})}
        sets = list(sets)
        if gcs_port is not None and "gcs" in self.hosts:
            sets.append(f"endpoints.gcs=udp:{self.address('gcs')}:{gcs_port}")
            self.start("gcs-sink", "gcs", [python, "-c", _SINK, self.address("gcs"), str(gcs_port),
                                           str(Path(run_dir) / "gcs-sink.json")], env)
        self.start("router", "shore", self.cpf("router", scenario, run_dir, sets=sets, python=python), env)
        for i in range(1, self.boats + 1):
            self.start(f"plant-{i}", f"boat{i}",
                       self.cpf("plant", scenario, run_dir, vehicle=i, sets=sets, python=python), env)
            self.start(f"autopilot-{i}", f"boat{i}",
                       self.cpf("autopilot", scenario, run_dir, vehicle=i, sets=sets, python=python), env)


# a ground station that only listens: counts datagrams per source until SIGTERM
_SINK = """
import json, signal, socket, sys, collections
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM); s.bind((sys.argv[1], int(sys.argv[2])))
s.settimeout(0.2); seen = collections.Counter(); stop = []
signal.signal(signal.SIGTERM, lambda *a: stop.append(1))
while not stop:
    try:
        _, a = s.recvfrom(65535); seen[a[0]] += 1
    except (socket.timeout, InterruptedError):
        pass
open(sys.argv[3], "w").write(json.dumps(seen))
"""
