"""``cpf keys --scenario S.toml --out DIR``: a field deployment's secrets, one bundle per
host (the layout and how it is written: comms/key_bundles.py; docs/deployment.md,
"Making the deployment's secrets"). Prints what it wrote, never a secret."""
from __future__ import annotations

import argparse
from pathlib import Path

KEYS_HELP = """\
Make the secrets of a field deployment of the scenario's fleet, one bundle per host,
under DIR (files 0600, directories 0700; passwords and keys from Python's secrets):

  DIR/shore/        users.txt, router.cred, every <user>.zid      the router's host
  DIR/vehicle-<i>/  vehicle-<i>.cred, vehicle-<i>.zid,            vehicle i's host
                    plant-<i>.cred, plant-<i>.zid,
                    vehicle-<i>-companion.key, gcs.key
  DIR/gcs/          gcs.key, signing.keys (with endpoints.gcs)    the ground station

A <user>.zid is that process's Zenoh id: the router lets a user in only with its
password and its id, and only one session per id at a time (a second one, while
the first is connected, is refused).

Copy each bundle to keys/ next to the scenario on its host (a boat's bundle holds
no other boat's credential or key); then the same scenario lines work on every host:

  [zenoh]
  auth = "files"
  credentials_dir = "keys"

  [mavlink.signing]
  enabled = true
  companion_key_file = "keys/vehicle-{vehicle}-companion.key"
  gcs_key_file = "keys/gcs.key"

The GCS link's key is a passphrase shared by the fleet and the ground station, as
MAVProxy takes it: mavproxy.py --master=udpin:HOST:PORT --cmd="signing key $(cat gcs.key)",
or append gcs/signing.keys to ~/.mavproxy/signing.keys. --single-host writes one
bundle, DIR/single-host/, with everything, for 'cpf run' on one host.

Nothing is ever overwritten: if DIR is a file, or a bundle exists in it, nothing is
written (exit status 2); a bundle appears whole or not at all.
"""


def add_keys_parser(sub) -> None:
    """The ``keys`` sub-command, on ``sub`` (argparse)."""
    keys = sub.add_parser("keys", help="make a field deployment's keys and credentials, "
                                       "one bundle per host",
                          description=KEYS_HELP,
                          formatter_class=argparse.RawDescriptionHelpFormatter)
    keys.add_argument("--scenario", type=Path, required=True,
                      help="scenario TOML file (its vehicles and endpoints.gcs)")
    keys.add_argument("--out", type=Path, required=True, metavar="DIR",
                      help="where to write the bundles (made if missing; its parent must exist)")
    keys.add_argument("--single-host", action="store_true",
                      help="one bundle with everything (DIR/single-host/), for cpf run on one host")
    keys.add_argument("--set", dest="overrides", action="append", default=[],
                      metavar="KEY=VALUE", help="override a scenario key (repeatable)")


def keys_command(args) -> int:
    """Exit status 0; ConfigError (exit 2) for a bad scenario or --out, nothing written."""
    from comms.key_bundles import (KEYS_DIR, SINGLE_HOST, bundles, differences,
                                   scenario_lines, write_bundles)
    from runtime.config import load_scenario
    from runtime.endpoints import gcs_address

    loaded = load_scenario(args.scenario, args.overrides)
    scn = loaded.scenario
    made = bundles([v.id for v in scn.vehicles], gcs_address(scn), args.single_host)
    written = write_bundles(args.out, made)
    print(f"cpf keys: wrote {len(written)} bundle{'s' * (len(written) != 1)} "
          f"(files 0600, directories 0700):")
    width = max(len(str(p)) for p in written)
    for path in written:
        where = ("this host (cpf run)" if path.name == SINGLE_HOST else
                 "the router's host" if path.name == "shore" else
                 "the ground station" if path.name == "gcs" else
                 f"vehicle {path.name.removeprefix('vehicle-')}'s host")
        print(f"  {str(path):<{width}}  {', '.join(made[path.name])}  -> {where}")
    print(f"Copy each bundle to {KEYS_DIR}/ next to the scenario on its host; the scenario's "
          "lines, the same on every host:\n")
    print("".join(f"  {line}\n" if line else "\n" for line in scenario_lines().splitlines()))
    stale = differences(scn)
    if stale:
        print(f"{loaded.source} does not say so yet; it has:")
        print("".join(f"  {line}\n" for line in stale))
    gcs = gcs_address(scn)
    if args.single_host or gcs is None:
        print("A ground station (MAVProxy) signs with the passphrase in gcs.key: "
              "--cmd=\"signing key $(cat keys/gcs.key)\"")
    else:
        print(f"MAVProxy: mavproxy.py --master=udpin:{gcs[0]}:{gcs[1]} "
              "--cmd=\"signing key $(cat gcs/gcs.key)\", or append gcs/signing.keys to "
              "~/.mavproxy/signing.keys")
    return 0
