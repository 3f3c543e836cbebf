"""MAVLink 2 signing of a vehicle's links (both ends), from the scenario's key files.

``mavlink.signing``: with ``enabled``, the companion link is signed with the key in
``companion_key_file`` and the ground-station link with ``gcs_key_file`` (unsigned if
empty). Key paths are relative to the scenario file, and ``{vehicle}`` in one is
replaced by the id of the vehicle whose process reads it; ``generate = true`` uses
throwaway keys the harness wrote into ``<run_dir>/keys/`` instead. Keys are never
logged. Link ids: 0 on the companion link, 1 on the GCS link. ``check_key_files``
loads every key file the scenario names before anything starts (``cpf run``, ``cpf
plant|autopilot``), so a bad one is a ConfigError (exit 2) naming the key and the file.
"""
from __future__ import annotations

import time
from pathlib import Path

from comms.mavlink_signing import KeyFileError, Signer, Verifier, load_key
from runtime.config_vehicle import VEHICLE
from runtime.errors import ConfigError
from runtime.files import resolved

GENERATED = {"companion": "companion.key", "gcs": "gcs.key"}
LINK_IDS = {"companion": 0, "gcs": 1}


FIELDS = {"companion": "companion_key_file", "gcs": "gcs_key_file"}


def key_path(loaded, run_dir, link: str, vehicle: int | None = None) -> Path | None:
    """The key file of ``link`` for the processes of ``vehicle`` (its id replaces
    ``{vehicle}`` in the scenario's path); None if the link is unsigned."""
    cfg = loaded.scenario.mavlink.signing
    if not cfg.enabled:
        return None
    if cfg.generate:
        return Path(run_dir) / "keys" / GENERATED[link]
    try:
        name = cfg.key_file(FIELDS[link], vehicle)
    except ValueError as exc:        # a per-vehicle key asked for without a vehicle
        raise RuntimeError(str(exc)) from None
    return resolved(loaded.source.parent / name) if name else None


def link_signing(loaded, run_dir, vehicle: int | None = None) -> dict[str, dict]:
    """{link: {"signer": Signer, "verifier": Verifier}} for the signed links of
    ``vehicle``'s processes (``vehicle`` is needed when a key path has ``{vehicle}``)."""
    out = {}
    for link in GENERATED:
        path = key_path(loaded, run_dir, link, vehicle)
        if path is not None:
            try:
                key = load_key(path)
            except KeyFileError as exc:   # names the file, never the key
                raise RuntimeError(f"mavlink.signing ({link} link): {exc}") from None
            out[link] = {"signer": Signer(key, LINK_IDS[link], time.time),
                         "verifier": Verifier(key, time.time)}
    return out


def check_key_files(loaded, vehicle: int | None = None) -> None:
    """Every key file the scenario names for ``vehicle``'s processes (None: for every
    vehicle's; not the throwaway ones of ``generate``) is a usable key file
    (``load_key``); else ConfigError naming the key, the vehicle and the file."""
    cfg = loaded.scenario.mavlink.signing
    if not cfg.enabled or cfg.generate:
        return
    ids = sorted(v.id for v in loaded.scenario.vehicles) if vehicle is None else [vehicle]
    for field in FIELDS.values():
        pattern = getattr(cfg, field)
        if not pattern:
            continue
        for i in ids if VEHICLE in pattern else ids[:1]:
            name = cfg.key_file(field, i)
            try:
                load_key(loaded.source.parent / name)
            except KeyFileError as exc:   # names the file, never the key
                which = f" (vehicle {i})" if VEHICLE in pattern else ""
                raise ConfigError(f"mavlink.signing.{field} = {pattern!r}{which}: {exc}",
                                  source=str(loaded.source)) from None
