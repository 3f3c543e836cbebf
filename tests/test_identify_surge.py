"""tools/identify_surge.py: the surge response identified from tlogs written here with
pymavlink, of a boat whose response is known (a first-order lag, a gain, a cap, a
current), as a companion's tlog holds them; its refusals of hostile inputs."""
from __future__ import annotations

import json
import math
import struct

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from comms.mavlink_udp import TlogWriter
from tools.identify_surge import identify, main, read_tlog, segments

EPOCH_US = 1_767_225_600_000_000


def write_tlog(path, T=1.7, K=0.97, cap=math.inf, wp_speed=2.0, current=(0.0, 0.0),
               levels=(0.4, 1.0, 1.6, 0.7, 1.3, 0.5, 1.8, 0.9, 1.2, 0.6, 1.5, 1.0),
               stair_s=8.0, noise=0.03, seed=1, system=1, headings=None, gap_at=None):
    """A companion's tlog: its SET_POSITION_TARGET_LOCAL_NED (body frame, vx) at 10 Hz,
    and the boat's LOCAL_POSITION_NED and ATTITUDE at 10 Hz, out of phase with the
    commands, whose along-heading ground speed is the first-order response plus the
    current's projection, with white noise. ``gap_at`` (s): 5 s without commands there."""
    rng = np.random.default_rng(seed)
    comp = mav.MAVLink(None, srcSystem=system, srcComponent=191)
    boat = mav.MAVLink(None, srcSystem=system, srcComponent=1)
    dt_sim = 0.02                          # the response exact over it (held command)
    u, t = 0.0, 0.0
    n = round(len(levels) * stair_s / dt_sim)
    with TlogWriter(path, EPOCH_US) as tlog:
        tlog.write(0, boat.param_value_encode(b"WP_SPEED", wp_speed, mav.MAV_PARAM_TYPE_REAL32,
                                              1, 0).pack(boat))
        for k in range(n):
            t = k * dt_sim
            level = levels[min(len(levels) - 1, int(t // stair_s))]
            psi = headings(t) if headings else 0.3 + 0.2 * math.sin(t / 20.0)
            silent = gap_at is not None and gap_at <= t < gap_at + 5.0
            if k % 5 == 0 and not silent:
                tlog.write(round(t * 1e6) + int(rng.integers(0, 3000)), comp.set_position_target_local_ned_encode(
                    int(t * 1000), system, 1, mav.MAV_FRAME_BODY_NED, 1511, 0, 0, 0,
                    level, 0, 0, 0, 0, 0, 0, 0).pack(comp))
            if k % 5 == 2:
                g = u + current[0] * math.cos(psi) + current[1] * math.sin(psi)
                across = -current[0] * math.sin(psi) + current[1] * math.cos(psi)
                vx = g * math.cos(psi) - across * math.sin(psi) + noise * rng.standard_normal()
                vy = g * math.sin(psi) + across * math.cos(psi) + noise * rng.standard_normal()
                ts = round(t * 1e6) + int(rng.integers(0, 20000))
                tlog.write(ts, boat.attitude_encode(int(t * 1000), 0, 0, psi, 0, 0, 0).pack(boat))
                tlog.write(ts, boat.local_position_ned_encode(int(t * 1000), 0, 0, 0, vx, vy, 0).pack(boat))
            w = 0.0 if silent else max(-cap, min(cap, K * level))
            u = w + (u - w) * math.exp(-dt_sim / T)
    return path


@pytest.mark.parametrize("T, K", [(1.7, 0.97), (0.6, 1.0), (4.0, 1.03)])
def test_a_known_first_order_response_is_recovered(tmp_path, T, K):
    series = read_tlog(write_tlog(tmp_path / "a.tlog", T=T, K=K), None)
    assert series.wp_speed == 2.0
    fit = identify(segments(series, 0.1), 0.1, series.wp_speed)
    assert fit.time_constant_s == pytest.approx(T, rel=0.10)
    assert fit.gain == pytest.approx(K, rel=0.01)
    # held 8 s, the commands settle the response where T_u < 1.6 s: K from those
    assert fit.gain_from == ("steady" if 5 * T < 8.0 else "fit")
    assert fit.cap_mps == 2.0 and not fit.cap_fitted
    assert fit.rms_residual_mps < 0.05 and fit.time_constant_sigma_s < 0.1 * T


def test_a_cap_below_wp_speed_is_found(tmp_path):
    """Commands beyond what the boat holds (its top speed 1.5 m/s, WP_SPEED 2): the cap
    is fitted, below WP_SPEED."""
    series = read_tlog(write_tlog(tmp_path / "c.tlog", K=1.0, cap=1.5,
                                  levels=(0.5, 1.9, 1.0, 1.95, 0.7, 1.2, 1.9, 0.8)), None)
    fit = identify(segments(series, 0.1), 0.1, series.wp_speed)
    assert fit.cap_fitted and fit.cap_mps == pytest.approx(1.5, abs=0.03)
    assert fit.time_constant_s == pytest.approx(1.7, rel=0.10)
    assert fit.gain == pytest.approx(1.0, rel=0.01)


def test_a_current_is_fitted_with_reciprocal_legs(tmp_path):
    """Ground velocity in a current (0.2, 0.1), legs heading North and South: without
    --fit-current the gain takes the current; with it, both come out right."""
    legs = (lambda t: 0.0 if (t // 24.0) % 2 == 0 else math.pi)
    path = write_tlog(tmp_path / "cur.tlog", T=1.2, K=1.0, current=(0.2, 0.1), headings=legs)
    series = read_tlog(path, 1)
    segs = segments(series, 0.1)
    fit = identify(segs, 0.1, 2.0, fit_current=True)
    assert fit.time_constant_s == pytest.approx(1.2, rel=0.10)
    assert fit.gain == pytest.approx(1.0, rel=0.02)
    assert fit.current_mps[0] == pytest.approx(0.2, abs=0.02)
    plain = identify(segs, 0.1, 2.0)
    assert abs(plain.gain - 1.0) > 0.02 or plain.rms_residual_mps > 2 * fit.rms_residual_mps


def test_silence_cuts_the_run_into_segments(tmp_path):
    series = read_tlog(write_tlog(tmp_path / "g.tlog", gap_at=40.0), None)
    segs = segments(series, 0.1)
    assert len(segs) == 2
    fit = identify(segs, 0.1, 2.0)
    assert fit.time_constant_s == pytest.approx(1.7, rel=0.10) and fit.segments == 2


def test_the_command_line_prints_the_table_for_the_scenario(tmp_path, capsys):
    run = tmp_path / "run"
    (run / "mavlink").mkdir(parents=True)
    write_tlog(run / "mavlink" / "vehicle-2.tlog", system=2, T=2.0, K=1.0)
    out = tmp_path / "fit.json"
    assert main([str(run), "--vehicle", "2", "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "surge_response = { time_constant_s = " in text and "WP_SPEED 2 from the log" in text
    fit = json.loads(out.read_text())
    assert fit["time_constant_s"] == pytest.approx(2.0, rel=0.10)
    # the printed table is valid TOML for [[vehicles]]
    import tomllib
    line = next(x for x in text.splitlines() if x.startswith("[[vehicles]] "))
    table = tomllib.loads(line.removeprefix("[[vehicles]] "))["surge_response"]
    assert set(table) == {"time_constant_s", "gain", "cap_mps"}


@pytest.mark.parametrize("args, words", [
    ([], ["one of them"]),
    (["--plant", "s.toml", "x.tlog"], ["one of them"]),
    (["--dt", "5", "x.tlog"], ["--dt 5.0"]),
    (["--cap", "-1", "x.tlog"], ["--cap -1.0"]),
    (["--cap", "nan", "x.tlog"], ["--cap nan"]),
    (["--response", "sonar", "x.tlog"], ["invalid choice"]),
])
def test_bad_arguments_exit_2(args, words, capsys):
    with pytest.raises(SystemExit) as exc:
        main(args)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    for w in words:
        assert w in err


def test_hostile_inputs_are_refused_by_name(tmp_path, capsys):
    assert main([str(tmp_path / "missing.tlog")]) == 2
    assert "not a tlog" in capsys.readouterr().err
    junk = tmp_path / "junk.tlog"
    junk.write_bytes(b"\x00" * 4000)
    assert main([str(junk)]) == 2
    assert "no vehicle reports LOCAL_POSITION_NED" in capsys.readouterr().err
    torn = tmp_path / "torn.tlog"
    full = write_tlog(tmp_path / "full.tlog").read_bytes()
    torn.write_bytes(full[:len(full) // 2 + 7])          # cut in a record: read up to it
    assert main([str(torn)]) == 0
    capsys.readouterr()
    two = tmp_path / "two.tlog"
    two.write_bytes(write_tlog(tmp_path / "v1.tlog", system=1).read_bytes()
                    + write_tlog(tmp_path / "v3.tlog", system=3).read_bytes())
    assert main([str(two)]) == 2
    assert "vehicles [1, 3]" in capsys.readouterr().err
    assert main([str(two), "--vehicle", "3"]) == 0
    capsys.readouterr()
    assert main([str(two), "--vehicle", "7"]) == 2
    assert "vehicle 7" in capsys.readouterr().err
    short = tmp_path / "short.tlog"
    write_tlog(short, levels=(1.0,), stair_s=3.0)
    assert main([str(short)]) == 2
    assert "at least 5 s" in capsys.readouterr().err


def _records(system, t_us, yaw=0.3, vx=1.0, command=1.0) -> bytes:
    """tlog records (8-byte big-endian UNIX us, then the packet) of one command and one
    response at ``t_us`` after EPOCH_US."""
    comp = mav.MAVLink(None, srcSystem=system, srcComponent=191)
    boat = mav.MAVLink(None, srcSystem=system, srcComponent=1)
    stamp = struct.pack(">Q", EPOCH_US + t_us)
    return b"".join(stamp + m for m in (
        comp.set_position_target_local_ned_encode(0, system, 1, mav.MAV_FRAME_BODY_NED, 1511,
                                                  0, 0, 0, command, 0, 0, 0, 0, 0, 0, 0).pack(comp),
        boat.attitude_encode(0, 0, 0, yaw, 0, 0, 0).pack(boat),
        boat.local_position_ned_encode(0, 0, 0, 0, vx, 0, 0).pack(boat)))


def test_hostile_samples_and_stamps_in_a_tlog(tmp_path, capsys):
    """Non-finite headings and speeds are skipped (as non-finite commands are): the fit is
    the clean tlog's. A record stamped 12.7 days on is refused by name, not a grid that
    takes memory without bound."""
    clean = write_tlog(tmp_path / "clean.tlog").read_bytes()
    assert main([str(tmp_path / "clean.tlog"), "--json", str(tmp_path / "clean.json")]) == 0
    end_us = 12 * 8_000_000
    nan = tmp_path / "nan.tlog"
    nan.write_bytes(clean + _records(1, end_us, yaw=math.nan) + _records(1, end_us + 50_000, vx=math.inf))
    assert main([str(nan), "--json", str(tmp_path / "nan.json")]) == 0, capsys.readouterr().err
    fits = [json.loads((tmp_path / f"{n}.json").read_text()) for n in ("clean", "nan")]
    assert fits[0] == fits[1]
    future = tmp_path / "future.tlog"
    future.write_bytes(clean + _records(1, 2**40))
    assert main([str(future)]) == 2
    assert "over 86400 s" in capsys.readouterr().err


def test_plant_mode_refuses_a_bad_scenario_or_vehicle(tmp_path, capsys):
    from conftest import PAPER
    assert main(["--plant", str(tmp_path / "none.toml")]) == 2
    assert "scenario file not found" in capsys.readouterr().err
    assert main(["--plant", str(PAPER / "strategy2-event.toml"), "--vehicle", "9"]) == 2
    assert "--vehicle 9: not in" in capsys.readouterr().err
    assert main(["--plant", str(PAPER / "strategy2-event.toml"), "--set", "noise.position_m=-1"]) == 2
    assert "'noise.position_m' = -1" in capsys.readouterr().err


def test_our_plant_is_identified_in_process(capsys):
    """The scenario's own plant through the staircase: T_u 1.1-1.2 s, K 1 (the
    observer.surge_time_constant_s default, 1.0 s, is within the range the results do
    not depend on: docs/observers.md)."""
    from conftest import PAPER
    assert main(["--plant", str(PAPER / "strategy2-event.toml")]) == 0
    text = capsys.readouterr().out
    T = float(text.split("T_u  = ")[1].split()[0])
    K = float(text.split("K    = ")[1].split()[0])
    assert 1.0 < T < 1.3 and abs(K - 1.0) < 0.005
