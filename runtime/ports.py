"""Pick a free port base for a run on this host (``--port-base auto``)."""
from __future__ import annotations

import random
import socket


def ports_needed(base: int, ids) -> list[tuple[str, int]]:
    out = [("tcp", base), ("udp", base + 1)]             # Zenoh router, lockstep clock
    for i in ids:                                        # plant, autopilot, its clock
        out += [("udp", base + 10 * i), ("udp", base + 10 * i + 1), ("udp", base + 10 * i + 2)]
    return out


def _free(kind: str, port: int) -> bool:
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM if kind == "tcp" else socket.SOCK_DGRAM)
    try:
        sock.bind(("127.0.0.1", port))
        return True
    except OSError:
        return False
    finally:
        sock.close()


def free_port_base(ids, tries: int = 200, rng: random.Random | None = None) -> int:
    """A base whose router and MAVLink ports are all free now (randomized: parallel
    runs rarely try the same base)."""
    rng = rng or random.Random()
    top = 10 * max(ids) + 3
    for _ in range(tries):
        base = rng.randrange(20000, 60000 - top)
        if all(_free(kind, port) for kind, port in ports_needed(base, ids)):
            return base
    raise RuntimeError("no free port base found; pass --port-base N")
