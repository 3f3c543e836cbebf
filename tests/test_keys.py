"""``cpf keys`` (cpf/keys_command.py, comms/key_bundles.py): a field deployment's secrets,
one bundle per host, each host's own only, private, never overwritten, never half
written; accepted by the checks the node commands run for that host's processes and
refused for any other's; and a real router with the shore bundle lets in a vehicle
with its boat's bundle (and logs a refused session with its reason)."""
from __future__ import annotations

import errno
import hashlib
import os
import shutil
import stat
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from comms.key_bundles import SETTINGS, scenario_lines
from comms.link_signing import check_key_files, key_path, link_signing
from comms.mavlink_signing import load_key
from comms.zenoh_auth import check_credentials, dictionary_users, zid
from conftest import PAPER, ROOT
from cpf.cli import main
from runtime.config import load_scenario
from runtime.errors import ConfigError
from runtime.files import resolved

PARENT = PAPER / "strategy2-event.toml"
IDS = (1, 2, 3)
GCS = ["--set", "endpoints.gcs=udp:127.0.0.1:14550"]
DISTANCE = '[channel.delay]\nmodel = "distance"\nbase_s = 0.35\n'   # plants need credentials too


def tree(root: Path) -> dict[str, bytes | None]:
    """Every path under ``root`` with its content (None: a directory)."""
    out = {}
    for folder, dirs, files in os.walk(root):
        for name in dirs:
            out[os.path.relpath(os.path.join(folder, name), root)] = None
        for name in files:
            out[os.path.relpath(os.path.join(folder, name), root)] = Path(folder, name).read_bytes()
    return out


def keys(out: Path, *extra: str, scenario: Path = PARENT) -> int:
    return main(["keys", "--scenario", str(scenario), "--out", str(out), *extra])


@pytest.fixture
def made(tmp_path, capsys):
    """Bundles for the paper scenario's three vehicles, with a ground station."""
    assert keys(tmp_path / "out", *GCS) == 0
    return tmp_path / "out", capsys.readouterr().out


def secrets_of(bundle: Path) -> set[str]:
    """Every password and key text in a bundle (not its Zenoh ids: a zid is sent in the
    clear as a session opens, and the router's log names it)."""
    out = set()
    for f in bundle.iterdir():
        if f.suffix == ".zid":
            continue
        for line in f.read_text().splitlines():
            out.add(line.rpartition(":")[2] if f.suffix in (".cred", ".txt") else line.split()[-1])
    return out


def host(tmp_path: Path, bundle: Path, extra: str = DISTANCE) -> Path:
    """A host's directory: the scenario with the lines ``cpf keys`` prints, and the bundle
    copied to keys/ next to it."""
    folder = tmp_path / f"host-{bundle.name}"
    folder.mkdir()
    shutil.copytree(bundle, folder / "keys")
    (folder / "s.toml").write_text(f'base = "{PARENT}"\n{extra}{scenario_lines()}')
    return folder / "s.toml"


def test_each_host_gets_its_own_bundle_private_and_nothing_secret_is_printed(made):
    out, printed = made
    assert sorted(p.name for p in out.iterdir()) == ["gcs", "shore", "vehicle-1", "vehicle-2",
                                                      "vehicle-3"]
    clients = [f"{r}-{i}" for i in IDS for r in ("vehicle", "plant")]
    assert sorted(p.name for p in (out / "shore").iterdir()) == sorted(
        ["router.cred", "users.txt"] + [f"{u}.zid" for u in clients])
    for i in IDS:
        assert sorted(p.name for p in (out / f"vehicle-{i}").iterdir()) == sorted(
            [f"vehicle-{i}.cred", f"plant-{i}.cred", f"vehicle-{i}.zid", f"plant-{i}.zid",
             f"vehicle-{i}-companion.key", "gcs.key"])
    assert sorted(p.name for p in (out / "gcs").iterdir()) == ["gcs.key", "signing.keys"]
    for path in [out, *out.rglob("*")]:
        mode = stat.S_IMODE(path.lstat().st_mode)
        assert mode == (0o700 if path.is_dir() else 0o600), path
    users = dictionary_users(out / "shore")
    assert users == {"router"} | {f"{r}-{i}" for i in IDS for r in ("vehicle", "plant")}
    dictionary = dict(line.split(":") for line in (out / "shore" / "users.txt").read_text().split())
    for i in IDS:
        for user in (f"vehicle-{i}", f"plant-{i}"):
            name, password = (out / f"vehicle-{i}" / f"{user}.cred").read_text().strip().split(":")
            assert name == user and password == dictionary[user] and len(password) == 32
    # each client process's Zenoh id: its own, the same in its boat's bundle and the shore's
    zids = {u: zid(out / "shore", u) for u in clients}
    assert len(set(zids.values())) == len(clients)
    for i in IDS:
        for user in (f"vehicle-{i}", f"plant-{i}"):
            assert zid(out / f"vehicle-{i}", user) == zids[user]
    assert zid(out / "shore", "router") is None
    companion = {i: (out / f"vehicle-{i}" / f"vehicle-{i}-companion.key").read_text().strip()
                 for i in IDS}
    assert len(set(companion.values())) == 3
    assert all(len(k) == 64 and int(k, 16) >= 0 for k in companion.values())
    # the GCS link: one passphrase, the key MAVProxy derives from it (sha256 of its ASCII)
    passphrase = (out / "gcs" / "gcs.key").read_text().strip()
    assert len(passphrase) != 64 and passphrase.isalnum()
    for i in IDS:
        assert (out / f"vehicle-{i}" / "gcs.key").read_text().strip() == passphrase
        assert load_key(out / f"vehicle-{i}" / "gcs.key") == \
            hashlib.sha256(passphrase.encode("ascii")).digest()
    assert (out / "gcs" / "signing.keys").read_text() == f"127.0.0.1:14550 {passphrase}\n"
    every_secret = set().union(*(secrets_of(b) for b in out.iterdir()))
    assert not any(s in printed for s in every_secret)
    assert 'companion_key_file = "keys/vehicle-{vehicle}-companion.key"' in printed
    assert 'credentials_dir = "keys"' in printed and "signing key" in printed


def test_mavproxy_takes_the_gcs_file_and_derives_the_vehicles_gcs_key(made, monkeypatch):
    """What MAVProxy's signing module does with ``signing key $(cat gcs.key)`` and with
    signing.keys for its ``--master=udpin:127.0.0.1:14550``, as the vehicles' load_key
    reads gcs.key."""
    signing = pytest.importorskip("MAVProxy.modules.mavproxy_signing")
    out, _ = made
    passphrase = (out / "gcs" / "gcs.key").read_text().split()
    assert len(passphrase) == 1      # one word: the one argument of 'signing key'
    monkeypatch.setattr(signing.mp_util, "dot_mavproxy", lambda name: str(out / "gcs" / name))
    assert signing.SigningModule.find_signing_passphrase(None, "udpin:127.0.0.1:14550") == \
        passphrase[0]
    key = signing.SigningModule.passphrase_to_key(None, passphrase[0])
    assert all(load_key(out / f"vehicle-{i}" / "gcs.key") == key for i in IDS)


def test_a_boats_bundle_holds_no_other_boats_secret(made):
    out, _ = made
    shore, gcs = secrets_of(out / "shore"), secrets_of(out / "gcs")
    boats = {i: secrets_of(out / f"vehicle-{i}") for i in IDS}
    for i in IDS:
        others = set().union(*(boats[j] for j in IDS if j != i))
        assert boats[i] & others == gcs            # the fleet's GCS passphrase alone
        assert not any(str(j) in f.name for f in (out / f"vehicle-{i}").iterdir()
                       for j in IDS if j != i)
        router_password = (out / "shore" / "router.cred").read_text().strip().split(":")[1]
        assert router_password not in boats[i]
    assert not gcs & shore
    assert not any(f.suffix == ".key" for f in (out / "shore").iterdir())
    assert not any(f.suffix == ".cred" for f in (out / "gcs").iterdir())


def test_a_second_run_into_the_same_directory_is_refused_and_changes_nothing(made, capsys):
    out, _ = made
    before = tree(out)
    assert keys(out, *GCS) == 2
    err = capsys.readouterr().err
    assert str(out / "shore") in err and str(out / "vehicle-3") in err and "never overwrites" in err
    assert tree(out) == before
    # one bundle left there is enough: nothing else is written
    other = out.parent / "other"
    (other / "vehicle-2").mkdir(parents=True)
    assert keys(other) == 2
    assert str(other / "vehicle-2") in capsys.readouterr().err
    assert tree(other) == {"vehicle-2": None}


def test_each_bundle_passes_the_checks_of_its_hosts_processes_and_no_others(made, tmp_path):
    out, _ = made
    for i in IDS:
        boat = load_scenario(host(tmp_path, out / f"vehicle-{i}"))
        check_credentials(boat, "autopilot", i)
        check_credentials(boat, "plant", i)
        check_key_files(boat, i)
        signing = link_signing(boat, tmp_path / "run", i)
        assert set(signing) == {"companion", "gcs"}
        for j in set(IDS) - {i}:
            for role in ("autopilot", "plant"):
                with pytest.raises(ConfigError, match=f"-{j}.cred"):
                    check_credentials(boat, role, j)
            with pytest.raises(ConfigError, match=f"vehicle {j}.*vehicle-{j}-companion.key"):
                check_key_files(boat, j)
        with pytest.raises(ConfigError, match="router.cred, users.txt"):
            check_credentials(boat, "router")
    shore = load_scenario(host(tmp_path, out / "shore"))
    check_credentials(shore, "router")
    with pytest.raises(ConfigError, match="vehicle-1.cred"):
        check_credentials(shore, "autopilot", 1)
    with pytest.raises(ConfigError, match="vehicle 1"):
        check_key_files(shore, 1)


def test_a_single_host_bundle_has_everything_cpf_run_checks(tmp_path, capsys):
    assert keys(tmp_path / "out", "--single-host") == 0
    assert [p.name for p in (tmp_path / "out").iterdir()] == ["single-host"]
    loaded = load_scenario(host(tmp_path, tmp_path / "out" / "single-host"))
    check_credentials(loaded)
    check_key_files(loaded)
    paths = {i: key_path(loaded, tmp_path, "companion", i) for i in IDS}
    assert len({load_key(p) for p in paths.values()}) == 3     # one key per vehicle
    assert key_path(loaded, tmp_path, "gcs", 1) == key_path(loaded, tmp_path, "gcs", 2)


def test_one_key_for_every_vehicle_still_works(tmp_path):
    (tmp_path / "c.key").write_text("ab" * 32 + "\n")
    (tmp_path / "s.toml").write_text(f'base = "{PARENT}"\n[mavlink.signing]\nenabled = true\n'
                                     'companion_key_file = "c.key"\n')
    loaded = load_scenario(tmp_path / "s.toml")
    check_key_files(loaded)
    check_key_files(loaded, 2)
    assert {key_path(loaded, tmp_path, "companion", i) for i in (None, *IDS)} == \
        {resolved(tmp_path / "c.key")}
    assert set(link_signing(loaded, tmp_path)) == {"companion"}


def test_a_per_vehicle_key_is_never_looked_for_without_a_vehicle(made, tmp_path):
    out, _ = made
    boat = load_scenario(host(tmp_path, out / "vehicle-1"))
    with pytest.raises(RuntimeError, match=r"companion_key_file.*\{vehicle\}"):
        link_signing(boat, tmp_path)
    with pytest.raises(ConfigError, match="vehicle 2"):   # None: every vehicle's, as cpf run
        check_key_files(boat)


@pytest.mark.parametrize("pattern", ["keys/{veh}.key", "keys/{vehicle", "keys/vehicle}.key",
                                     "keys/{}.key", "keys/{vehicle:02d}.key", "keys/{0}.key"])
def test_a_malformed_vehicle_pattern_is_refused_at_load_naming_the_key(tmp_path, capsys, pattern):
    (tmp_path / "s.toml").write_text(f'base = "{PARENT}"\n[mavlink.signing]\nenabled = true\n'
                                     f'companion_key_file = "{pattern}"\n')
    assert keys(tmp_path / "out", scenario=tmp_path / "s.toml") == 2
    err = capsys.readouterr().err
    assert f"mavlink.signing.companion_key_file = {pattern!r}" in err and "{vehicle}" in err
    assert not (tmp_path / "out").exists()
    with pytest.raises(ConfigError, match="only placeholder is"):
        load_scenario(tmp_path / "s.toml", [f"mavlink.signing.gcs_key_file={pattern}"])


def test_an_out_that_is_a_file_or_in_a_read_only_place_is_a_clear_error(tmp_path, capsys):
    (tmp_path / "f").write_text("mine\n")
    assert keys(tmp_path / "f") == 2
    assert f"--out {tmp_path / 'f'}: is not a directory" in capsys.readouterr().err
    assert (tmp_path / "f").read_text() == "mine\n"
    assert keys(tmp_path / "missing" / "out") == 2
    assert "is not a directory" in capsys.readouterr().err and not (tmp_path / "missing").exists()
    if os.geteuid() == 0:     # root writes through any mode: /sys refuses it
        places = [Path("/sys"), Path("/sys/cpf-keys-test")]
    else:
        (tmp_path / "ro").mkdir(mode=0o500)
        places = [tmp_path / "ro", tmp_path / "ro" / "out"]
    for place in places:
        before = sorted(os.listdir(place.parent if not place.exists() else place))
        assert keys(place) == 2
        err = capsys.readouterr().err
        assert f"--out {place}: cannot write the secrets there" in err
        assert "nothing was written" in err
        assert sorted(os.listdir(place.parent if not place.exists() else place)) == before


HALF_WAY = 8 + 6 + 3   # shore: users.txt, router.cred, 6 zids; a boat: 6 files


@pytest.mark.parametrize("existing", [True, False])
@pytest.mark.parametrize("failure", ["ENOSPC", "SIGINT"])
def test_a_run_that_fails_half_way_leaves_nothing(tmp_path, monkeypatch, capsys, failure, existing):
    import comms.key_bundles as kb
    real, calls = kb.write_new_secret, []

    def failing(path, text):
        calls.append(path)
        if len(calls) == HALF_WAY:   # the second boat's bundle, half written
            raise OSError(errno.ENOSPC, "No space left on device") if failure == "ENOSPC" \
                else KeyboardInterrupt()
        real(path, text)
    monkeypatch.setattr(kb, "write_new_secret", failing)
    out = tmp_path / "out"
    if existing:
        out.mkdir()
    assert keys(out) == (2 if failure == "ENOSPC" else 130)
    if failure == "ENOSPC":
        assert "No space left on device" in capsys.readouterr().err
    assert len(calls) == HALF_WAY
    assert tree(out) == {} if existing else not out.exists()   # made by the run: removed


def test_keys_help_explains_the_layout_the_scenario_lines_and_mavproxy(capsys):
    with pytest.raises(SystemExit) as done:
        main(["keys", "--help"])
    assert done.value.code == 0
    text = capsys.readouterr().out
    for words in ("DIR/shore/", "DIR/vehicle-<i>/", "DIR/gcs/", "keys/ next to the scenario",
                  "every <user>.zid", "vehicle-<i>.zid", "only one session per id",
                  'credentials_dir = "keys"', "keys/vehicle-{vehicle}-companion.key",
                  "signing key", "--single-host", "ever overwritten"):
        assert words in " ".join(text.split()) or words in text, words
    assert SETTINGS["mavlink.signing.companion_key_file"] in text


# ---- a real router with the shore bundle (multiprocess: a router process, sessions) -------

ROUTER = """
import sys, time
from comms.zenoh_auth import router_auth
from comms.zenoh_bus import RouterLink
shore, ep, fleet = sys.argv[1:]
ids = [1, 2, 3]
link = RouterLink(fleet, [ep], ids, auth=router_auth(shore, fleet, ids))
print("READY", flush=True)
deadline = time.monotonic() + 60
while time.monotonic() < deadline:
    for vid, payload in link.receive(0.1):
        print(f"GOT {vid} {payload.decode()}", flush=True)
        if payload == b"bye":
            link.close()
            sys.exit(0)
sys.exit(3)
"""


def _lines_until(proc, wanted: str, timeout_s: float) -> list[str]:
    """The router's stdout lines up to one equal to ``wanted`` (bounded wait)."""
    lines, found = [], threading.Event()

    def reader():
        for line in proc.stdout:
            lines.append(line.rstrip("\n"))
            if line.strip() == wanted:
                found.set()
                return
    threading.Thread(target=reader, daemon=True).start()
    assert found.wait(timeout_s), f"no {wanted!r} from the router within {timeout_s} s: {lines}"
    return lines


def test_a_router_with_the_shore_bundle_lets_in_a_boat_and_logs_a_refused_session(made):
    from comms.zenoh_auth import client_auth
    from comms.zenoh_bus import VehicleLink
    from comms.zenoh_session import BusConnectError
    from runtime.ports import free_port_base
    out, _ = made
    ep, fleet = f"tcp/127.0.0.1:{free_port_base(list(IDS))}", "keysfleet"
    proc = subprocess.Popen([sys.executable, "-c", ROUTER, str(out / "shore"), ep, fleet],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env={**os.environ, "PYTHONPATH": str(ROOT)})
    try:
        _lines_until(proc, "READY", 30.0)
        # boat 2's own password, offered as boat 1: refused
        stolen = {"transport/auth/usrpwd": {
            "user": "vehicle-1",
            "password": (out / "vehicle-2" / "vehicle-2.cred").read_text().strip().split(":")[1]}}
        t0 = time.monotonic()
        with pytest.raises(BusConnectError):
            VehicleLink(fleet, 1, [ep], connect_timeout_s=1.0, auth=stolen)
        assert time.monotonic() - t0 < 10
        boat = VehicleLink(fleet, 1, [ep], connect_timeout_s=10.0,
                           auth=client_auth(out / "vehicle-1", "vehicle-1"))
        try:
            boat.send(b"hello")
            boat.send(b"bye")
            printed, _ = proc.communicate(timeout=30)
        finally:
            boat.close()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate(timeout=10)
    assert proc.returncode == 0, printed
    assert "GOT 1 hello" in printed
    assert "Invalid password" in printed       # the reason; Zenoh 1.10 does not name the user
    assert "warning" not in printed            # every client bound to its Zenoh id
    assert f"accepted from {zid(out / 'vehicle-1', 'vehicle-1')}" in printed   # the boat's own
    assert not any(s in printed for s in set().union(*(secrets_of(b) for b in out.iterdir())))
