"""A vehicle's positions as it reported them, read back from a ``.tlog`` (``cpf collect``:
a vehicle with no plant truth, a real boat).

A tlog (comms/mavlink_udp.py ``TlogWriter``, MAVProxy's format) is records of an 8-byte
big-endian timestamp [us] and one MAVLink packet. ``reported_states`` keeps, per control
tick, the first state vehicle ``system_id``'s flight controller (component 1) sent:

- ODOMETRY (this project's plant): time_usec is sim time, so its tick is exact, and it
  holds x, y, heading, surge and yaw rate (sway is not measured: NaN);
- otherwise GLOBAL_POSITION_INT (a stock ArduPilot boat sends no ODOMETRY): lat/lon
  placed against the scenario's geodetic origin (``local_from_global``), heading from
  ``hdg`` (or the last ATTITUDE), yaw rate from the last ATTITUDE; its tick is the
  record's timestamp minus the tlog epoch (the companion's tlog stamps what it receives
  with the tick it is at), and surge is NaN (GLOBAL_POSITION_INT gives ground speed).

Never raises on the file's content: a record cut short ends the reading, counted in
``counters`` (``torn_bytes``), with packets that do not parse (``bad_data``).
"""
from __future__ import annotations

import math
import struct
from pathlib import Path

from comms.mavlink_codec import PLANT_COMPONENT, local_from_global
from comms.mavlink_receiver import MavlinkReceiver, measurement_from_msg

_TS = struct.Struct(">Q")
_NAN = float("nan")
_WANTED = frozenset({"ODOMETRY", "GLOBAL_POSITION_INT", "ATTITUDE"})
READ_BYTES = 1 << 20


def tlog_records(path: Path, counters: dict):
    """(timestamp [us], packet) of each record of the tlog at ``path``, in file order."""
    with Path(path).open("rb") as f:
        buf, pos, eof = b"", 0, False
        while True:
            if not eof and len(buf) - pos < 1 << 16:
                chunk = f.read(READ_BYTES)
                eof = not chunk
                buf, pos = buf[pos:] + chunk, 0
            if len(buf) - pos < 8 + 3:
                break
            magic, n = buf[pos + 8], buf[pos + 9]
            if magic == 0xFD:
                size = 12 + n + (13 if buf[pos + 10] & 1 else 0)
            elif magic == 0xFE:
                size = 8 + n
            else:   # not a record's start: the file's order is lost from here
                break
            if len(buf) - pos < 8 + size:
                if eof:
                    break
                continue
            yield _TS.unpack_from(buf, pos)[0], buf[pos + 8:pos + 8 + size]
            counters["records"] = counters.get("records", 0) + 1
            pos += 8 + size
        if len(buf) > pos:
            counters["torn_bytes"] = counters.get("torn_bytes", 0) + len(buf) - pos


def reported_states(path: Path, system_id: int, dt_us: int, epoch_us: int,
                    origin_deg: tuple[float, float]) -> tuple[dict, str, dict]:
    """({tick: (x, y, heading, surge, sway, yaw rate)}, the message they came from
    ("ODOMETRY", "GLOBAL_POSITION_INT" or "" if none), counters) of ``path``."""
    counters: dict = {}
    receiver = MavlinkReceiver(expected_system=system_id, wanted=_WANTED, fast=False)
    odometry, global_pos = {}, {}
    yaw = rate = _NAN
    for ts, packet in tlog_records(path, counters):
        for msg in receiver.feed(packet):
            if msg.get_srcComponent() != PLANT_COMPONENT:
                continue
            kind = msg.get_type()
            if kind == "ODOMETRY":
                try:
                    m = measurement_from_msg(msg)
                except ValueError:
                    counters["unsupported"] = counters.get("unsupported", 0) + 1
                    continue
                k, off = divmod(int(m.t_us), dt_us)
                if off == 0 and k >= 0:
                    odometry.setdefault(k, (m.x_m, m.y_m, m.heading_rad, m.surge_mps, _NAN,
                                            m.yaw_rate_rps))
            elif kind == "ATTITUDE":
                yaw, rate = float(msg.yaw), float(msg.yawspeed)
            elif kind == "GLOBAL_POSITION_INT" and ts >= epoch_us:
                x, y = local_from_global(msg.lat, msg.lon, *origin_deg)
                heading = yaw if msg.hdg == 65535 else math.radians(msg.hdg / 100.0)
                global_pos.setdefault((ts - epoch_us) // dt_us, (x, y, heading, _NAN, _NAN, rate))
    counters["bad_data"] = receiver.counters.get("bad_data", 0)
    if odometry:
        return odometry, "ODOMETRY", counters
    return global_pos, ("GLOBAL_POSITION_INT" if global_pos else ""), counters
