"""Links that fail across hosts (docs/deployment.md, "Across hosts: links that fail").

A fleet across Linux network namespaces on one bridge (tools/netns_fleet.py): the
router on a shore namespace, each boat's plant and autopilot on its own, real time. A
boat's link cut longer than the Zenoh lease must leave the router serving the other
boats, and the cut boat must come back when its link does. Also: a vehicle whose
router goes away reconnects to the next one with its subscription, and its puts do
not block meanwhile. Namespaces need root and iproute2; elsewhere those tests skip
saying why. Every namespace, bridge and process is removed in a ``finally``; every
wait is bounded.
"""
from __future__ import annotations

import json
import socket
import sys
import time
from pathlib import Path

import pytest
import tomli_w

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tools"))
from fleet import fleet_scenario  # noqa: E402
from netns_harness import NetnsFleet, namespaces_available  # noqa: E402

CONTINUOUS = ROOT / "configs" / "paper" / "strategy2-continuous.toml"
DURATION_S = 24.0     # the run, real time
CUT_AT_TICK = 60      # the cut starts once every vehicle has run 6 s ...
CUT_S = 6.0           # ... and lasts longer than the Zenoh lease (comms/zenoh_settings.py)
TIMEOUT_S = 1.5       # run.vehicle_timeout_s: shorter than the cut, so boat 2 is lost


@pytest.fixture
def netns():
    ok, why = namespaces_available()
    if not ok:
        pytest.skip(f"network namespaces unavailable here: {why}")


def wait_for(pred, timeout_s: float, every_s: float = 0.1) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(every_s)
    return pred()


def progress_tick(run_dir: Path) -> int:
    try:
        return json.loads((run_dir / "progress.json").read_text())["tick"]
    except (OSError, ValueError, KeyError):
        return -1


def test_the_harness_removes_what_it_made_also_when_the_body_fails(netns, tmp_path):
    fleet = NetnsFleet(1, tmp_path)
    with pytest.raises(RuntimeError, match="the body failed"):
        with fleet:
            assert fleet.leftovers()   # bridge, veths, two namespaces
            node = fleet.start("sleeper", "boat1", [sys.executable, "-c", "import time; time.sleep(60)"])
            fleet.cut("boat1")
            assert not fleet.link_up("boat1")
            raise RuntimeError("the body failed")
    assert not node.alive()
    assert fleet.leftovers() == []


def test_vehicle_link_resubscribes_after_its_router_restarts():
    """A client whose session dropped (its router killed) reconnects to the router that
    comes up on the same endpoint (``connect/retry``), with its ``rx`` subscription:
    deliveries reach it again and its sends reach the new router. Meanwhile its puts
    return at once (nothing to write to)."""
    from comms.zenoh_bus import RouterLink, VehicleLink
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        ep = f"tcp/127.0.0.1:{s.getsockname()[1]}"
    router = RouterLink("fleet", [ep], [1])
    vehicle = None
    try:
        vehicle = VehicleLink("fleet", 1, [ep], connect_timeout_s=5.0)
        assert router.wait_vehicles(5.0)
        router.deliver(1, b"before")
        assert wait_for(lambda: vehicle.receive(0.05) == [b"before"], 5.0)
        router.close()
        assert wait_for(lambda: not vehicle.is_connected(), 5.0)
        t0 = time.monotonic()
        for _ in range(50):
            vehicle.send(b"into the void")
        assert time.monotonic() - t0 < 1.0
        router = RouterLink("fleet", [ep], [1])
        t0 = time.monotonic()
        assert vehicle.wait_connected(5.0)
        assert router.wait_vehicles(5.0), "the vehicle's rx subscription did not come back"
        print(f"reconnected in {time.monotonic() - t0:.2f} s")
        router.deliver(1, b"after")
        assert wait_for(lambda: b"after" in vehicle.receive(0.05), 5.0)
        vehicle.send(b"hello again")
        assert wait_for(lambda: (1, b"hello again") in router.receive(0.05), 5.0)
    finally:
        if vehicle is not None:
            vehicle.close()
        router.close()


def test_a_boat_whose_link_is_cut_is_lost_and_rejoins_while_the_router_serves_the_other(
        netns, tmp_path):
    """Router + 2 boats, each in its own namespace, real time, Strategy II with continuous
    communication (a message every tick each way). Boat 2's link is cut for CUT_S (longer
    than the Zenoh lease: both ends close its session). Every node exits 0; the router
    declares boat 2 lost and rejoined, never boat 1, and hears boat 1 every tick of the
    cut; boat 2 gets messages again after it rejoins; the run lasts its full duration."""
    scenario = tmp_path / "two-boats.toml"
    data = fleet_scenario(2, "chain", base=CONTINUOUS, name="netns-cut")
    with scenario.open("wb") as f:
        tomli_w.dump(data, f)
    run_dir = tmp_path / "run"
    sets = [f"run.duration_s={DURATION_S}", f"run.vehicle_timeout_s={TIMEOUT_S}"]
    t_start = time.monotonic()
    with NetnsFleet(2, tmp_path) as fleet:
        fleet.start_fleet(scenario, run_dir, sets=sets)
        assert wait_for(lambda: progress_tick(run_dir) >= CUT_AT_TICK, 45.0), \
            {n: node.errors()[-2000:] for n, node in fleet.nodes.items()}
        fleet.cut("boat2")
        time.sleep(CUT_S)
        fleet.restore("boat2")
        codes = fleet.wait(timeout_s=DURATION_S + 30.0)
        outputs = {n: node.output() + node.errors() for n, node in fleet.nodes.items()}
        router_ran_s = fleet.nodes["router"].ran_s()
    print(f"whole test: {time.monotonic() - t_start:.1f} s")
    assert codes == {n: 0 for n in codes}, outputs

    router = json.loads((run_dir / "raw" / "router.json").read_text())
    events = [(e["vehicle"], e["event"]) for e in router["lost_vehicles"]]
    assert events == [(2, "lost"), (2, "rejoined")], (router["lost_vehicles"], outputs["router"])
    assert router["ended"] == "completed"
    # every copy went out through the senders (comms/router_senders.py), none lost there
    assert router["sender_errors"] == {} and router["sender_unsent"] == {}, router
    assert router["end"]["reason"] == "duration" and router["end"]["t_s"] == DURATION_S
    assert router_ran_s is not None and router_ran_s >= DURATION_S, router_ran_s
    t_lost, t_rejoined = (e["t_s"] for e in router["lost_vehicles"])
    assert CUT_S - TIMEOUT_S - 1.0 <= t_rejoined - t_lost <= CUT_S + 2.0, (t_lost, t_rejoined)

    ledger = [json.loads(line) for line in (run_dir / "router.jsonl").read_text().splitlines()]
    from_1 = sorted(r["t_deliver"] for r in ledger if r["src"] == 1 and r["fate"] == "delivered")
    gaps = [b - a for a, b in zip(from_1, from_1[1:])]
    assert max(gaps) < 1.0, f"the router did not hear boat 1 for {max(gaps):.2f} s"
    during = [t for t in from_1 if t_lost <= t <= t_rejoined]
    assert len(during) >= 8 * (t_rejoined - t_lost), (len(during), t_lost, t_rejoined)
    assert "neighbour 2 lost" in outputs["autopilot-1"]   # the router's LOST reached boat 1

    # boat 2 hears the fleet again after it rejoined: it got more than was ever delivered
    # to it before that
    autopilot_2 = json.loads((run_dir / "raw" / "autopilot-2.json").read_text())
    before = sum(1 for r in ledger if r["dst"] == 2 and r["t_deliver"] < t_rejoined)
    assert autopilot_2["bus"]["received"] > before, (autopilot_2["bus"], before)
    assert autopilot_2["ended"] == "completed"
