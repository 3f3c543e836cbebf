"""Reading a boat's speed command and its response out of tlogs, for
tools/identify_surge.py: the companion's SET_POSITION_TARGET_LOCAL_NED vx (body frames;
in a local frame, the speed of (vx, vy)) and the response (the heading projection of
LOCAL_POSITION_NED's (vx, vy) on ATTITUDE's yaw, or VFR_HUD's groundspeed or airspeed),
sampled on a grid (the command held, the response interpolated) and cut into segments
where either stream stops for more than a second."""
from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from comms.mavlink_codec import PLANT_COMPONENT  # noqa: E402
from comms.mavlink_receiver import MavlinkReceiver  # noqa: E402
from comms.tlog_reader import tlog_records  # noqa: E402

BODY_FRAMES = (8, 9, 12)          # MAV_FRAME_BODY_NED, BODY_OFFSET_NED, BODY_FRD
LOCAL_FRAMES = (1, 7)             # MAV_FRAME_LOCAL_NED, LOCAL_OFFSET_NED
VX_IGNORE = 8                     # POSITION_TARGET_TYPEMASK_VX_IGNORE
WANTED = frozenset({"SET_POSITION_TARGET_LOCAL_NED", "LOCAL_POSITION_NED", "ATTITUDE",
                    "VFR_HUD", "PARAM_VALUE"})
RESPONSES = ("heading", "groundspeed", "airspeed")
MAX_GAP_S = 1.0                   # a stream silent this long cuts the data into segments
MIN_SEGMENT_S = 5.0
MAX_SPAN_S = 86400.0              # commands and responses over more than a day: a stamp far off


@dataclass
class Series:
    """What a log holds: command and response samples, times in seconds."""

    cmd_t: list = field(default_factory=list)
    cmd_u: list = field(default_factory=list)
    resp_t: list = field(default_factory=list)
    resp_y: list = field(default_factory=list)
    resp_psi: list = field(default_factory=list)   # heading at the response [rad]
    wp_speed: float | None = None                   # WP_SPEED as the log shows it


# ---- reading ------------------------------------------------------------------------------

def read_tlog(path: Path, system: int | None, response: str = "heading") -> Series:
    """Commands to ``system`` and its responses from the tlog at ``path`` (``system``
    None: the only vehicle that sends LOCAL_POSITION_NED or VFR_HUD)."""
    if response not in RESPONSES:
        raise ValueError(f"response {response!r}: one of {', '.join(RESPONSES)}")
    counters: dict = {}
    receiver = MavlinkReceiver(expected_system=None, wanted=WANTED, fast=False)
    cmds, states = [], []          # (t, target system, u); (t, system, kind, values)
    for ts, packet in tlog_records(path, counters):
        t = ts * 1e-6
        for msg in receiver.feed(packet):
            kind = msg.get_type()
            if kind == "SET_POSITION_TARGET_LOCAL_NED":
                if msg.type_mask & VX_IGNORE:
                    continue
                if msg.coordinate_frame in BODY_FRAMES:
                    u = float(msg.vx)
                elif msg.coordinate_frame in LOCAL_FRAMES:
                    u = math.hypot(msg.vx, msg.vy)
                else:
                    continue
                if math.isfinite(u):
                    cmds.append((t, msg.target_system, u))
            elif msg.get_srcComponent() == PLANT_COMPONENT:
                states.append((t, msg.get_srcSystem(), kind, msg))
    systems = sorted({s for _, s, k, _ in states if k in ("LOCAL_POSITION_NED", "VFR_HUD")})
    if system is None:
        if not systems:
            raise ValueError(f"{path}: no vehicle reports LOCAL_POSITION_NED or VFR_HUD in it "
                             f"({counters.get('records', 0)} records read)")
        if len(systems) != 1:
            raise ValueError(f"{path}: vehicles {systems} report a speed: say which (--vehicle)")
        system = systems[0]
    out = Series()
    for t, target, u in cmds:
        if target in (system, 0):
            out.cmd_t.append(t)
            out.cmd_u.append(u)
    yaw = None
    for t, src, kind, msg in states:
        if src != system:
            continue
        if kind == "ATTITUDE":   # a non-finite heading is none: no response until the next
            yaw = float(msg.yaw) if math.isfinite(msg.yaw) else None
        elif kind == "PARAM_VALUE":
            name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else ""
            if name == "WP_SPEED":
                out.wp_speed = float(msg.param_value)
        elif kind == "LOCAL_POSITION_NED" and response == "heading" and yaw is not None:
            y = math.cos(yaw) * msg.vx + math.sin(yaw) * msg.vy
            if math.isfinite(y):   # as the commands: a non-finite sample is skipped
                out.resp_t.append(t)
                out.resp_y.append(y)
                out.resp_psi.append(yaw)
        elif kind == "VFR_HUD" and response != "heading":
            y = float(msg.groundspeed if response == "groundspeed" else msg.airspeed)
            if math.isfinite(y):
                out.resp_t.append(t)
                out.resp_y.append(y)
                out.resp_psi.append(math.nan if yaw is None else yaw)
    if not out.cmd_t:
        raise ValueError(f"{path}: no SET_POSITION_TARGET_LOCAL_NED speed command to vehicle {system}")
    if not out.resp_t:
        what = "LOCAL_POSITION_NED with ATTITUDE" if response == "heading" else "VFR_HUD"
        raise ValueError(f"{path}: no {what} from vehicle {system}")
    return out


def tlogs_of(source: Path, vehicle: int | None) -> list[Path]:
    """A tlog, or a run directory's companion tlogs (mavlink/vehicle-<id>*.tlog)."""
    if source.is_file():
        return [source]
    if source.is_dir():
        pattern = f"vehicle-{vehicle}*.tlog" if vehicle is not None else "vehicle-*.tlog"
        found = sorted((source / "mavlink").glob(pattern)) + sorted(source.glob(pattern))
        if found:
            return found
    raise ValueError(f"{source}: not a tlog, nor a run directory with mavlink/vehicle-*.tlog")


# ---- sampling -----------------------------------------------------------------------------

def segments(series: Series, dt: float) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """(commands, responses, headings) on a grid of dt, per stretch where both streams
    run (neither silent for more than MAX_GAP_S); commands held, responses interpolated."""
    ct, cu = np.asarray(series.cmd_t), np.asarray(series.cmd_u)
    rt, ry = np.asarray(series.resp_t), np.asarray(series.resp_y)
    rp = np.unwrap(np.nan_to_num(np.asarray(series.resp_psi)))
    order_c, order_r = np.argsort(ct, kind="stable"), np.argsort(rt, kind="stable")
    ct, cu, rt, ry, rp = ct[order_c], cu[order_c], rt[order_r], ry[order_r], rp[order_r]
    t0, t1 = max(ct[0], rt[0]), min(ct[-1], rt[-1])
    if t1 - t0 < MIN_SEGMENT_S:
        return []
    if t1 - t0 > MAX_SPAN_S:   # the grid would take memory without bound
        raise ValueError(f"commands and responses span {t1 - t0:.0f} s, over {MAX_SPAN_S:g} s "
                         f"(an identification run takes minutes: a time stamp far off?)")
    grid = np.arange(t0, t1, dt)
    ic = np.searchsorted(ct, grid, side="right") - 1
    ir = np.searchsorted(rt, grid, side="right") - 1
    ok = (ic >= 0) & (ir >= 0) & (ir < len(rt) - 1)
    ic, ir = np.clip(ic, 0, None), np.clip(ir, 0, len(rt) - 2)
    fresh = ok & (grid - ct[ic] <= MAX_GAP_S) & (rt[ir + 1] - rt[ir] <= MAX_GAP_S)
    u = cu[ic]
    span = np.where(rt[ir + 1] > rt[ir], rt[ir + 1] - rt[ir], 1.0)
    w = np.clip((grid - rt[ir]) / span, 0.0, 1.0)
    y = ry[ir] + w * (ry[ir + 1] - ry[ir])
    psi = rp[ir] + w * (rp[ir + 1] - rp[ir])
    out, start = [], None
    n_min = int(MIN_SEGMENT_S / dt)
    for k, good in enumerate(np.append(fresh, False)):
        if good and start is None:
            start = k
        elif not good and start is not None:
            if k - start >= n_min:
                out.append((u[start:k], y[start:k], psi[start:k]))
            start = None
    return out
