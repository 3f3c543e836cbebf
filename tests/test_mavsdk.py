"""MAVSDK, the SDK most companion-computer code is built on, as a second real client.

One real-time run of the three-vehicle paper scenario per face (our submarine, our
surface boat, the stock ArduPilot Rover face), watched by MAVSDK 4 (the test extra;
its wheel carries the library) in its own identity as a ground station (system 245,
not MAVProxy's 255) on ``endpoints.gcs``: it discovers the fleet and each vehicle's
type, reads the flight mode, health, parameters (float and integer, read and set),
downloads the mission with its mission API, holds, and is refused what the vehicle
does not have (RTL). Every wait is bounded; each run lasts 35 s of the wall clock.
"""
from __future__ import annotations

import json
import socket
import subprocess
import sys
import time

import pytest

from conftest import PAPER, ROOT
from runtime.ports import free_port_base

mavsdk = pytest.importorskip("mavsdk", reason="MAVSDK is in the test extra: pip install -e '.[test]'")
if not hasattr(mavsdk, "Mavsdk"):
    pytest.skip("needs the native MAVSDK binding (mavsdk>=4), not the gRPC one",
                allow_module_level=True)

from mavsdk import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.plugins.action import Action, ActionError, ActionResult  # noqa: E402
from mavsdk.plugins.mavlink_direct import MavlinkDirect, MavlinkMessage  # noqa: E402
from mavsdk.plugins.mission import Mission  # noqa: E402
from mavsdk.plugins.param import Param  # noqa: E402
from mavsdk.plugins.telemetry import FlightMode, Telemetry  # noqa: E402

STOCK = ["--set", "ardupilot.face_arm_after_s=2", "--set", "ardupilot.face_guided_after_s=4"] + [
    a for i in range(3) for a in ("--set", f"vehicles.{i}.profile=ardupilot")]
# face: (vehicle type, extra settings, MAVSDK's Vehicle name, its system id parameter).
# MAVSDK 4.1's Vehicle enum has no boat: a surface boat is GENERIC there (its mode
# tables still treat MAV_TYPE_SURFACE_BOAT as a Rover)
FACES = {
    "submarine": ("submarine", [], "SUBMARINE", "SYSID_THISMAV"),
    "boat": ("surface_boat", [], "GENERIC", "SYSID_THISMAV"),
    "ardupilot": ("surface_boat", STOCK, "GENERIC", "MAV_SYSID"),
}
ORIGIN_LAT = 38.6936


def _until(what: str, ready, timeout_s: float):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = ready()
        if value:
            return value
        time.sleep(0.2)
    raise AssertionError(f"MAVSDK: no {what} in {timeout_s} s")


class Run:
    """A real-time run and a MAVSDK ground station (its default identity) on its GCS link."""

    def __init__(self, face: str, out):
        self.face = face
        self.vehicle_type, extra, self.type_name, self.sysid_param = FACES[face]
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        assert (config.system_id, config.component_id) == (245, 190)   # not MAVProxy's 255
        self.sdk = Mavsdk(config)
        self.sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        self.out = out
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "cpf.cli", "run", str(PAPER / "strategy2-event.toml"),
             "--mode", "realtime", "--duration", "35", "--out", str(out), "--quiet",
             "--no-plots", "--port-base", str(free_port_base([1, 2, 3])),
             "--set", f"endpoints.gcs=udp:127.0.0.1:{port}",
             "--set", f"mavlink.vehicle_type={self.vehicle_type}", *extra],
            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.systems = {}
        self.plugins = {}

    def discover(self):
        _until("three vehicles", lambda: self.sdk.system_count() >= 3, 60)
        self.systems = {s.get_system_id(): s for s in self.sdk.get_systems()}
        return self.systems

    def plugin(self, cls, vid: int):
        key = (cls, vid)
        if key not in self.plugins:
            self.plugins[key] = cls(self.systems[vid])
        return self.plugins[key]

    def close(self):
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.communicate(timeout=30)
        self.plugins.clear()
        self.sdk.destroy()


@pytest.fixture(scope="module", params=list(FACES))
def mavsdk_run(request, tmp_path_factory):
    r = Run(request.param, tmp_path_factory.mktemp(f"mavsdk-{request.param}") / "run")
    try:
        r.discover()
        for vid in (1, 2, 3):   # each in GUIDED (OFFBOARD to MAVSDK) and armed: the mission is on
            tel = r.plugin(Telemetry, vid)
            _until(f"vehicle {vid} armed in GUIDED",
                   lambda t=tel: t.armed() and t.flight_mode() == FlightMode.OFFBOARD, 45)
        yield r
    finally:
        r.close()


def test_mavsdk_discovers_the_fleet_in_its_modes(mavsdk_run):
    run = mavsdk_run
    assert sorted(run.systems) == [1, 2, 3]
    for vid, system in run.systems.items():
        assert system.autopilot_type().name == "ARDUPILOT"
        assert system.vehicle_type().name == run.type_name
        assert run.plugin(Telemetry, vid).flight_mode() == FlightMode.OFFBOARD   # GUIDED


def test_mavsdk_health_is_all_ok(mavsdk_run):
    run = mavsdk_run
    for vid in (1, 2, 3):
        tel = run.plugin(Telemetry, vid)
        health = _until(f"vehicle {vid} healthy", lambda t=tel: t.health_all_ok() and t.health(), 15)
        assert health.is_global_position_ok and health.is_home_position_ok and health.is_armable
        gps = tel.gps_info()
        assert gps.fix_type.name == "FIX_3D" and gps.num_satellites > 0
    tel = run.plugin(Telemetry, 1)     # the streams MAVSDK asks for by SET_MESSAGE_INTERVAL
    tel.set_rate_altitude(1.0)
    tel.set_rate_odometry(2.0)
    tel.set_rate_landed_state(1.0)
    assert _until("ALTITUDE", lambda: tel.altitude().altitude_relative_m == 0.0, 5)
    assert _until("ODOMETRY", lambda: tel.odometry().time_usec > 0, 5)
    assert _until("EXTENDED_SYS_STATE", lambda: tel.landed_state().name == "ON_GROUND", 5)
    assert not tel.in_air()


def test_mavsdk_reads_and_sets_float_and_integer_parameters(mavsdk_run):
    run = mavsdk_run
    for vid in (1, 2, 3):
        param = run.plugin(Param, vid)
        assert param.get_param_int(run.sysid_param) == vid     # not the bits of float(vid)
        assert param.get_param_float("INL_K_U") == 1500.0
    param = run.plugin(Param, 2)
    param.set_param_float("INL_K_U", 1600.0)
    assert param.get_param_float("INL_K_U") == 1600.0
    param.set_param_int("FS_ACTION", 1)
    assert param.get_param_int("FS_ACTION") == 1
    param.set_param_int("FS_ACTION", 0)
    assert param.get_param_int("FS_ACTION") == 0


def test_mavsdk_downloads_the_mission_with_its_mission_api(mavsdk_run):
    run = mavsdk_run
    items = run.plugin(Mission, 3).download_mission().mission_items
    if run.face == "ardupilot":                             # a stock boat's companion uploads
        assert len(items) == 1 and items[0].relative_altitude_m == 0.0   # none: home alone
        return
    assert len(items) > 10                                  # home, then the lane every 10 m
    assert all(item.relative_altitude_m == 0.0 for item in items)
    assert max(abs(item.latitude_deg - ORIGIN_LAT) for item in items) < 0.01


def _set_mode(run, vid: int, *params) -> int:
    """DO_SET_MODE through MAVSDK's raw MAVLink; the COMMAND_ACK's result."""
    p = dict(zip(("param1", "param2", "param3"), params))
    fields = {"target_system": vid, "target_component": 1, "command": 176, "confirmation": 0,
              **{f"param{i}": 0.0 for i in range(1, 8)}, **p}
    ack = run.plugin(MavlinkDirect, vid).send_command(MavlinkMessage(
        "COMMAND_LONG", 245, 190, vid, 1, json.dumps(fields)))
    return json.loads(ack.fields_json)["result"]


def test_mavsdk_hold_is_done_or_refused_never_acknowledged_undone(mavsdk_run):
    run = mavsdk_run
    action, tel = run.plugin(Action, 1), run.plugin(Telemetry, 1)
    if run.vehicle_type == "submarine":
        # MAVSDK 4.1 has no ArduSub mode table: hold() fails in MAVSDK, sending nothing
        with pytest.raises(ActionError) as exc:
            action.hold()
        assert exc.value.result == ActionResult.UNKNOWN
        assert tel.flight_mode() == FlightMode.OFFBOARD
        assert _set_mode(run, 1, 1.0, 16.0) == 0               # POSHOLD, by its number: ACCEPTED
        _until("POSHOLD", lambda: tel.flight_mode() == FlightMode.POSCTL, 5)
        assert _set_mode(run, 1, 129.0, 4.0, 5.0) == 2          # PX4's AUTO_RTL: DENIED
        assert _set_mode(run, 1, 129.0, 4.0, 0.0) == 0          # ArduSub GUIDED again
        _until("GUIDED", lambda: tel.flight_mode() == FlightMode.OFFBOARD, 5)
    else:
        action.hold()                                           # Rover's HOLD, by its number
        _until("HOLD", lambda: tel.flight_mode() == FlightMode.HOLD, 5)
        assert _set_mode(run, 1, 1.0, 15.0) == 0                # GUIDED again
        _until("GUIDED", lambda: tel.flight_mode() == FlightMode.OFFBOARD, 5)
        with pytest.raises(ActionError) as exc:                 # Rover RTL (11): not here
            action.return_to_launch()
        assert exc.value.result == ActionResult.COMMAND_DENIED
        time.sleep(1.0)
        assert tel.flight_mode() == FlightMode.OFFBOARD


def test_mavsdk_disarms_and_arms(mavsdk_run):
    run = mavsdk_run
    action, tel = run.plugin(Action, 3), run.plugin(Telemetry, 3)
    action.disarm()
    _until("disarmed", lambda: not tel.armed(), 5)
    action.arm()
    _until("armed", tel.armed, 5)


def test_the_run_ends_cleanly_with_every_change_recorded(mavsdk_run):
    run = mavsdk_run
    _, err = run.proc.communicate(timeout=90)
    assert run.proc.returncode == 0, err
    metrics = json.loads((run.out / "metrics.json").read_text())
    changes = [(c["vehicle"], c["name"], c["new"]) for c in metrics["param_changes"]]
    assert changes == [(2, "INL_K_U", 1600.0), (2, "FS_ACTION", 1.0), (2, "FS_ACTION", 0.0)]
    refused = metrics["refusals"].get("1", {}).get("commands", {})
    assert refused.get("set_mode_denied") == 1                  # the RTL, or PX4's AUTO_RTL
