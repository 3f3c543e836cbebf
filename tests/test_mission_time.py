"""The mission time of real-time runs (comms/mission_time.py) and rejoining a mission
under way: the router's start decision, a vehicle's ticks from the epoch, the CLOCK /
HELLO / JOINED messages and their hostile forms, the coordinator's owed broadcasts and
the node's resume."""
import math

import pytest

from comms.messages import (CLOCK, HELLO, JOINED, ROUTER_ID, STATE, DecodeError, GammaMessage,
                            InboxFilter, decode, encode)
from comms.mission_time import MissionClock, MissionStart
from comms.router import RouterCore
from tests.test_coordinator import make

EPOCH = 1_797_900_000.25   # a UNIX time in 2026


# ---- the router's start -------------------------------------------------------------------

def test_the_epoch_waits_for_every_vehicle_then_comes_a_margin_ahead():
    start = MissionStart([1, 2, 3], timeout_s=60.0, margin_s=1.0)
    assert start.decide(100.0) is None                 # nobody up
    start.hello(1, 100.0)
    start.hello(2, 101.0)
    assert start.decide(102.0) is None and start.missing() == [3]
    start.hello(3, 103.0)
    assert start.decide(103.5) == 104.5                # all up: 1 s ahead
    start.hello(3, 200.0)
    assert start.decide(300.0) == 104.5                # decided once, for good


def test_the_epoch_comes_without_a_vehicle_that_is_not_up_in_time():
    start = MissionStart([1, 2], timeout_s=10.0, margin_s=1.0)
    start.hello(1, 50.0)
    assert start.decide(59.9) is None
    assert start.decide(60.0) == 61.0 and start.missing() == [2]


# ---- a vehicle's clock --------------------------------------------------------------------

def test_ticks_count_from_the_epoch_and_offsets_only_while_joining():
    clock = MissionClock(100_000)
    clock.on_clock(0.0, EPOCH - 5, 0, EPOCH - 4.999)     # router still waiting: no epoch
    assert clock.epoch is None and clock.offsets == []   # not measuring
    clock.measuring = True
    clock.on_clock(EPOCH, EPOCH - 1.0, 17, EPOCH - 0.998)
    clock.measuring = False
    clock.on_clock(EPOCH + 9, EPOCH + 3.0, 99, EPOCH + 3.5)   # another epoch: ignored
    assert clock.epoch == EPOCH and clock.last_seq == 17
    assert clock.offsets == [pytest.approx(0.002, abs=1e-6)]
    assert clock.tick_at(EPOCH - 3.0) == 0
    assert clock.tick_at(EPOCH + 0.05) == 0
    assert clock.tick_at(EPOCH + 12.34) == 123
    assert clock.stats()["offset_min_ms"] == pytest.approx(2.0, abs=1e-3)


# ---- the messages, genuine and hostile ----------------------------------------------------

def test_a_clock_carries_a_unix_epoch_and_round_trips():
    msg = GammaMessage(ROUTER_ID, 4, EPOCH + 2.5, EPOCH, CLOCK, ack_seq=321, dst=2)
    assert decode(encode(msg)) == msg


@pytest.mark.parametrize("epoch", [-1.0, 1e11, math.inf, math.nan])
def test_a_clock_with_a_hostile_epoch_is_refused(epoch):
    with pytest.raises(DecodeError) as err:
        decode(encode(GammaMessage(ROUTER_ID, 1, EPOCH, epoch, CLOCK, dst=2)))
    assert err.value.reason in ("out_of_range", "non_finite")


def test_a_state_may_not_carry_an_epoch_sized_gamma():
    with pytest.raises(DecodeError, match="out_of_range"):
        decode(encode(GammaMessage(1, 1, 0.1, EPOCH, STATE)))


@pytest.mark.parametrize("sender, dst", [(3, 2), (ROUTER_ID, 3)])
def test_a_clock_not_from_the_router_or_for_another_vehicle_is_dropped(sender, dst):
    """A vehicle cannot set another's mission time (and the access control would not let
    it put on rx/<i> anyway); a dropped CLOCK changes no state."""
    inbox = InboxFilter(2, [1, 3])
    assert not inbox.accept(GammaMessage(sender, 1, EPOCH, EPOCH, CLOCK, dst=dst))
    assert inbox.dropped == {"clock_not_from_router": 1}
    assert inbox.accept(GammaMessage(ROUTER_ID, 2, EPOCH, EPOCH, CLOCK, dst=2))


def test_the_router_takes_a_hello_only_in_real_time_and_counts_seqs():
    core = RouterCore(_channel(), [1, 2], 100_000)
    core.on_payload(1, encode(GammaMessage(1, 0, 0.0, 0.0, HELLO)), now_us=0)
    assert core.hellos == [1] and core.received[1] == 0
    core.on_payload(2, encode(GammaMessage(1, 0, 0.0, 0.0, HELLO)), now_us=0)   # forged
    assert core.hellos == [1] and core.rejected["sender_mismatch"] == 1
    core.on_payload(1, encode(GammaMessage(1, 0, 0.0, 0.0, HELLO)))             # lockstep
    assert core.hellos == [1] and core.rejected["unexpected_kind"] == 1
    core.on_payload(1, encode(GammaMessage(1, 7, 0.1, 1.0, STATE)), now_us=0)
    core.on_payload(1, encode(GammaMessage(1, 5, 0.2, 1.0, STATE)), now_us=0)
    assert core.last_seq == {1: 7}
    core.on_payload(1, encode(GammaMessage(1, 9, 0.0, 0.0, JOINED, dst=2)), now_us=0)
    assert core.rejected["unexpected_kind"] == 2   # only the router tells who joined


def _channel():
    from comms.build import channel_from_scenario
    from runtime.config import load_scenario
    return channel_from_scenario(load_scenario("configs/paper/strategy2-event.toml").scenario)


# ---- rejoining: the coordinator and the node ----------------------------------------------

def test_a_rejoined_neighbour_is_owed_a_broadcast_whatever_the_trigger():
    c = make(1)                      # event-triggered, epsilon 1 m
    gamma = c.blocks[c.neighbours[0]].estimate(1)   # no error: no trigger
    assert c.sends_due(gamma, 5) == []
    c.rejoined(c.neighbours[0])
    assert c.sends_due(gamma, 5) == [0]
    c.commit_sends([(0, 1)], gamma, 0.6)
    assert c.sends_due(gamma, 6) == []
    c.rejoined(99)                   # not a neighbour: nothing owed
    assert c.sends_due(gamma, 7) == []


def test_a_resumed_coordinator_waits_to_hear_its_neighbours_and_owes_them():
    c = make(1)
    c.resume(123.0)
    assert all(b.estimate(1) == 123.0 for b in c._unique_blocks)
    assert c.correction(123.0) == 0.0          # no neighbour heard yet: v_tilde 0
    assert c.sends_due(123.0, 3) == [0]
    j = c.neighbours[0]
    c.receive_state(j, 1, 10.0, 120.0, 10.0)   # heard again: used
    assert c.correction(123.0) != 0.0


def test_a_resumed_node_puts_its_target_where_its_vehicle_is():
    from autopilot.build import autopilot_node
    from runtime.config import load_scenario
    from runtime.signals import Measurement
    node = autopilot_node(load_scenario("configs/paper/strategy2-event.toml"), 2)
    lane = node.cfg.lane
    x, y, dx, dy = lane.point_and_derivative(60.0)
    t_us = 40_000_000            # 40 s in: an undisturbed target would be near 50 m
    gamma = node.resume(Measurement(t_us, x, y, math.atan2(dy, dx), 1.2, 0.0), seq=41)
    assert gamma == pytest.approx(60.0, abs=0.3)
    assert node.seq == 41
    sp, outbox, _ = node.step(Measurement(t_us, x, y, math.atan2(dy, dx), 1.2, 0.0), [])
    assert [m.seq for m in outbox] == [42]   # owed at once, numbered on from the fleet's
    assert outbox[0].gamma == pytest.approx(node.gamma)



@pytest.mark.parametrize("t_us, tick", [(0, 0), (99_999, 0), (1_234_567, 12), (-5, 0),
                                        (10**15, 299), (2**32 * 1000, 299)])
def test_a_first_setpoint_starts_the_vehicle_clock_within_the_run(t_us, tick):
    """A vehicle joining a mission under way starts at its first setpoint's stamp; a
    stamp beyond the run (garbled, forged) cannot take it past the run's last tick."""
    from sil.vehicle.waits import start_tick
    assert start_tick(t_us, 100_000, 300) == tick


def test_a_restarted_router_takes_up_only_an_epoch_its_ready_agrees_with():
    """A router started again takes the mission epoch from the vehicles' READYs (epoch,
    tick); one whose tick does not fit it (forged, or a stale run's) is not taken."""
    start = MissionStart([1, 2, 3], timeout_s=60.0)
    wall = EPOCH + 70.0                                   # 70 s into the mission, dt 0.1 s
    assert start.adopt({2: (EPOCH - 3600.0, 700)}, wall, 0.1) is None   # an hour off
    assert start.adopt({2: (EPOCH + 50.0, 700)}, wall, 0.1) is None     # its tick says 70 s
    assert start.epoch is None and not start.adopted
    assert start.adopt({2: (EPOCH - 3600.0, 700), 3: (EPOCH, 698)}, wall, 0.1) == EPOCH
    assert start.adopted and start.decide(wall + 100.0) == EPOCH      # for good
    assert start.adopt({1: (EPOCH + 1.0, 710)}, wall + 1.0, 0.1) == EPOCH


def test_a_vehicle_not_up_when_the_mission_starts_is_lost_until_heard(monkeypatch):
    """The router starts the mission without a vehicle that never said HELLO (its start
    timeout): that one is lost, its neighbours told, so the run's end does not wait for
    it; when it comes up later, it rejoins."""
    from types import SimpleNamespace

    from comms.messages import LOST, decode
    from comms.router_fleet import FleetWatch
    sent = []
    link = SimpleNamespace(deliver=lambda dst, payload: sent.append((dst, decode(payload))))
    core = SimpleNamespace(hellos=[1, 2], ready={}, epochs={}, last_seq={})
    fleet = FleetWatch([1, 2, 3], {1: (2, 3), 2: (1,), 3: (1,)}, timeout_s=5.0,
                       start_timeout_s=0.0, dt_us=100_000, core=core, link=link)
    fleet.answer_hellos()
    assert fleet.mission.epoch is not None and set(fleet.lost) == {3}
    assert [(dst, m.sender) for dst, m in sent if m.kind == LOST] == [(1, 3)]
    fleet.heard[3] = __import__("time").monotonic() + 1.0   # it comes up
    fleet.watch_silence()
    assert fleet.lost == {} and [e["event"] for e in fleet.events] == ["lost", "rejoined"]
