"""Authenticated Zenoh with Zenoh's own mechanisms: user/password
authentication of every session and the router's access control per user.

Why user/password and not TLS client certificates: Zenoh's usrpwd authenticator and
its ACL's ``usernames`` subjects give every process its own identity with nothing
but two small text files, on any transport (TCP today); TLS certificates would also
encrypt, but need a CA, per-process certificates and the TLS transport on every
endpoint. Inside a SIL host, or a ship's network, identity is what the channel model
needs: who may put on ``tx/<i>`` and read ``rx/<i>``. (Confidentiality on an
untrusted network: Zenoh's TLS transport, left for later.)

Users: ``vehicle-<i>`` (the autopilot of vehicle i), ``plant-<i>`` (its SIL plant, for
ground truth), ``router``. Files in the credentials directory: ``users.txt`` (the
router's dictionary, ``user:password`` lines) and ``<user>.cred`` (that user's own
``user:password``), all 0600. Rules (default deny, on the router):
vehicle i may put on ``tx/<i>`` and subscribe to ``rx/<i>``, and only it is sent
``rx/<i>``; plant i may put on ``truth/<i>``; both are told of the router's own
subscriptions (a Zenoh publisher sends only where a subscriber is declared). The router's own subscribers and
publishers are local (not behind a link), so it still reads every ``tx`` and writes
every ``rx``: only the router delivers. No password is ever logged.

One identity, one session: every client process also has a fixed Zenoh id (zid), in
``<user>.zid`` beside its credential (32 hex digits from ``secrets``; not a secret:
Zenoh sends it in the clear when a session opens). The router's ACL subject of a user
names both its ``usernames`` and its ``zids`` (Zenoh ANDs the two), so a session must
present the user's password *and* its zid to be that user; Zenoh's transport admits one
session per zid (a second one while the first is connected is refused, the first goes
on), so while vehicle i is connected no second session can speak as vehicle i; a session
with vehicle i's password and another zid is let in by the authenticator but matches no
subject: default deny, it can put and read nothing. Credentials without ``.zid`` files
(made before this) still work, unbound: the router says so when it starts. What this
does not protect (a stolen bundle while its vehicle is away): docs/deployment.md, "What
credentials protect".
"""
from __future__ import annotations

import os
import re
import secrets
import sys
import time
from pathlib import Path

from comms.zenoh_keys import PREFIX, check_fleet
from runtime.errors import ConfigError
from runtime.files import (DICTIONARY_MAX_BYTES, SECRET_MAX_BYTES, check_directory, read_file,
                           resolved, write_new_secret)

DICTIONARY = "users.txt"
READY = ".complete"          # written last by whoever generated a directory
ZID = ".zid"                 # <user>.zid: the fixed Zenoh id of that user's process
#: what cpf keys and ``generate`` write: 128 bits, lowercase hex, no leading 0 (Zenoh
#: refuses leading zeros in an id)
_ZID = re.compile(r"[1-9a-f][0-9a-f]{31}")
ZID_RULE = "32 lowercase hex digits, the first not 0"


class CredentialsError(RuntimeError):
    """A credentials file missing or unreadable (the message names the file, never its
    content)."""


def users(vehicle_ids) -> list[str]:
    return ["router"] + [f"{role}-{i}" for i in sorted(vehicle_ids) for role in ("vehicle", "plant")]


def client_users(vehicle_ids) -> list[str]:
    """The users that open client sessions (every user but the router): each has a zid."""
    return [u for u in users(vehicle_ids) if u != "router"]


def new_zid() -> str:
    """A new Zenoh id: 128 random bits from ``secrets``, as 32 lowercase hex digits whose
    first is not 0 (``_ZID``)."""
    while True:
        zid = secrets.token_hex(16)
        if zid[0] != "0":
            return zid


def new_zids(vehicle_ids) -> dict[str, str]:
    """{user: a new zid} for every client user of the fleet (``client_users``)."""
    return {u: new_zid() for u in client_users(vehicle_ids)}


def zid_text(user: str, zids: dict[str, str]) -> str:
    """The text of ``<user>.zid``."""
    return f"{zids[user]}\n"


def new_passwords(vehicle_ids) -> dict[str, str]:
    """{user: a new random password (128 bits from ``secrets``, 32 hex digits)} for every
    user of the fleet (``users``)."""
    return {u: secrets.token_hex(16) for u in users(vehicle_ids)}


def credential_text(user: str, passwords: dict[str, str]) -> str:
    """The text of ``<user>.cred``: that user's ``user:password`` line."""
    return f"{user}:{passwords[user]}\n"


def dictionary_text(passwords: dict[str, str]) -> str:
    """The text of the router's ``users.txt``: one ``user:password`` line per user."""
    return "".join(f"{u}:{p}\n" for u, p in passwords.items())


def generate(directory: Path, vehicle_ids) -> None:
    """Throwaway credentials for one SIL run (the first process to get here writes them,
    the others wait for READY). Never overwrites a complete directory."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True, mode=0o700)
    if (directory / READY).exists():
        return
    lock = directory / ".lock"
    try:
        fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o600)
    except FileExistsError:
        _wait_complete(directory)
        return
    os.close(fd)
    passwords, zids = new_passwords(vehicle_ids), new_zids(vehicle_ids)
    write_new_secret(directory / DICTIONARY, dictionary_text(passwords))
    for u in passwords:
        write_new_secret(directory / f"{u}.cred", credential_text(u, passwords))
    for u in zids:
        write_new_secret(directory / f"{u}{ZID}", zid_text(u, zids))
    write_new_secret(directory / READY, "")


def _wait_complete(directory: Path, timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not (directory / READY).exists():
        if time.monotonic() > deadline:
            raise CredentialsError(f"zenoh credentials in {directory} never completed")
        time.sleep(0.02)


def _text(path: Path, max_bytes: int, what: str = "zenoh credentials file") -> str:
    """The text of a credentials file under the file rules (runtime/files.py)."""
    try:
        return read_file(path, what, max_bytes).decode("utf-8")
    except ConfigError as exc:      # names the file and the rule, never the content
        raise CredentialsError(str(exc)) from None
    except UnicodeDecodeError:
        raise CredentialsError(f"{what} {path}: is not UTF-8 text") from None


def credential(directory: Path, user: str) -> tuple[str, str]:
    """(user, password) from ``<directory>/<user>.cred`` (a regular file of at most 4 KiB)."""
    path = Path(directory) / f"{user}.cred"
    name, _, password = _text(path, SECRET_MAX_BYTES).strip().partition(":")
    if name != user or not password:
        raise CredentialsError(f"zenoh credentials: {path} is not 'user:password' for {user}")
    return name, password


def dictionary_users(directory: Path) -> set[str]:
    """The users of ``<directory>/users.txt`` (``user:password`` lines; at most 1 MiB)."""
    path = Path(directory) / DICTIONARY
    names = set()
    for n, line in enumerate(_text(path, DICTIONARY_MAX_BYTES).splitlines(), 1):
        if not line.strip():
            continue
        name, _, password = line.strip().partition(":")
        if not name or not password:
            raise CredentialsError(f"zenoh credentials: {path} line {n} is not 'user:password'")
        names.add(name)
    return names


def zid(directory: Path, user: str) -> str | None:
    """The zid in ``<directory>/<user>.zid`` (a regular file of at most 4 KiB holding
    ``ZID_RULE``), None if there is no such file (credentials made before zids); else
    CredentialsError naming the file (never its content)."""
    path = Path(directory) / f"{user}{ZID}"
    if not os.path.lexists(path):
        return None
    text = _text(path, SECRET_MAX_BYTES, "zenoh identity file").strip()
    if not _ZID.fullmatch(text):
        raise CredentialsError(f"zenoh identity file {path}: is not a Zenoh id ({ZID_RULE}, "
                               "as cpf keys writes it)")
    return text


def client_auth(directory: Path, user: str) -> dict:
    """Config entries of a client session authenticating as ``user``: its password and,
    if ``<user>.zid`` is there, its Zenoh id (config key ``id``)."""
    name, password = credential(directory, user)
    out: dict = {"transport/auth/usrpwd": {"user": name, "password": password}}
    fixed = zid(directory, user)
    if fixed is not None:
        out["id"] = fixed
    return out


def router_auth(directory: Path, fleet: str, vehicle_ids) -> dict:
    """Config entries of the router: its credentials, the dictionary, the ACL with each
    user bound to its zid (``<user>.zid`` here, when there is one), one link per session
    (``max_links`` 1, Zenoh's default, said explicitly: a second link may never join an
    existing session). Says on stderr which users are unbound (no zid file). Turns on
    the router's log of the sessions the authenticator refuses, with the reason
    (comms/zenoh_session.py ``log_refused_sessions``)."""
    dictionary = Path(directory) / DICTIONARY
    dictionary_users(directory)      # the file rules: Zenoh reads it next
    name, password = credential(directory, "router")
    zids = {u: z for u in client_users(vehicle_ids) if (z := zid(directory, u)) is not None}
    unbound = [u for u in client_users(vehicle_ids) if u not in zids]
    if unbound:
        print(f"zenoh: warning: {directory} has no {ZID} file for {', '.join(unbound)}: "
              "their sessions are not bound to one Zenoh id, so a second session with one "
              "of their credentials is let in beside the first (credentials made before "
              "zids; make new ones with cpf keys)", file=sys.stderr, flush=True)
    from comms.zenoh_session import log_refused_sessions   # imports zenoh: only here
    log_refused_sessions()
    return {"transport/auth/usrpwd": {"user": name, "password": password,
                                      "dictionary_file": str(resolved(dictionary))},
            "transport/unicast/max_links": 1,
            "access_control": access_control(fleet, vehicle_ids, zids)}


def access_control(fleet: str, vehicle_ids, zids: dict[str, str] | None = None) -> dict:
    """Default deny; per vehicle and plant exactly what their role needs (module doc).
    ``zids``: {user: zid}; a user in it matches only a session with its password *and*
    that Zenoh id (a subject's lists are ANDed by Zenoh)."""
    zids = zids or {}

    def subject(user: str) -> dict:
        bound = {"zids": [zids[user]]} if user in zids else {}
        return {"id": user, "usernames": [user], **bound}

    base = f"{PREFIX}/{check_fleet(fleet)}"
    rules, subjects, policies = [], [], []
    for i in sorted(vehicle_ids):
        v, p = f"vehicle-{i}", f"plant-{i}"
        rules += [
            {"id": f"{v}_tx", "permission": "allow", "flows": ["ingress"], "messages": ["put"],
             "key_exprs": [f"{base}/tx/{i}"]},
            {"id": f"{v}_rx_sub", "permission": "allow", "flows": ["ingress"],
             "messages": ["declare_subscriber"], "key_exprs": [f"{base}/rx/{i}"]},
            {"id": f"{v}_rx", "permission": "allow", "flows": ["egress"], "messages": ["put"],
             "key_exprs": [f"{base}/rx/{i}"]},
            {"id": f"{p}_truth", "permission": "allow", "flows": ["ingress"], "messages": ["put"],
             "key_exprs": [f"{base}/truth/{i}"]},
        ]
        if i == min(vehicle_ids):   # shared: the router's own subscriptions, told to its clients
            rules.append({"id": "router_subscriptions", "permission": "allow", "flows": ["egress"],
                          "messages": ["declare_subscriber"],
                          "key_exprs": [f"{base}/tx/**", f"{base}/truth/**"]})
        subjects += [subject(v), subject(p)]
        policies += [{"rules": [f"{v}_tx", f"{v}_rx_sub", f"{v}_rx", "router_subscriptions"],
                      "subjects": [v]},
                     {"rules": [f"{p}_truth", "router_subscriptions"], "subjects": [p]}]
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


def credentials_dir(loaded, run_dir) -> Path | None:
    """Where this run's Zenoh credentials are (generated on first use), None if off."""
    cfg = loaded.scenario.zenoh
    if cfg.auth == "off":
        return None
    if cfg.auth == "files":
        return resolved(loaded.source.parent / cfg.credentials_dir)
    directory = Path(run_dir) / "keys" / "zenoh"
    generate(directory, [v.id for v in loaded.scenario.vehicles])
    return directory


def node_auth(loaded, run_dir, user: str) -> dict | None:
    """Client config entries for ``user`` (None: authentication off). Says on stderr
    when ``user`` has no zid file (its session then gets a random Zenoh id: a router
    that binds ``user`` to a zid lets it in but denies it everything)."""
    directory = credentials_dir(loaded, run_dir)
    if directory is None:
        return None
    auth = client_auth(directory, user)
    if "id" not in auth:
        print(f"zenoh: warning: {directory} has no {user}{ZID}: this session is not bound "
              "to a Zenoh id (credentials made before zids; a router whose credentials "
              f"bind {user} to one will deny this session everything)",
              file=sys.stderr, flush=True)
    return auth


def users_of(loaded, role: str | None = None, vehicle: int | None = None) -> list[str]:
    """The users the processes of ``role`` ("router", "plant", "autopilot" with its
    ``vehicle``; None: every process of the run) authenticate as."""
    from comms.build import uses_distance
    scn = loaded.scenario
    ids = sorted(v.id for v in scn.vehicles) if role is None else [vehicle]
    out = ["router"] if role in (None, "router") else []
    if role in (None, "autopilot"):
        out += [f"vehicle-{i}" for i in ids]
    if role in (None, "plant") and uses_distance(scn):   # plants publish truth only then
        out += [f"plant-{i}" for i in ids]
    return out


def check_credentials(loaded, role: str | None = None, vehicle: int | None = None) -> None:
    """With ``zenoh.auth = "files"``: ``credentials_dir`` is a directory holding a usable
    ``<user>.cred`` for every user of ``role`` (``users_of``) and, for the router, a
    ``users.txt`` naming them all; every ``<user>.zid`` there that a process of ``role``
    reads (its own; the router: every client's) holds a zid (``ZID_RULE``; a missing one
    is allowed: unbound); else ConfigError naming the key, the directory and what is
    wrong (never a password). Reads the files; writes nothing."""
    cfg = loaded.scenario.zenoh
    if cfg.auth != "files":
        return
    directory = loaded.source.parent / cfg.credentials_dir
    head = f"zenoh.credentials_dir = {cfg.credentials_dir!r}"
    needed = users_of(loaded, role, vehicle)
    try:
        check_directory(directory, "zenoh credentials directory")
        names = [f"{u}.cred" for u in needed] + ([DICTIONARY] if "router" in needed else [])
        missing = [n for n in names if not os.path.lexists(directory / n)]
        if missing:
            raise CredentialsError(f"{directory} has no {', '.join(missing)} (a directory "
                                   "with users.txt and one <user>.cred per process)")
        for u in needed:
            credential(directory, u)
        ids = [v.id for v in loaded.scenario.vehicles]
        for u in client_users(ids) if "router" in needed else needed:
            if u != "router":
                zid(directory, u)
        if "router" in needed:
            unknown = [u for u in users_of(loaded) if u not in dictionary_users(directory)]
            if unknown:
                raise CredentialsError(f"zenoh credentials: {directory / DICTIONARY} has no "
                                       f"line for {', '.join(unknown)}")
    except (ConfigError, CredentialsError) as exc:
        raise ConfigError(f"{head}: {exc}", source=str(loaded.source)) from None
