"""Vehicle faces: how the simulated vehicle presents itself to its companion computer,
one class per profile (``vehicles[].profile`` in the scenario), each in its own file.

A face decides what the flight controller makes of a companion's setpoint (``target``,
``on_target``), what the inner loop is given (``references``), its own timeouts
(``check``), the refusals of arming and mode changes (``arm_refusal``,
``mode_refusal``), what the vehicle sends on its companion link each tick and on
silence (``publish``, ``resend``), the streams it starts with, its telemetry clock, and
how long it may take to boot. A face whose hooks add nothing to the flight
controller's own rules says so (``passive``), and a control tick leaves them out.
The autopilot's side of each profile is autopilot/profiles/. Adding a profile is
adding a file here (and one there) and its name to ``FACES``.
"""
from __future__ import annotations

from sil.vehicle.faces.ardupilot import ArdupilotFace
from sil.vehicle.faces.sil import SilFace

FACES = {"sil": SilFace, "ardupilot": ArdupilotFace}


def face_for(profile: str):
    """The face class of ``profile`` (a name the scenario schema has validated)."""
    return FACES[profile]
