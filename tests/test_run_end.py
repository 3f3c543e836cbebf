"""Runs until every target reaches the end of the path (docs/design.md section 5): the end
rule, its configuration, the router's END marks, the router-only STOP message and the
vehicle's shutdown command, each with hostile input. The multi-process runs are in
tests/test_multiprocess.py."""
from __future__ import annotations

import math
import socket
import time

import pytest
from pymavlink.dialects.v20 import common as mav

from comms.build import channel_from_scenario
from comms.lockstep_clock import END, RELEASE
from comms.mavlink_udp import UdpEndpoint
from comms.mavlink_vehicle import CMD_SHUTDOWN, VehicleCodec, parse_request
from comms.messages import READY, STATE, STOP, GammaMessage, InboxFilter, encode
from comms.router import RouterCore
from conftest import PAPER
from runtime.config import load_scenario
from runtime.errors import ConfigError
from runtime.run_end import check_runnable
from runtime.run_end import RunEnd
from sil.vehicle.build import flight_controller
from sil.vehicle.firmware.streams import StreamRates
from sil.vehicle.links import FcLink
from sil.vehicle.server import VehicleServer

EVENT = PAPER / "strategy2-event.toml"
NAIVE = PAPER / "strategy2-delay-naive.toml"   # 0.5 s minimum delay: lookahead 5 ticks
DT_US = 100_000


# ---- the rule (runtime/run_end.py) ----------------------------------------------------

def test_the_end_is_the_last_arrival_plus_the_lookahead_or_the_cap():
    end = RunEnd((1, 2, 3), planned_ticks=500, lookahead=5, until_path_end=True)
    assert end.last_tick() is None and end.limit() == 500 and end.runs(499)
    end.arrive(2, 100)
    end.arrive(2, 300)            # arrival is a fact: the first report stands
    end.arrive(9, 10)             # no such vehicle
    end.arrive(1, -1)             # no such tick
    end.arrive(1, 200)
    assert end.last_tick() is None
    end.arrive(3, 250)
    assert end.last_arrival() == 250 and end.last_tick() == 255 and end.limit() == 256
    assert end.runs(255) and not end.runs(256) and end.reason() == "path_end"
    s = end.summary(DT_US)
    assert s == {"reason": "path_end", "t_s": 25.6, "last_tick": 255, "not_arrived": [],
                 "arrivals_s": {"1": 20.1, "2": 10.1, "3": 25.1}}
    late = RunEnd((1, 2), planned_ticks=300, lookahead=5, until_path_end=True)
    late.arrive(1, 10)
    late.arrive(2, 297)           # K0 + L passes the cap: the cap's last tick
    assert late.last_tick() == 299 and late.reason() == "cap"
    never = RunEnd((1, 2), planned_ticks=300, lookahead=0, until_path_end=True)
    never.arrive(1, 10)
    assert never.summary(DT_US)["not_arrived"] == [2] and never.reason() == "cap"
    fixed = RunEnd((1, 2), planned_ticks=300, lookahead=5, until_path_end=False)
    fixed.arrive(1, 10)
    fixed.arrive(2, 20)
    assert fixed.last_tick() == 299 and fixed.limit() == 300 and fixed.reason() == "duration"
    with pytest.raises(ValueError):
        RunEnd((1,), planned_ticks=0, lookahead=0, until_path_end=True)


# ---- configuration ----------------------------------------------------------------------

def _scenario(tmp_path, run_table: str, base=EVENT):
    p = tmp_path / "s.toml"
    p.write_text(f'base = "{base}"\n[run]\n{run_table}\n')
    return p


def test_an_omitted_duration_runs_until_the_path_end_capped_at_twice_the_path(tmp_path):
    fleet = tmp_path / "fleet.toml"   # no [run] at all: every default
    model = PAPER.parent / "vehicles" / "sirene.toml"
    fleet.write_text("".join(f'[[vehicles]]\nid = {i}\nmodel = "{model}"\nlane_offset_m = {d}\n'
                             f'initial = {{ x_m = 0.0, y_m = {d} }}\n' for i, d in ((1, 0.0), (2, 10.0)))
                     + "[topology]\nedges = [[1, 2]]\n")
    scn = load_scenario(fleet).scenario
    assert scn.run.duration_s is None and scn.until_path_end
    length = scn.path_length_m()
    assert length == pytest.approx(3 * 150 + 2 * math.pi * 30)
    cap = scn.max_duration_s()
    assert cap == math.ceil(2 * length / 1.25 * 10) / 10 and cap * 10 == pytest.approx(round(cap * 10))
    assert scn.run_ticks() == round(cap * 10) == 10216   # 2 x 638.5 m at 1.25 m/s: 1021.59 s
    huge = load_scenario(fleet, ["path.speed_mps=0.0001", "path.legs=100"]).scenario
    assert huge.max_duration_s() == 1e6     # at most 1e6 s
    paper = load_scenario(EVENT).scenario   # the paper files keep their durations
    assert not paper.until_path_end and paper.run_ticks() == 5200


def test_duration_and_cap_together_are_refused_naming_both(tmp_path):
    with pytest.raises(ConfigError) as exc:
        load_scenario(_scenario(tmp_path, "duration_s = 30.0\nmax_duration_s = 60.0"))
    text = str(exc.value)
    assert "run.duration_s = 30.0" in text and "run.max_duration_s = 60.0" in text
    with pytest.raises(ConfigError) as exc:
        load_scenario(EVENT, ["run.duration_s=30", "run.max_duration_s=60"])
    assert "run.max_duration_s" in str(exc.value)
    for bad in ("-1.0", "0", "2e6", "nan", '"long"'):
        with pytest.raises(ConfigError) as exc:
            load_scenario(EVENT, ["run.duration_s=1", f"run.max_duration_s={bad}"][1:])
        assert "run.max_duration_s" in str(exc.value)


def test_a_length_given_later_replaces_the_inherited_one(tmp_path):
    # a child file's cap over its base's duration: a run until the path end
    child = load_scenario(_scenario(tmp_path, "max_duration_s = 90.0")).scenario
    assert child.until_path_end and child.run_ticks() == 900
    # --set run.max_duration_s on a paper file: the same
    over = load_scenario(EVENT, ["run.max_duration_s=700"]).scenario
    assert over.until_path_end and over.max_duration_s() == 700.0
    # cpf run --duration (an override of run.duration_s) over a file's cap: fixed
    fixed = load_scenario(_scenario(tmp_path, "max_duration_s = 90.0"), ["run.duration_s=12"]).scenario
    assert not fixed.until_path_end and fixed.run_ticks() == 120


def test_a_cap_shorter_than_one_control_period_is_refused(tmp_path):
    scn = load_scenario(EVENT, ["run.max_duration_s=0.05"]).scenario
    with pytest.raises(ConfigError) as exc:
        check_runnable(scn, "inprocess")
    assert "run.max_duration_s = 0.05" in str(exc.value)


# ---- the lockstep router's END (comms/router.py) --------------------------------------

def _router(scenario, planned=1000):
    scn = load_scenario(scenario).scenario
    ch = channel_from_scenario(scn)
    end = RunEnd((1, 2, 3), planned, ch.min_delay_us() // DT_US, True)
    core = RouterCore(ch, (1, 2, 3), DT_US, end=end)
    for v in (1, 2, 3):   # fences
        core.on_payload(v, encode(GammaMessage(v, 0, 0.0, 0.0, READY)))
    return core, end


@pytest.mark.parametrize("scenario, lookahead", [(EVENT, 0), (NAIVE, 5)])
def test_the_router_sends_end_after_the_last_arrival_plus_its_lookahead(scenario, lookahead):
    core, end = _router(scenario)
    assert core.lookahead == lookahead
    arrival = {1: 20, 2: 35, 3: 28}   # K0 = 35
    marks, seq = [], 0
    for k in range(0, 60):
        for v in (1, 2, 3):
            if k > 0 and k % 4 == v:   # a message now and then, stamped t_k
                seq += 1
                out = core.on_payload(v, encode(GammaMessage(v, seq, k * 0.1, 1.0 + k * 0.1)))
                marks += out.marks
            arrived = arrival[v] + 1 if k - 1 >= arrival[v] else 0
            got = core.on_ready(v, k, core.received[v], arrived)
            marks += got.marks
            assert all(m.tick <= 35 + lookahead + 1 for _, m in got.marks)
        if core.ended():
            break
    k_end = 35 + lookahead + 1
    assert core.ended() and k == k_end and end.last_tick() == k_end - 1
    kinds = {(m.kind, m.tick) for _, m in marks}
    assert {(END, k_end)} == {km for km in kinds if km[0] == END}
    assert max(t for kind, t in kinds if kind == RELEASE) == k_end - 1
    assert core.released_tick == k_end      # nothing due after t_(K+1)
    again = core.on_ready(2, k_end, core.received[2], arrival[2] + 1)   # END lost: asked again
    assert [(m.kind, m.tick) for _, m in again.marks] == [(END, k_end)]


def test_a_hostile_arrival_in_a_ready_is_not_believed():
    core, end = _router(EVENT)
    for v in (1, 2, 3):   # arrived after the tick it is reported in: impossible, ignored
        core.on_ready(v, 0, 0, 5)
    assert end.arrivals == {}


# ---- STOP (comms/messages.py): the router's alone -------------------------------------

def test_stop_is_accepted_only_from_the_router_and_only_for_its_addressee():
    f = InboxFilter(2, [1, 3])
    assert f.accept(GammaMessage(0, 1, 5.0, 0.0, STOP, dst=2))
    for forged in (GammaMessage(1, 1, 5.0, 0.0, STOP, dst=2),     # from a vehicle
                   GammaMessage(3, 9, 5.0, 0.0, STOP, dst=0),
                   GammaMessage(0, 1, 5.0, 0.0, STOP, dst=3)):    # someone else's
        assert not f.accept(forged)
    assert f.dropped == {"stop_not_from_router": 3}
    assert f.accept(GammaMessage(1, 1, 5.0, 3.0, STATE))           # nothing was latched
    core, _ = _router(EVENT)
    core.on_payload(1, encode(GammaMessage(0, 1, 5.0, 0.0, STOP, dst=2)))   # on tx/1
    core.on_payload(1, encode(GammaMessage(1, 2, 5.0, 0.0, STOP, dst=2)))
    assert core.rejected == {"sender_mismatch": 1, "unexpected_kind": 1}
    assert core.channel.ledger == []     # never routed


def test_a_realtime_ready_carries_the_arrival_and_a_forged_one_is_not_believed():
    core, end = _router(EVENT)
    core.on_payload(1, encode(GammaMessage(1, 50, 5.0, 0.0, READY, ack_seq=41)), now_us=5_000_000)
    core.on_payload(2, encode(GammaMessage(2, 50, 5.0, 0.0, READY, ack_seq=99)), now_us=5_000_000)
    assert end.arrivals == {1: 40}       # 2's arrival after its own tick: ignored


# ---- the vehicle's shutdown command (sil/vehicle/server.py) ----------------------------

def _msg(encode_fn, system=255, component=190):
    m = mav.MAVLink(None, system, component)
    return mav.MAVLink(None).parse_char(encode_fn(m).pack(m))


def _server():
    fc = flight_controller(load_scenario(EVENT), 1)
    codecs = {n: VehicleCodec(1, 1, "submarine") for n in ("companion", "gcs")}
    rates = {"companion": StreamRates({}), "gcs": StreamRates({})}
    return VehicleServer(fc, codecs, rates, wall=time.monotonic), fc


def _acks(server, link):
    rx = mav.MAVLink(None)
    out = []
    for packet in server.take(link):
        msg = rx.parse_char(packet)
        if msg is not None and msg.get_type() == "COMMAND_ACK":
            out.append((msg.command, msg.result))
    return out


def _shutdown(param1=2.0):
    return _msg(lambda m: m.command_long_encode(1, 1, CMD_SHUTDOWN, 0, param1, 0, 0, 0, 0, 0, 0))


@pytest.mark.parametrize("link, source", [("companion", (1, 191)), ("gcs", (255, 190))])
def test_shutdown_is_refused_armed_and_accepted_disarmed(link, source):
    server, fc = _server()
    fc.start_guided(0.0)
    server.handle(link, parse_request(_shutdown()), source, 10.0)
    assert _acks(server, link) == [(CMD_SHUTDOWN, mav.MAV_RESULT_DENIED)]
    assert server.shutdown_at is None and server.refused_commands == 1 and fc.state.armed
    for bad in (1.0, 0.0, 3.0, math.nan, math.inf):   # reboot, nothing, bootloader, garbage
        server.handle(link, parse_request(_shutdown(bad)), source, 10.0)
    fc.state.disarm(11.0)
    for bad in (1.0, math.nan):
        server.handle(link, parse_request(_shutdown(bad)), source, 11.0)
    assert _acks(server, link) == [(CMD_SHUTDOWN, mav.MAV_RESULT_DENIED)] * 7
    assert server.shutdown_at is None
    server.handle(link, parse_request(_shutdown()), source, 12.5)
    server.handle(link, parse_request(_shutdown()), source, 12.6)   # a re-sent one: acked again
    assert _acks(server, link) == [(CMD_SHUTDOWN, mav.MAV_RESULT_ACCEPTED)] * 2
    assert server.shutdown_at == 12.5


def test_a_shutdown_from_a_stranger_or_unsigned_is_dropped_before_the_vehicle_sees_it():
    from comms.mavlink_signing import Verifier
    sd = lambda m: m.command_long_encode(1, 1, CMD_SHUTDOWN, 0, 2.0, 0, 0, 0, 0, 0, 0)  # noqa: E731
    with UdpEndpoint("127.0.0.1", 0) as peer:
        plain = FcLink("companion", 1, UdpEndpoint("127.0.0.1", 0, "127.0.0.1", peer.port),
                       VehicleCodec(1, 1, "submarine"), fixed_peer=("127.0.0.1", peer.port))
        signed = FcLink("companion", 1, UdpEndpoint("127.0.0.1", 0, "127.0.0.1", peer.port),
                        VehicleCodec(1, 1, "submarine"), fixed_peer=("127.0.0.1", peer.port),
                        verifier=Verifier(bytes(range(32)), time.time))
        companion, other = mav.MAVLink(None, 1, 191), mav.MAVLink(None, 1, 42)
        peer.send_to(sd(other).pack(other), plain.endpoint.local_address)     # wrong component
        stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        stranger.sendto(sd(companion).pack(companion), plain.endpoint.local_address)
        stranger.close()
        peer.send_to(sd(companion).pack(companion), signed.endpoint.local_address)   # unsigned
        msgs, deadline = [], time.monotonic() + 5
        while sum(plain.drops.values()) + sum(signed.drops.values()) < 3 and time.monotonic() < deadline:
            for link in (plain, signed):
                msgs += link.receive(0.05)[1]
        plain.close()
        signed.close()
    assert msgs == []
    assert plain.drops == {"wrong_component": 1, "wrong_address": 1}
    assert len(signed.drops) == 1 and next(iter(signed.drops)).startswith("signing_")
