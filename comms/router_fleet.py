"""The router's view of the fleet in real time: the mission time it announces, who is
silent, who came back, who restarted (docs/design.md section 12, docs/deployment.md
"Mission time" and "Restarts").

- **The mission time** (comms/mission_time.py): each HELLO is answered by a CLOCK; the
  epoch is decided once the fleet is up (the router's clock, ``t0``, moves to it and
  every vehicle is told), or taken up from the vehicles' READYs by a router started
  again while the mission goes on; every CLOCK_EVERY_S each vehicle is told again.
- **Silence**: a vehicle not heard for ``timeout_s`` (after it was first heard), or not
  up when the mission starts without it, is lost: recorded, and each neighbour gets a
  LOST message; heard again, it ``rejoined``.
- **Restarts**: a HELLO from a vehicle that had run is a restart. A rejoin or a restart
  is recorded, and JOINED goes both ways: each neighbour owes the vehicle its gamma and
  the vehicle owes each neighbour its own.

Every message goes out through ``link.deliver`` (the only sender on ``rx/<i>``).
"""
from __future__ import annotations

import math
import time

from comms.messages import CLOCK, JOINED, LOST, ROUTER_ID, GammaMessage, encode
from comms.mission_time import CLOCK_EVERY_S, MissionStart


class FleetWatch:
    def __init__(self, ids, neighbours_of: dict, timeout_s: float, start_timeout_s: float,
                 dt_us: int, core, link):
        self.ids, self.neighbours_of = ids, neighbours_of
        self.timeout_s, self.dt_s = timeout_s, dt_us * 1e-6
        self.core, self.link = core, link
        self.t0 = time.monotonic()           # mission time 0 (monotonic clock)
        self.mission = MissionStart(ids, start_timeout_s)
        self.heard: dict[int, float] = {}    # when each vehicle was last heard
        self.lost: dict[int, float] = {}     # vehicle -> when it was declared lost
        self.restarting: dict[int, int] = {}  # restarted vehicle -> its READY then
        self.events: list[dict] = []         # lost / rejoined / restarted / router_restarted
        self.clocks_sent = 0                 # CLOCK messages (their seq)
        self.last_clock = -math.inf

    def mission_s(self) -> float:
        return time.monotonic() - self.t0

    def stamp_s(self) -> float:
        """A notice's time tag: the mission time, 0 before the epoch (a tag is never
        negative: receivers refuse one)."""
        return max(0.0, self.mission_s())

    def answer_hellos(self) -> None:
        """The HELLOs the core has taken since the last call (module docstring)."""
        wall = time.time()
        hellos, self.core.hellos = self.core.hellos, []
        ready = self.core.ready
        for i, then in list(self.restarting.items()):
            if ready.get(i, -1) > then:   # ticking again: a later HELLO is a new restart
                del self.restarting[i]
        mission = self.mission
        for i in hellos:   # a HELLO is repeated until answered: one restart, one notice
            if i in ready and mission.epoch is not None and i not in self.restarting:
                self.restarting[i] = ready[i]
                self.rejoin(i, "restarted")
            mission.hello(i, wall)
        decided = mission.epoch is not None
        if not decided and self.core.epochs:   # started again while the mission goes on
            epoch = mission.adopt(self.core.epochs, wall, self.dt_s)
            if epoch is not None:
                self.t0 = time.monotonic() + (epoch - time.time())
                self.events.append({"vehicle": 0, "t_s": round(wall - epoch, 3),
                                    "event": "router_restarted"})
                print(f"router: taking up the mission under way at t = {wall - epoch:.1f} s "
                      "(its epoch from the vehicles' READY)", flush=True)
        epoch = mission.decide(wall)
        if epoch is not None and not decided and not mission.adopted:
            self.t0 = time.monotonic() + (epoch - time.time())
            missing = mission.missing()
            print(f"router: mission time 0 at {time.strftime('%H:%M:%S', time.gmtime(epoch))}"
                  f".{int(epoch % 1 * 1000):03d} UTC ("
                  + (f"starting without vehicles {missing}: not up in "
                     f"{mission.timeout_s:g} s)" if missing else "every vehicle is up)"),
                  flush=True)
            for i in missing:   # lost until heard: the run does not wait for them to end
                self.lose(i, f"not up in {mission.timeout_s:g} s")
        targets = hellos
        if epoch is not None and (not decided or time.monotonic() - self.last_clock >= CLOCK_EVERY_S):
            self.last_clock = time.monotonic()
            targets = self.ids
        for i in dict.fromkeys(targets):
            self.send_clock(i)

    def send_clock(self, i: int) -> None:
        """A CLOCK to vehicle i: the epoch (0: not yet), the router's wall clock, the
        highest seq had from i."""
        self.clocks_sent += 1
        self.link.deliver(i, encode(GammaMessage(ROUTER_ID, self.clocks_sent, time.time(),
                                                 self.mission.epoch or 0.0, CLOCK,
                                                 ack_seq=self.core.last_seq.get(i, 0), dst=i)))

    def rejoin(self, i: int, event: str) -> None:
        """Vehicle i restarted or came back: recorded, and JOINED both ways."""
        t_s = self.stamp_s()
        self.events.append({"vehicle": i, "t_s": round(t_s, 3), "event": event})
        print(f"router: vehicle {i} {event}; telling {list(self.neighbours_of[i])}", flush=True)
        notice = len(self.events)   # increasing: a later notice is not a duplicate
        for j in self.neighbours_of[i]:
            self.link.deliver(j, encode(GammaMessage(i, notice, t_s, 0.0, JOINED, dst=j)))
            self.link.deliver(i, encode(GammaMessage(j, notice, t_s, 0.0, JOINED, dst=i)))

    def watch_silence(self) -> None:
        """Lost and rejoined vehicles (module docstring)."""
        now = time.monotonic()
        for i, heard in list(self.heard.items()):
            if i in self.lost:
                if heard > now - self.timeout_s and heard >= self.lost[i]:
                    del self.lost[i]
                    self.rejoin(i, "rejoined")
            elif now - heard > self.timeout_s:
                self.lose(i, f"silent for {self.timeout_s:g} s")

    def lose(self, i: int, why: str) -> None:
        """Vehicle i is lost: recorded, and each neighbour told (a LOST message)."""
        t_s = self.stamp_s()
        self.lost[i] = time.monotonic()
        self.events.append({"vehicle": i, "t_s": round(t_s, 3), "event": "lost"})
        nbs = self.neighbours_of[i]
        print(f"router: vehicle {i} lost ({why}); telling {list(nbs)}", flush=True)
        notice = len(self.events)   # increasing: a later loss is not a duplicate
        for j in nbs:
            self.link.deliver(j, encode(GammaMessage(i, notice, t_s, 0.0, LOST, dst=j)))

    def all_lost(self) -> bool:
        return bool(self.lost) and len(self.lost) == len(self.ids)

    def stats(self) -> dict:
        mission = self.mission
        return {"lost_vehicles": self.events,
                "mission": {"epoch_unix_s": mission.epoch,
                            "taken_up_from_the_vehicles": mission.adopted,
                            "started_without": [] if mission.adopted else mission.missing()}}
