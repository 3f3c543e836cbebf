"""A dead or hostile link makes a vehicle stop, never run away.

- Field-like deployment in real time: the autopilot of vehicle 2 is killed; its
  vehicle goes to HOLD (the submarine's POSHOLD) within the setpoint timeout plus one
  control period, says so (STATUSTEXT in its flight controller's tlog), stops and
  comes back to where it was.
- Lockstep: forged, stale, future, absurd, flooded and badly signed frames sprayed at
  every vehicle change nothing (the time series equals in-process byte for byte) and
  every one is counted.
"""
from __future__ import annotations

import json
import socket
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import common as mav

from conftest import PAPER, ROOT
from cpf.cli import main
from runtime.ports import free_port_base
from runtime.node_io import read_rows

SCENARIO = PAPER / "strategy2-event.toml"
TLOG_EVENTS = r"""
import json, os, sys
os.environ["MAVLINK20"] = "1"; os.environ["MAVLINK_DIALECT"] = "common"
from pymavlink import mavutil
log = mavutil.mavlink_connection(sys.argv[1], dialect="common", robust_parsing=True)
out = {"last_setpoint_s": None, "failsafe": [], "hold_heartbeats": 0}
while True:
    m = log.recv_match()
    if m is None:
        break
    t = m._timestamp - float(sys.argv[2])
    kind = m.get_type()
    if kind == "SET_POSITION_TARGET_LOCAL_NED" and m.get_srcComponent() == 191:
        out["last_setpoint_s"] = t
    elif kind == "STATUSTEXT" and "Failsafe" in m.text:
        out["failsafe"].append([t, m.text, m.severity])
    elif kind == "HEARTBEAT" and m.get_srcComponent() == 1 and m.custom_mode == 16:
        out["hold_heartbeats"] += 1      # ArduSub numbering (submarine): POSHOLD = our HOLD
print(json.dumps(out))
"""


def test_killed_autopilot_leaves_its_vehicle_in_hold(tmp_path):
    base = free_port_base([1, 2, 3])
    common = ["--scenario", str(SCENARIO), "--mode", "realtime", "--run-dir", str(tmp_path),
              "--set", f"endpoints.base_port={base}", "--set", "run.duration_s=20.0"]
    roles = [["router"]] + [[r, "--vehicle", str(i)] for r in ("plant", "autopilot") for i in (1, 2, 3)]
    procs = {" ".join(r): subprocess.Popen([sys.executable, "-m", "cpf.cli", *r, *common],
                                           cwd=ROOT, stdout=subprocess.DEVNULL,
                                           stderr=subprocess.PIPE, text=True) for r in roles}
    try:
        deadline = time.monotonic() + 60
        rows = tmp_path / "raw" / "plant-2.f64"   # ground truth, 7 floats a tick, flushed every 2 s
        while not rows.exists() or rows.stat().st_size < 20 * 7 * 8:   # 2 s of the mission
            assert time.monotonic() < deadline, "vehicle 2 never started"
            time.sleep(0.1)
        time.sleep(1.0)
        procs["autopilot --vehicle 2"].kill()
        procs["plant --vehicle 2"].communicate(timeout=60)
        assert procs["plant --vehicle 2"].returncode == 0
    finally:
        for p in procs.values():
            p.kill()
            p.communicate(timeout=30)
    epoch = 1_767_225_600
    out = json.loads(subprocess.run(
        [sys.executable, "-c", TLOG_EVENTS, str(tmp_path / "mavlink" / "fc-2.tlog"), str(epoch)],
        capture_output=True, text=True, timeout=60, check=True).stdout)
    assert len(out["failsafe"]) == 1, out
    t_fs, text, severity = out["failsafe"][0]
    assert "no setpoint" in text and severity == mav.MAV_SEVERITY_CRITICAL
    # HOLD within the setpoint timeout (1 s) plus one control period (0.1 s) of the last setpoint
    assert 1.0 < t_fs - out["last_setpoint_s"] <= 1.0 + 0.1 + 1e-6
    assert out["hold_heartbeats"] >= 3
    truth, _ = read_rows(tmp_path, "plant-2")                  # tick, x, y, psi, u, v, r
    # HOLD on the submarine is ArduSub's POSHOLD, which holds position: the hull stops
    # past where the failsafe struck (thrust-limited, from 1.25 m/s: ~3 m) and comes back
    # against the current; drifting, it would only get further
    held = truth[truth[:, 0] * 0.1 >= t_fs]
    dist = np.hypot(held[:, 1] - held[0, 1], held[:, 2] - held[0, 2])
    print(f"failsafe at {t_fs:.1f} s: {dist.max():.2f} m at most, {dist[-1]:.2f} m "
          f"{len(held) * 0.1:.1f} s later")
    assert len(held) * 0.1 > 12.0 and dist.max() < 4.0 and dist[-1] < dist.max() - 1.0
    stats = json.loads((tmp_path / "raw" / "plant-2.json").read_text())
    assert [e["cause"] for e in stats["events"] if e["kind"] == "failsafe"] == ["setpoint_timeout"]


def _hostile_frames(vid: int) -> list[bytes]:
    """What an attacker on the network sends vehicle ``vid``: a spoofed companion (right
    ids, wrong address), stamps at 0xFFFFFFFF ms and sim time + 10 s, 1e30 values, a
    ground-station setpoint, commands to disarm or switch to HOLD, junk."""
    spoof = mav.MAVLink(None, vid, 191)
    gcs = mav.MAVLink(None, 255, 190)
    frames = []
    for t_ms in (0xFFFFFFFF, 10_000, 1_000):
        for vx, rate in ((-1.0, 0.5), (1e30, 0.0), (0.0, 1e30), (float("nan"), 0.0)):
            frames.append(spoof.set_position_target_local_ned_encode(
                t_ms, vid, 1, 8, 1511, 0, 0, 0, vx, 0, 0, 0, 0, 0, 0, rate).pack(spoof))
    frames.append(gcs.set_position_target_local_ned_encode(
        0, vid, 1, 8, 1511, 0, 0, 0, -1.0, 0, 0, 0, 0, 0, 0, 0.0).pack(gcs))
    frames.append(spoof.command_long_encode(vid, 1, 400, 0, 0, 0, 0, 0, 0, 0, 0).pack(spoof))
    frames.append(spoof.command_long_encode(vid, 1, 176, 0, 1, 16, 0, 0, 0, 0, 0).pack(spoof))
    frames.append(bytes(range(40)))
    return frames


def _under_fire(tmp_path, base: int, attack, args, *lock_args) -> dict:
    """A lockstep run while ``attack(stop_event)`` runs on a thread: it must equal the
    in-process run byte for byte; returns the lockstep run's metrics."""
    stop = threading.Event()
    thread = threading.Thread(target=attack, args=(stop,), daemon=True)
    thread.start()
    try:
        assert main(["run", str(SCENARIO), "--mode", "lockstep", "--out", str(tmp_path / "lock"),
                     "--port-base", str(base), *lock_args, *args]) == 0
    finally:
        stop.set()
        thread.join(timeout=10)
    assert main(["run", str(SCENARIO), "--mode", "inprocess", "--out", str(tmp_path / "inproc"),
                 *args]) == 0
    assert (tmp_path / "lock" / "timeseries.csv").read_bytes() == \
        (tmp_path / "inproc" / "timeseries.csv").read_bytes()
    return json.loads((tmp_path / "lock" / "metrics.json").read_text())


def _spray(base: int, frames_of, stop, period_s: float = 0.005) -> None:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    while not stop.is_set():
        for vid in (1, 2, 3):
            for f in frames_of(vid):
                sock.sendto(f, ("127.0.0.1", base + 10 * vid))
        time.sleep(period_s)
    sock.close()


QUEUE_LIMIT = 64 * 1024   # [bytes] a quarter of a default receive buffer (~256 short datagrams)


def _udp_queues() -> dict[int, int]:
    """Bytes waiting in each local IPv4 UDP socket's receive queue, by port."""
    out = {}
    for line in Path("/proc/net/udp").read_text().splitlines()[1:]:
        fields = line.split()
        out[int(fields[1].rsplit(":", 1)[1], 16)] = int(fields[4].split(":")[1], 16)
    return out


def _tick(run: Path) -> int:
    try:
        return json.loads((run / "progress.json").read_text())["tick"]
    except (OSError, ValueError, KeyError):
        return 0


def _flood(base: int, run: Path, gcs: socket.socket, stop, sent, until_tick: int) -> None:
    """Hostile frames at both sockets of every plant from a stranger's address, each one
    counted in ``sent``: from when the sockets exist until the router passes
    ``until_tick``, so every frame is read or dropped before the plants stop reading. On
    the companion link only while its queue is short (a full one would drop the
    companion's own frames too, and nobody could tell them from the flood's); on the
    GCS link, whose ground station is silent meanwhile, in bursts longer than its queue,
    so the kernel drops some. First, from the GCS, a parameter set each plant refuses."""
    while not all((run / "ready" / f"plant-{i}").exists() for i in (1, 2, 3)):
        if stop.wait(0.01):
            return
    ports: dict[int, tuple] = {}
    while len(ports) < 3:                 # the plants' GCS sockets, from their telemetry
        try:
            data, address = gcs.recvfrom(300)
        except TimeoutError:
            if stop.is_set():
                return
            continue
        if data[:1] == b"\xfd":
            ports[data[5]] = address
    gcs_mav = mav.MAVLink(None, 255, 190)
    for vid, address in ports.items():
        gcs.sendto(gcs_mav.param_set_encode(vid, 1, b"SP_U_MAX", 1e9, 9).pack(gcs_mav), address)
    frames = {vid: _hostile_frames(vid) for vid in (1, 2, 3)}
    stranger, rounds = socket.socket(socket.AF_INET, socket.SOCK_DGRAM), 0
    while not stop.is_set() and _tick(run) < until_tick:
        queues = _udp_queues()
        for vid in (1, 2, 3):
            if queues.get(base + 10 * vid, QUEUE_LIMIT) < QUEUE_LIMIT:
                for f in frames[vid]:
                    stranger.sendto(f, ("127.0.0.1", base + 10 * vid))
                sent["companion", vid] += len(frames[vid])
            if rounds % 20 == 0:
                for f in frames[vid] * 24:
                    stranger.sendto(f, ports[vid])
                sent["gcs", vid] += 24 * len(frames[vid])
        rounds += 1
        time.sleep(0.005)
    stranger.close()
    sent["ended_before_the_run"] = not stop.is_set()


def test_hostile_frames_change_nothing_and_are_counted(tmp_path):
    """Every hostile frame sent is counted: dropped as from a wrong address, or by the
    kernel with the socket's receive queue full (``kernel_drops``); in lockstep, a
    refused parameter set is counted too."""
    base = free_port_base([1, 2, 3])
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    gcs.settimeout(0.2)
    sent: Counter = Counter()
    try:
        m = _under_fire(tmp_path, base,
                        lambda stop: _flood(base, tmp_path / "lock", gcs, stop, sent, 100),
                        # long enough that the router's progress (written every 0.5 s of
                        # wall time) shows tick 100 before the lockstep run ends
                        ["--duration", "120", "--seed", "2", "--quiet", "--no-plots"],
                        "--set", f"endpoints.gcs=udp:127.0.0.1:{gcs.getsockname()[1]}")
    finally:
        gcs.close()
    assert sent.pop("ended_before_the_run") == 1, sent
    kernel = 0
    for vid in (1, 2, 3):
        drops = m["mavlink_drops"][str(vid)]
        for link in ("companion", "gcs"):
            assert sum(drops[link].values()) == sent[link, vid], (vid, link, drops[link])
        assert drops["companion"]["wrong_address"] > 0
        kernel += drops["gcs"].get("kernel_drops", 0)
        assert m["refusals"][str(vid)] == {"params": {"set_out_of_range": 1}}
    print(f"flood: sent {dict(sent)}; counted {m['mavlink_drops']}")
    assert kernel > 0 and m["refused_params"] == 3 and m["failsafe_events"] == []


def _unsigned_and_forged(vid: int, rng) -> list[bytes]:
    spoof = mav.MAVLink(None, vid, 191)
    unsigned = spoof.set_position_target_local_ned_encode(
        0, vid, 1, 8, 1511, 0, 0, 0, -1.0, 0, 0, 0, 0, 0, 0, 0.0).pack(spoof)
    forged = bytearray(unsigned)
    forged[2] |= 0x01                                    # "signed", link 0
    forged += bytes([0]) + (2**47).to_bytes(6, "little") + rng.bytes(6)
    return [unsigned, bytes(forged)]


def test_signed_links_drop_unsigned_and_forged_frames(tmp_path):
    """mavlink.signing with throwaway keys: the run equals in-process; unsigned frames and
    frames with a random signature and a far-future timestamp are dropped, counted, and
    lock nobody out (the run completes)."""
    base = free_port_base([1, 2, 3])
    rng = np.random.default_rng(7)
    m = _under_fire(tmp_path, base,
                    lambda stop: _spray(base, lambda vid: _unsigned_and_forged(vid, rng), stop),
                    ["--duration", "20", "--seed", "3", "--quiet", "--no-plots"],
                    "--set", "mavlink.signing.enabled=true", "--set", "mavlink.signing.generate=true")
    for drops in m["mavlink_drops"].values():
        assert drops["companion"]["signing_unsigned"] > 0
        assert drops["companion"]["signing_bad_signature"] > 0
    assert not (tmp_path / "lock" / "keys").exists()     # throwaway keys go with the run


def _signed_setpoints(tlog: Path) -> list[bytes]:
    """Signed SET_POSITION_TARGET_LOCAL_NED frames of the companion in a (growing) tlog."""
    data, pos, out = tlog.read_bytes() if tlog.exists() else b"", 0, []
    while pos + 8 + 12 <= len(data) and data[pos + 8] == 0xFD:
        start = pos + 8
        n = 12 + data[start + 1] + (13 if data[start + 2] & 1 else 0)
        frame = data[start:start + n]
        if len(frame) < n:
            break
        msg_id = frame[7] | frame[8] << 8 | frame[9] << 16
        if msg_id == 84 and frame[6] == 191 and frame[2] & 1:
            out.append(frame)
        pos = start + n
    return out


def test_replayed_signed_setpoints_change_nothing(tmp_path):
    """Genuine signed setpoints, captured from the vehicle's own tlog while the run goes
    on and sent again: dropped as replays, counted, and the run equals in-process."""
    base = free_port_base([1, 2, 3])
    tlog = tmp_path / "lock" / "mavlink" / "fc-2.tlog"
    replayed = [0]

    def replay(stop):
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        while not stop.is_set():
            for frame in _signed_setpoints(tlog)[-20:]:
                sock.sendto(frame, ("127.0.0.1", base + 20))
                replayed[0] += 1
            time.sleep(0.01)
        sock.close()

    m = _under_fire(tmp_path, base, replay, ["--duration", "30", "--seed", "1", "--quiet",
                                             "--no-plots"],
                    "--set", "mavlink.signing.enabled=true", "--set", "mavlink.signing.generate=true")
    drops = m["mavlink_drops"]["2"]["companion"]
    assert replayed[0] > 100 and drops["signing_replay"] > 100
