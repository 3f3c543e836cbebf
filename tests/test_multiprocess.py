"""Multi-process SIL: lockstep equals in-process; tlogs; supervision; standalone nodes.

Every run here is short, every wait bounded; ports come from --port-base auto (or a
free base) so parallel test runs do not collide.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import pytest

from conftest import PAPER, ROOT
from cpf.cli import main
from runtime.ports import free_port_base

SCENARIO = PAPER / "strategy2-event.toml"
NOT_REPRODUCIBLE = {"wall_time_s", "realtime_factor", "start_up_s", "mode", "processes",
                    "deadline_misses", "loop_jitter_p99_ms", "router_rejected", "cpu_s",
                    "loop_cpu_us_per_tick",
                    "autopilot_time_split_s", "inbox_drops", "clock_rejected",
                    "mavlink_drops"}   # transport counters: in-process has no MAVLink


def _run(out: Path, mode: str, *extra: str) -> dict:
    code = main(["run", str(SCENARIO), "--mode", mode, "--out", str(out), "--quiet",
                 "--port-base", "auto", "--no-plots", *extra])
    assert code == 0
    return json.loads((out / "metrics.json").read_text())


def test_lockstep_reproduces_inprocess_exactly(tmp_path):
    extra = ("--duration", "40", "--seed", "3")
    lock = _run(tmp_path / "lock", "lockstep", *extra)
    inproc = _run(tmp_path / "inproc", "inprocess", *extra)
    assert lock["broadcasts_total"] > 0          # messages did cross the router
    assert {k: v for k, v in lock.items() if k not in NOT_REPRODUCIBLE} == \
        {k: v for k, v in inproc.items() if k not in NOT_REPRODUCIBLE}
    for name in ("timeseries.csv", "router.jsonl"):
        assert (tmp_path / "lock" / name).read_bytes() == (tmp_path / "inproc" / name).read_bytes()
    assert lock["processes"] == 7 and lock["messages_submitted"] == inproc["messages_submitted"]
    logs = {p.name for p in (tmp_path / "lock" / "logs").iterdir()}
    assert logs == {"router.log"} | {f"{r}-{i}.log" for r in ("plant", "autopilot") for i in (1, 2, 3)}


@pytest.mark.parametrize("name", ["strategy2-delay-taumax", "strategy2-loss"])
def test_lockstep_with_impairments_reproduces_inprocess(tmp_path, name):
    """Random delays (router lookahead of several ticks), unicast replies, bursty loss."""
    def run(mode):
        out = tmp_path / mode
        assert main(["run", str(PAPER / f"{name}.toml"), "--mode", mode, "--out", str(out),
                     "--quiet", "--port-base", "auto", "--no-plots", "--duration", "40"]) == 0
        return out
    lock, inproc = run("lockstep"), run("inprocess")
    for f in ("timeseries.csv", "router.jsonl", "estimates.csv"):
        assert (lock / f).read_bytes() == (inproc / f).read_bytes(), f
    m = json.loads((lock / "metrics.json").read_text())
    assert m["messages_submitted"] > 10


@pytest.mark.parametrize("name", ["acoustic-tdma", "acoustic-aloha"])
def test_lockstep_with_the_acoustic_medium_reproduces_inprocess(tmp_path, name):
    """The acoustic medium (TDMA slots, ALOHA collisions, replaced frames, seeded frame
    errors, ranges from the plants' truth): the same files and the same acoustic block."""
    def run(mode):
        out = tmp_path / mode
        assert main(["run", str(ROOT / "configs" / "examples" / f"{name}.toml"), "--mode", mode,
                     "--out", str(out), "--quiet", "--port-base", "auto", "--no-plots",
                     "--duration", "60"]) == 0
        return out
    lock, inproc = run("lockstep"), run("inprocess")
    for f in ("timeseries.csv", "router.jsonl", "estimates.csv"):
        assert (lock / f).read_bytes() == (inproc / f).read_bytes(), f
    m_lock, m_in = (json.loads((d / "metrics.json").read_text()) for d in (lock, inproc))
    assert m_lock["acoustic"] == m_in["acoustic"]
    assert m_lock["acoustic"]["frames_delivered"] > 0 and m_lock["messages_submitted"] > 5


def test_the_acoustic_medium_keeps_its_slots_in_real_time(tmp_path):
    """TDMA on the fast modem (1 s slots, 3 s cycle) in real time: frames go, each leaves
    in its sender's slot on the mission clock (its reception ends one airtime and a
    propagation of tens of metres after a slot start of the sender), every record ends
    with a fate, and the acoustic block adds up."""
    out = tmp_path / "rt"
    assert main(["run", str(ROOT / "configs" / "examples" / "acoustic-tdma.toml"), "--mode",
                 "realtime", "--duration", "12", "--out", str(out), "--quiet", "--no-plots",
                 "--port-base", "auto", "--set", "channel.acoustic.modem=s2c_r_18_34",
                 "--set", "channel.acoustic.slot_s=1", "--set", "channel.acoustic.guard_s=0.5"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    ac = m["acoustic"]
    assert ac["mac"] == "tdma" and ac["frames_sent"] > 0 and ac["frames_delivered"] > 0
    assert 0 < ac["channel_utilization"] <= ac["frame_airtime_s"] / 1.0 + 1e-9   # <= 1 per slot
    records = [json.loads(line) for line in (out / "router.jsonl").read_text().splitlines()]
    assert records and all(r["fate"] in ("delivered", "in_flight") or r["fate"].startswith("dropped:")
                           for r in records)
    order = [1, 2, 3]
    for r in (r for r in records if r["fate"] == "delivered"):
        left = r["t_due"] - ac["frame_airtime_s"]     # start + propagation [s, mission time]
        into_slot = (left - order.index(r["src"]) * 1.0) % 3.0
        assert 0.0 <= into_slot < 0.1, r             # < 0.1 s: ranges under 150 m
    assert m["router_rejected"] == {}


def test_distance_dependent_delay_uses_ground_truth_in_both_modes(tmp_path):
    """The plants feed their true positions to the router (never to a vehicle)."""
    scenario = tmp_path / "distance.toml"
    scenario.write_text(f'base = "{PAPER / "common.toml"}"\n[channel.delay]\n'
                        'model = "distance"\nbase_s = 0.35\n')
    outs = {}
    for mode in ("lockstep", "inprocess"):
        outs[mode] = tmp_path / mode
        assert main(["run", str(scenario), "--mode", mode, "--out", str(outs[mode]), "--quiet",
                     "--port-base", "auto", "--no-plots", "--duration", "30"]) == 0
    for f in ("timeseries.csv", "router.jsonl"):
        assert (outs["lockstep"] / f).read_bytes() == (outs["inprocess"] / f).read_bytes(), f
    ledger = [json.loads(line) for line in (outs["lockstep"] / "router.jsonl").open()]
    delays = [r["t_due"] - r["t_send"] for r in ledger if r["t_due"] is not None]
    # 0.35 s modem latency + ranges of roughly 10-60 m at 1500 m/s
    assert delays and all(0.35 < d < 0.35 + 100 / 1500 for d in delays)


TLOG_READER = r"""
import json, os, sys
os.environ["MAVLINK20"] = "1"; os.environ["MAVLINK_DIALECT"] = "common"
from pymavlink import mavutil
out = {}
for path in sys.argv[1:]:
    log = mavutil.mavlink_connection(path, dialect="common", robust_parsing=True)
    seen = {"types": {}, "systems": set(), "components": set(), "frames": set(), "masks": set(),
            "sway": [], "t": []}
    while True:
        m = log.recv_match()
        if m is None:
            break
        kind = m.get_type()
        seen["types"][kind] = seen["types"].get(kind, 0) + 1
        seen["systems"].add(m.get_srcSystem())
        seen["t"].append(m._timestamp)
        if kind == "HEARTBEAT":
            seen["components"].add(m.get_srcComponent())
            if m.get_srcComponent() == 1 and m.base_mode & 128 and m.base_mode & 8:
                seen["hb_armed_guided"] = seen.get("hb_armed_guided", 0) + 1   # SAFETY_ARMED, GUIDED
            key = "hb_%d" % m.get_srcComponent()
            seen[key] = seen.get(key, 0) + 1
        if kind == "SET_POSITION_TARGET_LOCAL_NED":
            seen["frames"].add(m.coordinate_frame); seen["masks"].add(m.type_mask)
        if kind == "ODOMETRY" and len(seen["sway"]) < 5:
            seen["sway"].append(str(m.vy))
    seen = {k: sorted(v) if isinstance(v, set) else v for k, v in seen.items()}
    seen["monotonic"] = all(a <= b for a, b in zip(seen["t"], seen["t"][1:]))
    del seen["t"]
    out[os.path.basename(path)] = seen
print(json.dumps(out))
"""


def test_tlogs_are_read_by_pymavlink(tmp_path):
    _run(tmp_path / "run", "lockstep", "--duration", "5")
    tlogs = sorted((tmp_path / "run" / "mavlink").glob("vehicle-*.tlog"))
    assert [p.name for p in tlogs] == [f"vehicle-{i}.tlog" for i in (1, 2, 3)]
    out = subprocess.run([sys.executable, "-c", TLOG_READER, *map(str, tlogs)],
                         capture_output=True, text=True, timeout=60, check=True)
    for vid, (name, seen) in enumerate(sorted(json.loads(out.stdout).items()), start=1):
        types = seen["types"]
        assert "BAD_DATA" not in types
        assert seen["systems"] == [vid]                      # one system id per file
        assert seen["components"] == [1, 191]                # plant and companion heartbeats
        assert seen["hb_1"] >= 4 and seen["hb_191"] >= 4     # 1 Hz (sim time) from both, 5 s
        assert types["ODOMETRY"] >= 51 and types["SET_POSITION_TARGET_LOCAL_NED"] >= 50
        assert seen["frames"] == [8] and seen["masks"] == [1511]   # body frame, vx + yaw rate
        assert seen["sway"] and all(s == "nan" for s in seen["sway"])  # never measured
        # 2 Hz for 5 s; the first may precede the autopilot's socket, the last its exit
        assert types["GLOBAL_POSITION_INT"] >= 8 and types["ATTITUDE"] >= 8
        assert types["NAMED_VALUE_FLOAT"] >= 4 * 10
        assert seen["monotonic"]
        # the companion's start sequence, answered: mission upload, arming, GUIDED
        assert types["MISSION_COUNT"] >= 1 and types["MISSION_ACK"] >= 1
        assert types["COMMAND_LONG"] >= 2 and types["COMMAND_ACK"] >= 2
        assert types["MISSION_ITEM_INT"] == types["MISSION_REQUEST_INT"] > 10
        assert seen["hb_armed_guided"] >= 4   # the vehicle's real state after the start


def test_flight_controller_tlog_records_the_vehicle_side(tmp_path):
    _run(tmp_path / "run", "lockstep", "--duration", "5")
    tlogs = sorted((tmp_path / "run" / "mavlink").glob("fc-*.tlog"))
    assert [p.name for p in tlogs] == [f"fc-{i}.tlog" for i in (1, 2, 3)]
    out = subprocess.run([sys.executable, "-c", TLOG_READER, *map(str, tlogs)],
                         capture_output=True, text=True, timeout=60, check=True)
    for vid, (name, seen) in enumerate(sorted(json.loads(out.stdout).items()), start=1):
        types = seen["types"]
        assert "BAD_DATA" not in types and seen["systems"] == [vid]
        assert types["ODOMETRY"] >= 51 and types["SET_POSITION_TARGET_LOCAL_NED"] >= 50
        assert types["STATUSTEXT"] >= 3      # mission stored, armed, mode GUIDED
        assert seen["hb_armed_guided"] >= 4


def _start_harness(tmp_path, duration="3000"):
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "cpf.cli", "run", str(SCENARIO),
                             "--mode", "lockstep", "--out", str(out), "--port-base", "auto",
                             "--duration", duration, "--quiet", "--no-plots"],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    partial = out   # the run writes there directly
    deadline = time.monotonic() + 60
    while not (partial / "ready").exists() or len(list((partial / "ready").iterdir())) < 7:
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "processes not ready in 60 s"
        time.sleep(0.05)
    pids = {p.name: int(p.read_text()) for p in (partial / "ready").iterdir()}
    return proc, out, pids


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie of an exited child counts as gone
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except OSError:
        return False


def _wait_gone(pids, timeout=10.0):
    deadline = time.monotonic() + timeout
    while any(_alive(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.05)
    return [p for p in pids if _alive(p)]


def test_killing_a_child_stops_the_rest_and_names_it(tmp_path):
    proc, out, pids = _start_harness(tmp_path)
    try:
        os.kill(pids["plant-2"], signal.SIGKILL)
        _, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == 1
    assert "plant-2" in err and "SIGKILL" in err
    assert _wait_gone(pids.values()) == []
    metrics = json.loads((out / "metrics.json").read_text())      # the ending is recorded
    assert metrics["status"].startswith("failed: plant-2 stopped (killed by signal SIGKILL)")
    assert (out / "logs" / "plant-2.log").exists() and not (out / "raw").exists()


def test_ctrl_c_stops_every_process(tmp_path):
    proc, out, pids = _start_harness(tmp_path)
    try:
        time.sleep(2.0)                       # Ctrl-C 2 s into a lockstep run
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode == 130 and "interrupted" in err
    assert _wait_gone(pids.values()) == []
    metrics = json.loads((out / "metrics.json").read_text())      # what was recorded is kept
    assert metrics["status"] == "interrupted" and metrics["sim_time_s"] > 0
    rows = (out / "timeseries.csv").read_text().splitlines()
    assert len(rows) > 1 and len(rows) == 1 + 3 * round(metrics["sim_time_s"] * 10)
    assert {"router.log", "plant-1.log", "autopilot-3.log"} <= {p.name for p in (out / "logs").iterdir()}
    assert (out / "mavlink" / "vehicle-1.tlog").stat().st_size > 0


def test_harness_death_takes_children_with_it(tmp_path):
    proc, _, pids = _start_harness(tmp_path)
    proc.kill()            # no chance to clean up: PR_SET_PDEATHSIG must do it
    proc.communicate(timeout=30)
    assert _wait_gone(pids.values()) == []


def test_standalone_processes_find_each_other_from_the_config(tmp_path):
    """Field-like deployment: every process started on its own from the same file."""
    base = free_port_base([1, 2, 3])
    common = ["--scenario", str(SCENARIO), "--mode", "lockstep", "--run-dir", str(tmp_path),
              "--set", f"endpoints.base_port={base}", "--set", "run.duration_s=5.0"]
    cmds = [["autopilot", "--vehicle", "1"], ["plant", "--vehicle", "2"], ["router"],
            ["autopilot", "--vehicle", "2"], ["plant", "--vehicle", "1"],
            ["autopilot", "--vehicle", "3"], ["plant", "--vehicle", "3"]]  # any order
    procs = [subprocess.Popen([sys.executable, "-m", "cpf.cli", *c, *common], cwd=ROOT,
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
             for c in cmds]
    try:
        errs = [p.communicate(timeout=90)[1] for p in procs]
    finally:
        for p in procs:
            p.kill()
    assert [p.returncode for p in procs] == [0] * 7, errs
    assert (tmp_path / "router.jsonl").exists()
    assert sorted(p.name for p in (tmp_path / "mavlink").iterdir()) == [
        "fc-1.tlog", "fc-2.tlog", "fc-3.tlog", "vehicle-1.tlog", "vehicle-2.tlog", "vehicle-3.tlog"]


def _run_while_spraying(argv, base, to_router, to_autopilot, ids, period_s):
    """``main(argv)`` while a thread sends ``to_router`` to the router's clock socket
    and ``to_autopilot`` to the clock socket of each autopilot in ``ids``, every
    ``period_s``; returns (exit code, [rounds sent])."""
    import socket
    import threading
    stop, sent = threading.Event(), [0]

    def spray():
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            while not stop.wait(period_s):
                for d in to_router:
                    sock.sendto(d, ("127.0.0.1", base + 1))
                for i in ids:
                    for d in to_autopilot:
                        sock.sendto(d, ("127.0.0.1", base + 10 * i + 2))
                sent[0] += 1
        finally:
            sock.close()

    t = threading.Thread(target=spray, daemon=True)
    t.start()
    try:
        return main(argv), sent
    finally:
        stop.set()
        t.join(timeout=5)


def test_garbage_on_the_clock_sockets_is_counted_and_changes_nothing(tmp_path):
    """Junk, foreign and misaddressed marks on every lockstep clock socket while a run
    goes on: all dropped and counted, the run identical to in-process."""
    from comms.lockstep_clock import READY, RELEASE, ClockMark, encode_mark
    base = free_port_base([1, 2, 3])
    junk = [b"", b"not a mark", encode_mark(ClockMark(READY, 9, 1, 0))[:-1] + b"\x07",
            encode_mark(ClockMark(READY, 9, 1, 0)),                       # no vehicle 9
            encode_mark(ClockMark(READY, 1, 10**6, 0))]                   # forged: vehicle 1 "done"
    to_autopilot = [b"\xff" * 18, encode_mark(ClockMark(RELEASE, 3, 10**6, 0)),   # not for 1/2
                    encode_mark(ClockMark(READY, 1, 10**6, 0)),          # READY to a vehicle
                    encode_mark(ClockMark(RELEASE, 1, 50, 0)),           # forged releases
                    encode_mark(ClockMark(RELEASE, 2, 50, 0))]
    code, sent = _run_while_spraying(
        ["run", str(SCENARIO), "--out", str(tmp_path / "lock"), "--quiet", "--port-base",
         str(base), "--duration", "20", "--no-plots"], base, junk, to_autopilot, (1, 2), 0.002)
    assert code == 0
    lock = json.loads((tmp_path / "lock" / "metrics.json").read_text())
    assert sent[0] > 0 and sum(lock["clock_rejected"].values()) > 0
    assert set(lock["clock_rejected"]) <= {"malformed", "not_a_vehicle_ready", "arrived",
                                           "not_for_this_vehicle", "wrong_address", "kernel_drops"}
    assert lock["clock_rejected"]["wrong_address"] > 0   # marks count only from their peer
    _run(tmp_path / "inproc", "inprocess", "--duration", "20")
    assert (tmp_path / "lock" / "timeseries.csv").read_bytes() == \
        (tmp_path / "inproc" / "timeseries.csv").read_bytes()


def test_realtime_mode_runs_on_the_wall_clock(tmp_path):
    t0 = time.monotonic()
    m = _run(tmp_path / "rt", "realtime", "--duration", "3")
    assert time.monotonic() - t0 >= 3.0              # it did not run faster than the wall
    assert m["mode"] == "realtime" and m["processes"] == 7
    assert {"deadline_misses", "loop_jitter_p99_ms", "pace"} <= set(m)
    assert m["sim_time_s"] == pytest.approx(3.0, abs=0.11)
    # run.realtime_priority = 10: each plant and autopilot loop says what it got
    assert sum(m["realtime_scheduling"].values()) == 6
    assert set(m["realtime_scheduling"]) <= {"SCHED_FIFO 10", "normal (SCHED_FIFO 10 refused)"}


def test_a_taken_port_is_reported_not_stolen(tmp_path, capsys):
    import socket
    base = free_port_base([1, 2, 3])
    blocker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    blocker.bind(("127.0.0.1", base + 10 * 2))          # plant 2's MAVLink port
    try:
        code = main(["run", str(SCENARIO), "--out", str(tmp_path / "run"), "--quiet",
                     "--port-base", str(base), "--duration", "2", "--no-plots"])
    finally:
        blocker.close()
    err = capsys.readouterr().err
    assert code == 1 and "plant-2" in err and str(base + 20) in err
    status = json.loads((tmp_path / "run" / "metrics.json").read_text())["status"]
    assert status.startswith("failed: plant-2 stopped") and "in use" in \
        (tmp_path / "run" / "logs" / "plant-2.log").read_text()


def test_sigterm_and_harness_death_under_cpu_load_leave_no_process(tmp_path):
    """With a busy process on every core, SIGTERM of the harness ends
    the run as interrupted and a killed harness takes every child with it, both within
    a bounded time (each node exits STOP_GRACE_S after a stop request whatever hangs)."""
    burners = [subprocess.Popen([sys.executable, "-c", "import time\nt=time.time()\n"
                                 "while time.time() - t < 120: pass"]) for _ in range(os.cpu_count() or 2)]
    try:
        proc, out, pids = _start_harness(tmp_path / "a")
        time.sleep(1.0)
        proc.send_signal(signal.SIGTERM)
        proc.communicate(timeout=60)
        assert proc.returncode == 143   # 128 + SIGTERM, as a shell reports it
        assert _wait_gone(pids.values(), timeout=20) == []
        assert json.loads((out / "metrics.json").read_text())["status"] == "interrupted"
        proc, _, pids = _start_harness(tmp_path / "b")
        proc.kill()
        proc.communicate(timeout=30)
        assert _wait_gone(pids.values(), timeout=20) == []
    finally:
        for b in burners:
            b.kill()
            b.wait(timeout=10)


def test_two_lockstep_runs_started_at_once_without_port_options_both_succeed(tmp_path):
    """Harness-started runs pick free ports unless the scenario fixes them."""
    procs = [subprocess.Popen([sys.executable, "-m", "cpf.cli", "run", str(SCENARIO),
                               "--out", str(tmp_path / f"run{k}"), "--duration", "10",
                               "--quiet", "--no-plots"], cwd=ROOT, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for k in (1, 2)]
    try:
        errs = [p.communicate(timeout=120)[1] for p in procs]
    finally:
        for p in procs:
            p.kill()
    assert [p.returncode for p in procs] == [0, 0], errs
    bases = [tomllib.loads((tmp_path / f"run{k}" / "scenario.resolved.toml").read_text())
             ["endpoints"]["base_port"] for k in (1, 2)]
    assert bases[0] != bases[1]
    assert (tmp_path / "run1" / "timeseries.csv").read_bytes() == \
        (tmp_path / "run2" / "timeseries.csv").read_bytes()


def test_a_silent_vehicle_is_lost_its_neighbours_told_and_the_run_ends_naming_it(tmp_path):
    """Real time: vehicle 2's autopilot hangs (SIGSTOP). The router
    declares it lost after run.vehicle_timeout_s, tells vehicle 1 (its neighbour), which
    coordinates without it; vehicles 1 and 3 finish, the router ends the run, and the
    harness fails naming vehicle 2, with the run directory and status kept."""
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "cpf.cli", "run", str(SCENARIO),
                             "--mode", "realtime", "--out", str(out), "--duration", "20",
                             "--quiet", "--no-plots", "--set", "run.vehicle_timeout_s=3"],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while not (out / "ready").exists() or len(list((out / "ready").iterdir())) < 7:
            assert time.monotonic() < deadline and proc.poll() is None
            time.sleep(0.05)
        pids = {p.name: int(p.read_text()) for p in (out / "ready").iterdir()}
        time.sleep(5.0)
        os.kill(pids["autopilot-2"], signal.SIGSTOP)
        _, err = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == 1 and "vehicle(s) [2] lost" in err
    assert _wait_gone(pids.values(), timeout=20) == []
    status = json.loads((out / "metrics.json").read_text())["status"]
    assert status.startswith("failed: vehicle(s) [2] lost")
    assert "router: vehicle 2 lost" in (out / "logs" / "router.log").read_text()
    assert "neighbour 2 lost" in (out / "logs" / "autopilot-1.log").read_text()
    assert "neighbour 2 lost" not in (out / "logs" / "autopilot-3.log").read_text()  # not its neighbour


def test_progress_on_a_terminal_and_silence_otherwise(tmp_path):
    """A lockstep run shows its progress (ticks, messages) on a terminal
    and prints nothing of it when stderr is not one."""
    import fcntl
    import pty
    import struct
    import termios
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 120, 0, 0))   # 120 columns
    proc = subprocess.Popen([sys.executable, "-m", "cpf.cli", "run", str(SCENARIO),
                             "--out", str(tmp_path / "tty"), "--duration", "1500", "--no-plots"],
                            cwd=ROOT, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                            stderr=slave)
    os.close(slave)
    seen, deadline = b"", time.monotonic() + 120
    while time.monotonic() < deadline:
        try:
            chunk = os.read(master, 65536)
        except OSError:           # the child closed the terminal
            break
        if not chunk:
            break
        seen += chunk
    proc.wait(timeout=60)
    os.close(master)
    assert proc.returncode == 0
    assert b"tick/s" in seen and b"msgs " in seen
    quiet = subprocess.run([sys.executable, "-m", "cpf.cli", "run", str(SCENARIO), "--out",
                            str(tmp_path / "pipe"), "--duration", "20", "--no-plots"],
                           cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert quiet.returncode == 0 and "tick/s" not in quiet.stderr and quiet.stderr == ""


def test_a_killed_harness_leaves_rows_cpf_collect_merges(tmp_path, capsys):
    """SIGKILL of `cpf run` (lockstep): the children stop with it and write their rows;
    `cpf collect` merges them into the run directory (status failed: ... killed), and a
    second collect, or one of a finished run, is refused with exit 2."""
    proc, out, pids = _start_harness(tmp_path)
    time.sleep(2.0)
    proc.kill()
    proc.communicate(timeout=30)
    assert _wait_gone(pids.values(), timeout=20) == []
    assert json.loads((out / "metrics.json").read_text())["status"] == "running"
    assert main(["collect", str(out)]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["status"].startswith("failed: cpf run was killed") and m["sim_time_s"] > 0
    rows = (out / "timeseries.csv").read_text().splitlines()
    assert len(rows) == 1 + 3 * round(m["sim_time_s"] * 10) > 1
    assert not (out / "raw").exists() and (out / "router.jsonl").exists()
    capsys.readouterr()
    assert main(["collect", str(out)]) == 2 and "nothing to collect" in capsys.readouterr().err
    assert main(["collect", str(tmp_path)]) == 2      # not a run directory


# ---- runs until every target reaches the end of the path (docs/design.md section 5) ----

LINE_LENGTH_M = 30.0


def _line(tmp_path: Path, base: str = "strategy2-event.toml", cap_s: float = 60.0) -> Path:
    """A 1-leg, 30 m line path, no run.duration_s: the run ends at the path's end."""
    path = tmp_path / f"line-{base}"
    path.write_text(f'base = "{PAPER / base}"\n[run]\nname = "line-end"\nmax_duration_s = {cap_s}\n'
                    f'[path]\ntype = "line"\nleg_length_m = {LINE_LENGTH_M}\n')
    return path


def _gamma_after_step(csv_path: Path) -> dict[int, list[float]]:
    """Per vehicle, gamma after each tick's step, gamma(t_k+1) (a row shows gamma(t_k)):
    the Strategy II update autopilot/node.py makes, gamma + dt * gamma_dot, from the row."""
    import csv
    out: dict[int, list[float]] = {}
    with csv_path.open() as f:
        for row in csv.DictReader(f):
            out.setdefault(int(row["vehicle"]), []).append(
                float(row["gamma"]) + 0.1 * float(row["gamma_dot"]))
    return out


def _path_end_run(tmp_path, scenario, mode, *extra):
    out = tmp_path / mode
    assert main(["run", str(scenario), "--mode", mode, "--out", str(out), "--quiet",
                 "--port-base", "auto", "--no-plots", *extra]) == 0
    return out, json.loads((out / "metrics.json").read_text())


@pytest.mark.parametrize("base, lookahead", [("strategy2-event.toml", 0),
                                             ("strategy2-delay-taumax.toml", 5)])
def test_a_run_until_the_path_end_stops_at_the_last_arrival_plus_the_lookahead(
        tmp_path, base, lookahead):
    """In-process and lockstep record the same ticks 0..K, K = K0 + L, byte for byte."""
    scenario = _line(tmp_path, base)
    (inproc, m_in), (lock, m_lock) = (_path_end_run(tmp_path, scenario, m) for m in
                                      ("inprocess", "lockstep"))
    for f in ("timeseries.csv", "router.jsonl", "estimates.csv"):
        assert (lock / f).read_bytes() == (inproc / f).read_bytes(), f
    assert m_lock["end"] == m_in["end"] and m_lock["status"] == "completed"
    end = m_in["end"]
    gam = _gamma_after_step(inproc / "timeseries.csv")
    arrival = {i: next(k for k, g in enumerate(gs) if g >= LINE_LENGTH_M) for i, gs in gam.items()}
    k0 = max(arrival.values())
    # every target past the end after tick K0, one not after tick K0 - 1
    assert all(gs[k0] >= LINE_LENGTH_M for gs in gam.values())
    assert any(gs[k0 - 1] < LINE_LENGTH_M for gs in gam.values())
    assert end["reason"] == "path_end" and end["not_arrived"] == []
    assert end["last_tick"] == k0 + lookahead and {len(gs) for gs in gam.values()} == {k0 + lookahead + 1}
    assert end["t_s"] == pytest.approx((k0 + lookahead + 1) * 0.1) == m_lock["sim_time_s"]
    assert end["arrivals_s"] == {str(i): pytest.approx((k + 1) * 0.1) for i, k in arrival.items()}
    assert end["t_s"] < 60.0 - 1.0          # well before its cap
    for i in (1, 2, 3):   # the autopilot disarmed its vehicle and shut it down
        assert "disarmed and shut down" in (lock / "logs" / f"autopilot-{i}.log").read_text()
        assert "shutdown at" in (lock / "logs" / f"plant-{i}.log").read_text()


def test_a_run_that_cannot_finish_stops_at_its_cap_and_warns(tmp_path, capsys):
    """A current of 3 m/s against the path: no target gets there; completed, warned."""
    scenario = _line(tmp_path, cap_s=8.0)
    for mode in ("inprocess", "lockstep"):
        out, m = _path_end_run(tmp_path, scenario, mode, "--set", "environment.current_mps=[-3.0, 0.0]")
        assert m["status"] == "completed" and m["end"]["reason"] == "cap"
        assert m["end"]["not_arrived"] == [1, 2, 3] and m["end"]["arrivals_s"] == {}
        assert m["sim_time_s"] == pytest.approx(8.0) and m["end"]["last_tick"] == 79
        err = capsys.readouterr().err
        assert "warning: the run stopped at its cap, run.max_duration_s = 8 s" in err
        assert "vehicles [1, 2, 3] did not reach the end of the path" in err
    assert (tmp_path / "inprocess" / "timeseries.csv").read_bytes() == \
        (tmp_path / "lockstep" / "timeseries.csv").read_bytes()


def test_forged_arrival_and_end_marks_are_dropped_and_change_nothing(tmp_path):
    """A READY saying 'arrived at tick 0' from a stranger, END marks to the autopilots
    from a non-router address: dropped as wrong_address; the run ends as in-process."""
    from comms.lockstep_clock import END, READY, ClockMark, encode_mark
    scenario = _line(tmp_path)
    base = free_port_base([1, 2, 3])
    forged_ready = [encode_mark(ClockMark(READY, i, k, 0, 1)) for i in (1, 2, 3) for k in (1, 5)]
    forged_end = [encode_mark(ClockMark(END, i, k, 0)) for i in (1, 2, 3) for k in (3, 50)]
    out = tmp_path / "lock"
    code, sent = _run_while_spraying(
        ["run", str(scenario), "--out", str(out), "--quiet", "--port-base", str(base),
         "--no-plots"], base, forged_ready, forged_end, (1, 2, 3), 0.005)
    assert code == 0
    lock = json.loads((out / "metrics.json").read_text())
    assert sent[0] > 0 and lock["clock_rejected"].get("wrong_address", 0) > 0
    inproc, m_in = _path_end_run(tmp_path, scenario, "inprocess")
    assert lock["end"] == m_in["end"] and lock["end"]["reason"] == "path_end"
    assert (out / "timeseries.csv").read_bytes() == (inproc / "timeseries.csv").read_bytes()


def test_a_realtime_run_until_the_path_end_ends_cleanly(tmp_path):
    """Strategy I on a 6 m line: the targets get there in ~5 s; the router's STOP ends
    every autopilot, each shuts its plant down."""
    scenario = _line(tmp_path, cap_s=30.0)
    t0 = time.monotonic()
    out, m = _path_end_run(tmp_path, scenario, "realtime", "--set", "outer_loop.strategy=1",
                           "--set", "path.leg_length_m=6")
    assert time.monotonic() - t0 < 25.0    # it did not run to its cap
    assert m["status"] == "completed" and m["end"]["reason"] == "path_end"
    assert m["end"]["not_arrived"] == [] and 3.0 < m["end"]["t_s"] < 10.0
    assert m["sim_time_s"] >= m["end"]["t_s"] - 0.15
    assert "every target has reached the end" in (out / "logs" / "router.log").read_text()
    for i in (1, 2, 3):
        log = (out / "logs" / f"autopilot-{i}.log").read_text()
        assert "the router ends the run" in log and "disarmed and shut down" in log


def test_a_realtime_run_that_cannot_finish_ends_at_its_cap(tmp_path, capsys):
    """A 3 s cap on the wall clock: every autopilot stops at the cap, shuts its plant
    down (which waits for it), completed with the warning."""
    scenario = _line(tmp_path, cap_s=3.0)
    out, m = _path_end_run(tmp_path, scenario, "realtime")
    assert m["status"] == "completed" and m["end"]["reason"] == "cap"
    assert m["end"]["not_arrived"] == [1, 2, 3] and m["sim_time_s"] == pytest.approx(3.0, abs=0.11)
    assert "warning: the run stopped at its cap" in capsys.readouterr().err
    for i in (1, 2, 3):
        assert "disarmed and shut down" in (out / "logs" / f"autopilot-{i}.log").read_text()
