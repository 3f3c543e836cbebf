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
"""
from __future__ import annotations

import os
import secrets
import time
from pathlib import Path

from comms.zenoh_keys import PREFIX, check_fleet
from runtime.errors import ConfigError
from runtime.files import (DICTIONARY_MAX_BYTES, SECRET_MAX_BYTES, check_directory, read_file,
                           resolved, write_new_secret)

DICTIONARY = "users.txt"
READY = ".complete"          # written last by whoever generated a directory


class CredentialsError(RuntimeError):
    """A credentials file missing or unreadable (the message names the file, never its
    content)."""


def users(vehicle_ids) -> list[str]:
    return ["router"] + [f"{role}-{i}" for i in sorted(vehicle_ids) for role in ("vehicle", "plant")]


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
    passwords = new_passwords(vehicle_ids)
    write_new_secret(directory / DICTIONARY, dictionary_text(passwords))
    for u in passwords:
        write_new_secret(directory / f"{u}.cred", credential_text(u, passwords))
    write_new_secret(directory / READY, "")


def _wait_complete(directory: Path, timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not (directory / READY).exists():
        if time.monotonic() > deadline:
            raise CredentialsError(f"zenoh credentials in {directory} never completed")
        time.sleep(0.02)


def _text(path: Path, max_bytes: int) -> str:
    """The text of a credentials file under the file rules (runtime/files.py)."""
    try:
        return read_file(path, "zenoh credentials file", max_bytes).decode("utf-8")
    except ConfigError as exc:      # names the file and the rule, never the content
        raise CredentialsError(str(exc)) from None
    except UnicodeDecodeError:
        raise CredentialsError(f"zenoh credentials file {path}: is not UTF-8 text") from None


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


def client_auth(directory: Path, user: str) -> dict:
    """Config entries of a client session authenticating as ``user``."""
    name, password = credential(directory, user)
    return {"transport/auth/usrpwd": {"user": name, "password": password}}


def router_auth(directory: Path, fleet: str, vehicle_ids) -> dict:
    """Config entries of the router: its credentials, the dictionary, the ACL. Turns on
    the router's log of the sessions the authenticator refuses, with the reason
    (comms/zenoh_session.py ``log_refused_sessions``)."""
    dictionary = Path(directory) / DICTIONARY
    dictionary_users(directory)      # the file rules: Zenoh reads it next
    name, password = credential(directory, "router")
    from comms.zenoh_session import log_refused_sessions   # imports zenoh: only here
    log_refused_sessions()
    return {"transport/auth/usrpwd": {"user": name, "password": password,
                                      "dictionary_file": str(resolved(dictionary))},
            "access_control": access_control(fleet, vehicle_ids)}


def access_control(fleet: str, vehicle_ids) -> dict:
    """Default deny; per vehicle and plant exactly what their role needs (module doc)."""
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
        subjects += [{"id": v, "usernames": [v]}, {"id": p, "usernames": [p]}]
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
    """Client config entries for ``user`` (None: authentication off)."""
    directory = credentials_dir(loaded, run_dir)
    return None if directory is None else client_auth(directory, user)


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
    ``users.txt`` naming them all; else ConfigError naming the key, the directory and
    what is wrong (never a password). Reads the files; writes nothing."""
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
        if "router" in needed:
            unknown = [u for u in users_of(loaded) if u not in dictionary_users(directory)]
            if unknown:
                raise CredentialsError(f"zenoh credentials: {directory / DICTIONARY} has no "
                                       f"line for {', '.join(unknown)}")
    except (ConfigError, CredentialsError) as exc:
        raise ConfigError(f"{head}: {exc}", source=str(loaded.source)) from None
