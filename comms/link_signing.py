"""MAVLink 2 signing of a vehicle's links (both ends), from the scenario's key files.

``mavlink.signing``: with ``enabled``, the companion link is signed with the key in
``companion_key_file`` and the ground-station link with ``gcs_key_file`` (unsigned if
empty). Key paths are relative to the scenario file; ``generate = true`` uses
throwaway keys the harness wrote into ``<run_dir>/keys/`` instead. Keys are never
logged. Link ids: 0 on the companion link, 1 on the GCS link. ``check_key_files``
loads every key file the scenario names before anything starts (``cpf run``, ``cpf
plant|autopilot``), so a bad one is a ConfigError (exit 2) naming the key and the file.
"""
from __future__ import annotations

import time
from pathlib import Path

from comms.mavlink_signing import KeyFileError, Signer, Verifier, load_key
from runtime.errors import ConfigError
from runtime.files import resolved

GENERATED = {"companion": "companion.key", "gcs": "gcs.key"}
LINK_IDS = {"companion": 0, "gcs": 1}


def key_path(loaded, run_dir, link: str) -> Path | None:
    cfg = loaded.scenario.mavlink.signing
    if not cfg.enabled:
        return None
    if cfg.generate:
        return Path(run_dir) / "keys" / GENERATED[link]
    name = cfg.companion_key_file if link == "companion" else cfg.gcs_key_file
    return resolved(loaded.source.parent / name) if name else None


def link_signing(loaded, run_dir) -> dict[str, dict]:
    """{link: {"signer": Signer, "verifier": Verifier}} for the signed links."""
    out = {}
    for link in GENERATED:
        path = key_path(loaded, run_dir, link)
        if path is not None:
            try:
                key = load_key(path)
            except KeyFileError as exc:   # names the file, never the key
                raise RuntimeError(f"mavlink.signing ({link} link): {exc}") from None
            out[link] = {"signer": Signer(key, LINK_IDS[link], time.time),
                         "verifier": Verifier(key, time.time)}
    return out


def check_key_files(loaded) -> None:
    """Every key file the scenario names (not the throwaway ones of ``generate``) is a
    usable key file (``load_key``); else ConfigError naming the key and the file."""
    cfg = loaded.scenario.mavlink.signing
    if not cfg.enabled or cfg.generate:
        return
    for field in ("companion_key_file", "gcs_key_file"):
        name = getattr(cfg, field)
        if name:
            try:
                load_key(loaded.source.parent / name)
            except KeyFileError as exc:   # names the file, never the key
                raise ConfigError(f"mavlink.signing.{field} = {name!r}: {exc}",
                                  source=str(loaded.source)) from None
