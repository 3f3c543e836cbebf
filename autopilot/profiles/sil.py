"""The autopilot's side of profile "sil": our own SIL vehicle (sil/vehicle/faces/sil.py on
the plant's side), or any vehicle that takes companion setpoints and sends ODOMETRY the
way docs/design.md section 4 describes. Bring-up: the lane as a mission, arming, GUIDED
(autopilot/companion.py); the loop: the node life cycle's own drivers (runtime/node.py)."""
from __future__ import annotations

from autopilot import companion


class SilSide:
    state = None          # the measurement is ODOMETRY: no stream state to keep
    keep = frozenset()    # no extra message types kept from the port's receiver

    def __init__(self, scn):
        pass

    def bring_up(self, proc, bring_up) -> str:
        """Mission upload, arming, GUIDED; what to say it took."""
        bring_up(companion.CONNECT_S).run(proc.mission)
        proc.port.receiver.keep = frozenset()   # started: acks and texts are no longer kept
        return f"mission uploaded ({len(proc.mission)} items), armed, GUIDED"

    def run_realtime(self, proc) -> None:
        return None       # the base's real-time driver
