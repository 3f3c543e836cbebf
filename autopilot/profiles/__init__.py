"""Vehicle profiles, the autopilot's side: what the CPF autopilot drives, one class per
profile (``vehicles[].profile`` in the scenario), each in its own file. A side gives the
state it keeps from the vehicle's streams (``state``, None for an ODOMETRY vehicle), the
message types it keeps from the port (``keep``), its bring-up (``bring_up``) and, where
the vehicle needs one, its own real-time loop (``run_realtime``; None: the node life
cycle's driver). The plant's side of each profile is sil/vehicle/faces/. Adding a profile
is adding a file here (and one there) and its name to ``SIDES``."""
from __future__ import annotations

from autopilot.profiles.ardupilot import ArdupilotSide
from autopilot.profiles.sil import SilSide

SIDES = {"sil": SilSide, "ardupilot": ArdupilotSide}


def side_for(profile: str):
    """The side class of ``profile`` (a name the scenario schema has validated)."""
    return SIDES[profile]
