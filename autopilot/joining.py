"""How an autopilot joins a real-time mission and keeps its vehicle in it (docs/deployment.md
"Mission time" and "Restarts"), for an AutopilotProcess ``proc``:

- ``begin_realtime``: the mission time first (``join_mission``: HELLO until the router's
  CLOCK, then sleep until the epoch); a vehicle still at its t = 0 while the mission is
  under way (a late bring-up) gets a first setpoint stamped at the mission's tick, which
  sets its clock there; a vehicle already running (this autopilot restarted) is taken
  as it is;
- ``take_back_vehicle``: the vehicle rebooted (disarmed, its clock back at t = 0) while
  this autopilot went on: brought up again, its clock set to the mission's tick;
- ``say_router_news``: the router gone silent or back, in the log and as a STATUSTEXT.
"""
from __future__ import annotations

import time

from autopilot import companion
from comms.mavlink_codec import PLANT_COMPONENT
from comms.mavlink_vehicle import MODE_FLAG_ARMED
from comms.messages import HELLO, GammaMessage, encode
from comms.mission_time import HELLO_EVERY_S
from runtime.node_io import Stalled
from runtime.signals import Setpoint


def set_vehicle_clock(proc, k0: int) -> None:
    """A setpoint stamped t_k0, holding still: the vehicle's clock starts there."""
    proc.port.now_us = k0 * proc.dt_us
    proc.port.send(proc.port.codec.encode_setpoint(Setpoint(k0 * proc.dt_us, 0.0, 0.0), proc.vid))
    proc.measurements.clear()


def begin_realtime(proc) -> None:
    """The mission time first (``join_mission``); then, joining a mission under way
    with the vehicle still at its t = 0 (a late bring-up), its clock is set to the
    mission's tick (a setpoint stamped then, holding still) so that it ticks with the
    fleet; a vehicle already running (this autopilot restarted) is taken as it is."""
    k0 = join_mission(proc)
    proc.wait("measurement from the plant", lambda: bool(proc.measurements),
              lambda: proc.drain_mavlink(0.2))
    if k0 > 0 and max(proc.measurements) == 0:
        set_vehicle_clock(proc, k0)
        proc.last_k = k0
    else:   # the first tick is the newest measurement's: none skipped before it
        proc.last_k = max(proc.measurements) - 1


def join_mission(proc) -> int:
    """Real time: HELLO to the router (with a HEARTBEAT to the vehicle, which waits
    for its companion meanwhile) every HELLO_EVERY_S until a CLOCK gives the mission
    epoch, then sleep until it; the mission's tick now (0 unless joining late)."""
    mission = proc.timing.mission
    hello = encode(GammaMessage(proc.vid, 0, 0.0, 0.0, HELLO))
    last = [-HELLO_EVERY_S]

    def poll() -> bool:
        if time.monotonic() - last[0] >= HELLO_EVERY_S:
            last[0] = time.monotonic()
            proc.bus.send(hello)
            proc.port.send(proc.heartbeat_packet())
        proc.drain_mavlink(0.0)
        return proc.drain_bus(0.1)
    proc.drain_bus(0.0)      # what queued during the bring-up (stale for offsets)
    mission.measuring = True
    try:   # a CLOCK that answers this HELLO (the epoch, and a fresh offset)
        proc.wait("mission time (a CLOCK) from the router",
                  lambda: mission.epoch is not None and mission.offsets, poll)
    finally:
        mission.measuring = False
    ahead = mission.epoch - time.time()
    if ahead > proc.stall_s:
        raise Stalled(f"autopilot {proc.vid}: the mission epoch is {ahead:.0f} s ahead of this "
                      "host's clock: are the hosts' clocks synchronised (NTP)?")
    if ahead > 0:
        time.sleep(ahead)
    k0 = mission.tick_at(time.time())
    offsets = mission.stats()
    print(f"autopilot {proc.vid}: mission time " + (f"under way: joining at tick {k0}"
          if k0 else "0 now") + f" (clock offset to the router, latency included: "
          f"{offsets['offset_min_ms']:g} ms)", flush=True)
    return k0


def vehicle_disarmed(proc) -> bool:
    hb = proc.port.receiver.last_heartbeat
    return hb is not None and hb.component_id == PLANT_COMPONENT and \
        not hb.base_mode & MODE_FLAG_ARMED


def take_back_vehicle(proc) -> None:
    """Real time: the vehicle restarted (a flight controller's reboot: disarmed, its
    clock at t = 0) while this autopilot went on: bring it up again (mission, arming,
    GUIDED) and set its clock to the mission's tick (a first setpoint stamped then),
    as for a late start; the coordination state goes on as it was."""
    print(f"autopilot {proc.vid}: the vehicle restarted (disarmed, its clock at 0): "
          "bringing it up again", flush=True)
    proc.vehicle_restarted = False
    proc.taking_back = True   # its t = 0 measurements still queued are not a new restart
    proc.vehicle_restarts += 1
    proc.port.receiver.keep = companion.KEEP | proc.side.keep   # acks and texts again
    proc.bring_up()
    k0 = proc.timing.mission.tick_at(time.time())
    set_vehicle_clock(proc, k0)
    proc.last_k = max(proc.last_k, k0)


def say_router_news(proc, k: int) -> None:
    """Real time: the router gone silent, or back, in this log and as a STATUSTEXT to
    the vehicle (which forwards it to a ground station). Meanwhile the vehicle keeps
    its failsafes and coordinates on its estimates (eq. 14): nothing else changes."""
    news = proc.timing.router_news()
    if news is None:
        return
    t = k * proc.dt_us * 1e-6
    text = (f"router silent {proc.timing.router_timeout_s:g} s: on estimates" if news == "silent"
            else "router heard again")
    print(f"autopilot {proc.vid}: t = {t:g} s: {text}", flush=True)
    for packet in proc.port.codec.statustext("warning" if news == "silent" else "info",
                                             f"CPF {text}"):
        proc.port.send(packet)
