"""Scenario files for fleets of any size on the paper's lawn-mower (studies and scale tests).

    python tools/fleet.py --vehicles 8 --topology ring --out /tmp/fleet8-ring.toml
    cpf run /tmp/fleet8-ring.toml --mode inprocess

The file inherits everything else from a base scenario (default: the paper's Strategy II,
event-triggered case) and replaces the vehicles and the topology:
- lanes: offsets d_k spaced evenly across the centre lane, |d| < turn radius (every lane
  of the lawn-mower must have a positive radius); the spacing is 10 m or less;
- starts: off the path and out of formation as in the paper (behind the first leg,
  staggered, headings 0/45/90 deg in turn), the same for the same n;
- topology: ``chain`` 1-2-...-n, ``ring`` (chain plus n-1), ``star`` (1 talks to all).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import tomli_w

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "configs" / "paper" / "strategy2-event.toml"
SIRENE = ROOT / "configs" / "vehicles" / "sirene.toml"
TOPOLOGIES = ("chain", "ring", "star")


def edges(n: int, topology: str) -> list[list[int]]:
    if topology == "chain":
        return [[k, k + 1] for k in range(1, n)]
    if topology == "ring":
        return [[k, k + 1] for k in range(1, n)] + ([[1, n]] if n > 2 else [])
    if topology == "star":
        return [[1, k] for k in range(2, n + 1)]
    raise ValueError(f"topology {topology!r}: expected one of {', '.join(TOPOLOGIES)}")


def fleet_scenario(n: int, topology: str = "chain", base: Path = PAPER,
                   turn_radius_m: float = 30.0, name: str | None = None) -> dict:
    """The scenario dict of an n-vehicle fleet (2 <= n <= 254, MAVLink system ids)."""
    if not 2 <= n <= 254:
        raise ValueError(f"--vehicles {n}: expected 2..254 (MAVLink system ids, 255 is the GCS)")
    spacing = min(10.0, 1.6 * turn_radius_m / max(1, n - 1))   # |d| <= 0.8 R
    vehicles = []
    for k in range(n):
        d = (k - (n - 1) / 2) * spacing
        vehicles.append({
            "id": k + 1, "model": str(SIRENE), "lane_offset_m": d,
            "initial": {"x_m": -10.0 - 10.0 * (k % 3), "y_m": d + (-5.0, 5.0)[k % 2],
                        "heading_deg": (0.0, 45.0, 90.0)[k % 3]}})
    return {"base": str(Path(base).resolve()),
            "run": {"name": name or f"fleet{n}-{topology}"},
            "path": {"turn_radius_m": turn_radius_m},
            "vehicles": vehicles,
            "topology": {"edges": edges(n, topology)}}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", type=int, required=True, help="fleet size n")
    ap.add_argument("--topology", choices=TOPOLOGIES, default="chain")
    ap.add_argument("--base", type=Path, default=PAPER, help="scenario to inherit from")
    ap.add_argument("--turn-radius", type=float, default=30.0, metavar="R",
                    help="path.turn_radius_m [m] (default 30, the paper's); lanes stay within 0.8 R")
    ap.add_argument("--out", type=Path, required=True, help="TOML file to write")
    args = ap.parse_args(argv)
    try:
        if not args.turn_radius > 0:
            raise ValueError(f"--turn-radius {args.turn_radius}: must be > 0")
        data = fleet_scenario(args.vehicles, args.topology, args.base, args.turn_radius)
    except ValueError as exc:
        print(f"fleet: error: {exc}", file=sys.stderr)
        return 2
    with args.out.open("wb") as f:
        tomli_w.dump(data, f)
    print(args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
