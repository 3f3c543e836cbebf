"""A field deployment's secrets, one bundle per host (``cpf keys``; docs/deployment.md,
"Making the deployment's secrets").

Every bundle is copied to the same place on its own host, ``keys/`` next to the
scenario file, so one scenario (``SETTINGS``) works on every host unchanged:

- ``shore``: the router's ``users.txt`` (every user), ``router.cred`` and every client
  process's ``<user>.zid`` (its Zenoh id, to which the router's access control binds
  that user: comms/zenoh_auth.py; an id, not a secret);
- ``vehicle-<i>``: ``vehicle-<i>.cred`` and ``vehicle-<i>.zid`` (its autopilot),
  ``plant-<i>.cred`` and ``plant-<i>.zid`` (its plant), ``vehicle-<i>-companion.key``
  (its companion link's key: 64 hex digits, its own) and ``gcs.key`` (the
  ground-station link's passphrase);
- ``gcs``: ``gcs.key`` and, with ``endpoints.gcs``, ``signing.keys``: the line for
  MAVProxy's ``~/.mavproxy/signing.keys`` (``host:port passphrase``);
- ``single-host`` instead of all of these: everything, for ``cpf run`` on one host.

The GCS link has one passphrase for the fleet: every vehicle sends to the one
``endpoints.gcs`` address, and MAVProxy signs and checks a connection with one key
(its ``signing key`` takes a passphrase, never a key, and hashes it as ``load_key``
does). Every password, key and Zenoh id comes from ``secrets``. ``write_bundles`` checks every
target first and writes nothing if one exists; each bundle is written into a hidden
temporary directory beside it and renamed into place, and a failure removes what the
call wrote, so no half bundle is ever left.
"""
from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

from comms.mavlink_signing import new_key_text, new_passphrase_text
from comms.zenoh_auth import (DICTIONARY, ZID, credential_text, dictionary_text, new_passwords,
                              new_zids, zid_text)
from runtime.config_vehicle import VEHICLE
from runtime.errors import ConfigError
from runtime.files import write_new_secret

KEYS_DIR = "keys"                                  # next to the scenario, on every host
COMPANION_KEY = f"vehicle-{VEHICLE}-companion.key"
GCS_KEY = "gcs.key"
SIGNING_KEYS = "signing.keys"                      # MAVProxy's ~/.mavproxy/signing.keys
SINGLE_HOST = "single-host"
SETTINGS = {                                       # the scenario's keys, the same everywhere
    "zenoh.auth": "files",
    "zenoh.credentials_dir": KEYS_DIR,
    "mavlink.signing.enabled": True,
    "mavlink.signing.generate": False,
    "mavlink.signing.companion_key_file": f"{KEYS_DIR}/{COMPANION_KEY}",
    "mavlink.signing.gcs_key_file": f"{KEYS_DIR}/{GCS_KEY}",
}


def toml_value(value) -> str:
    """A bool or string of ``SETTINGS`` as TOML writes it."""
    return ("true" if value else "false") if isinstance(value, bool) else f'"{value}"'


def scenario_lines() -> str:
    """``SETTINGS`` as the TOML a scenario holds."""
    out, table = [], None
    for key, value in SETTINGS.items():
        section, _, name = key.rpartition(".")
        if section != table:
            out += ([""] if table else []) + [f"[{section}]"]
            table = section
        out.append(f"{name} = {toml_value(value)}")
    return "\n".join(out) + "\n"


def differences(scenario) -> list[str]:
    """The keys of ``SETTINGS`` whose value in ``scenario`` is another, as ``key = value``."""
    out = []
    for key, wanted in SETTINGS.items():
        value = scenario
        for part in key.split("."):
            value = getattr(value, part)
        if value != wanted:
            out.append(f"{key} = {toml_value(value)}")
    return out


def bundles(vehicle_ids, gcs_address: tuple[str, int] | None = None,
            single_host: bool = False) -> dict[str, dict[str, str]]:
    """{bundle: {file name: text}}: new secrets for the fleet ``vehicle_ids`` (module doc).
    ``gcs_address`` (host, port): where the vehicles send to the ground station."""
    ids = sorted(vehicle_ids)
    passwords, zids = new_passwords(ids), new_zids(ids)
    gcs = new_passphrase_text()
    out = {"shore": {DICTIONARY: dictionary_text(passwords),
                     "router.cred": credential_text("router", passwords),
                     **{f"{u}{ZID}": zid_text(u, zids) for u in zids}}}
    for i in ids:
        v, p = f"vehicle-{i}", f"plant-{i}"
        out[v] = {f"{v}.cred": credential_text(v, passwords), f"{v}{ZID}": zid_text(v, zids),
                  f"{p}.cred": credential_text(p, passwords), f"{p}{ZID}": zid_text(p, zids),
                  COMPANION_KEY.replace(VEHICLE, str(i)): new_key_text(),
                  GCS_KEY: gcs}
    out["gcs"] = {GCS_KEY: gcs}
    if gcs_address is not None:
        host, port = gcs_address
        out["gcs"][SIGNING_KEYS] = f"{host}:{port} {gcs}"
    if single_host:
        everything = {}
        for name, files in out.items():
            if name != "gcs":
                everything.update(files)
        return {SINGLE_HOST: everything}
    return out


def _refusal(out: Path, names) -> str | None:
    """Why ``names`` cannot be written under ``out`` (without writing anything), or None."""
    if os.path.lexists(out) and not out.is_dir():
        return f"--out {out}: is not a directory"
    if not out.is_dir() and not out.parent.is_dir():
        return f"--out {out}: its parent {out.parent} is not a directory"
    taken = [str(out / n) for n in names if os.path.lexists(out / n)]
    if taken:
        return (f"--out {out}: {', '.join(taken)} already exist{'s' if len(taken) == 1 else ''}; "
                "cpf keys never overwrites secrets (move them away or choose another --out)")
    return None


def write_bundles(out: Path, made: dict[str, dict[str, str]]) -> list[Path]:
    """Write ``made`` (``bundles``) as ``out/<bundle>/<file>``: directories 0700, files
    0600; ``out`` is made (0700) if missing. Returns the bundles' paths. ConfigError
    naming the path if any bundle exists already or cannot be written; then nothing of
    this call is left (module doc)."""
    out = Path(out)
    why = _refusal(out, made)
    if why:
        raise ConfigError(why)
    created_out, done, temporary = False, [], []
    try:
        if not out.exists():
            out.mkdir(mode=0o700)
            created_out = True
        for name, files in made.items():
            tmp = Path(tempfile.mkdtemp(prefix=f".{name}.", suffix=".tmp", dir=out))
            temporary.append(tmp)
            for file, text in files.items():
                write_new_secret(tmp / file, text)
            os.rename(tmp, out / name)      # a bundle appears whole or not at all
            temporary.remove(tmp)
            done.append(out / name)
    except BaseException as exc:
        for path in temporary + done:
            shutil.rmtree(path, ignore_errors=True)
        if created_out:
            shutil.rmtree(out, ignore_errors=True)
        if isinstance(exc, OSError):
            what = exc.strerror or type(exc).__name__
            raise ConfigError(f"--out {out}: cannot write the secrets there ({what}); "
                              "nothing was written") from None
        raise
    return done
