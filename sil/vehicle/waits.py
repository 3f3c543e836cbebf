"""The plant's real-time waits at the edges of a run (sil/vehicle/process.py): for the
autopilot's first setpoint, which starts the vehicle's clock (at t_k when the mission is
under way), and, for a stock face, after the last tick while its companion still talks
(a Rover goes on after the run: the autopilot puts it in its end mode then)."""
from __future__ import annotations

import time

from runtime.signals import Setpoint

RESEND_S = 0.05   # on silence, the last measurement again after this long (both modes)
LINGER_S, LINGER_MAX_S = 1.0, 15.0   # a stock face after the run: until its companion is quiet


def start_tick(t_us: int, dt_us: int, n_ticks: int) -> int:
    """The tick a first setpoint stamped ``t_us`` starts the vehicle's clock at: its own,
    within the run (a stamp past the run's last tick, forged or garbled, starts the last
    one; a negative one, tick 0)."""
    return max(0, min(t_us // dt_us, n_ticks - 1))


def first_setpoint(plant) -> None:
    """Real time starts when the autopilot sends its first setpoint (after arming,
    GUIDED and the mission epoch: autopilot/joining.py ``join_mission``): until then
    the vehicle holds at t = 0, serves its links and repeats measurement 0, so a
    slow-starting autopilot misses no tick; its HEARTBEATs keep the wait alive (the
    fleet may wait for its last vehicle). A first setpoint stamped t_k > 0 (an
    autopilot that joins a mission under way) sets the vehicle's clock to t_k."""
    got: list[Setpoint] = []

    def poll() -> bool:
        heard = plant.companion_heard
        plant.poll_gcs(throttled=True)
        got.extend(plant.serve(plant.links["companion"], RESEND_S))
        if not got:
            plant.face.resend(plant)
        return plant.companion_heard != heard
    plant.wait("setpoint from the autopilot", lambda: bool(got), poll,
              stall_s=plant.stall_s + plant.face.boot_extra_s)
    k0 = start_tick(got[0].t_us, plant.dt_us, plant.n_ticks)
    if k0 > 0:   # the mission is under way: the vehicle's clock joins it
        plant.node.t_us = k0 * plant.dt_us
        plant.rt_step = k0 * plant.node.steps_per_tick - 1
        plant.fc.state.on_companion_heartbeat(plant.now_s())
        print(f"plant {plant.vid}: joining the mission under way at t = {plant.now_s():g} s",
              flush=True)
    for sp in got:
        plant.vehicle.accept(sp)


def linger(plant) -> None:
    """A stock face after its last tick: serve the links until the companion has been
    quiet LINGER_S (at most LINGER_MAX_S), as a Rover that goes on after the run would."""
    end, quiet = time.monotonic() + LINGER_MAX_S, time.monotonic() + LINGER_S
    link = plant.links["companion"]
    while time.monotonic() < min(end, quiet):
        plant.poll_gcs(throttled=True)
        before = link.frames
        plant.serve(link, 0.05)
        if link.frames != before:
            quiet = time.monotonic() + LINGER_S
