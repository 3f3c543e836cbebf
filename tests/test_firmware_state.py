"""sil.vehicle.firmware.state: arming, modes, failsafes, references, system status."""
import pytest

from sil.vehicle.firmware.state import Event, FailsafeConfig, Mode, Outcome, Result, VehicleState

CFG = FailsafeConfig(setpoint_timeout_s=1.0, heartbeat_timeout_s=3.0)
A, D, T = Result.ACCEPTED, Result.DENIED, Result.TEMPORARILY_REJECTED


def guided(t=0.0, cfg=CFG):
    """Armed, GUIDED at t, with a companion HEARTBEAT at t."""
    vs = VehicleState(cfg)
    vs.on_companion_heartbeat(t)
    assert vs.arm(t).result is A
    assert vs.set_mode(Mode.GUIDED, t).result is A
    return vs


def kinds(vs):
    return [e.kind for e in vs.events]


def assert_text(text):
    assert isinstance(text, str) and text.isascii() and len(text) <= 50 and text.isprintable()


def test_boot_state():
    vs = VehicleState(CFG)
    assert (vs.armed, vs.mode, vs.failsafe, vs.events) == (False, Mode.HOLD, None, [])
    assert vs.system_status == "standby"
    assert vs.references(1.0, 0.1) == (0.0, 0.0, False)
    assert vs.check(100.0) == []


@pytest.mark.parametrize("armed_before, position_valid, result, text, new_kinds, armed_after", [
    (False, True, A, "Armed", ["armed"], True),
    (False, False, T, "Arm: position not valid", ["refused"], False),
    (True, True, A, "Already armed", [], True),
    (True, False, A, "Already armed", [], True),
])
def test_arm(armed_before, position_valid, result, text, new_kinds, armed_after):
    vs = VehicleState(CFG)
    if armed_before:
        vs.arm(0.0)
    n = len(vs.events)
    assert vs.arm(1.0, position_valid=position_valid) == Outcome(result, text)
    assert kinds(vs)[n:] == new_kinds
    assert vs.armed is armed_after
    if new_kinds:
        assert vs.events[-1].t_s == 1.0 and vs.events[-1].text == text


@pytest.mark.parametrize("armed_before, text, new_kinds", [
    (True, "Disarmed", ["disarmed"]),
    (False, "Already disarmed", []),
])
def test_disarm(armed_before, text, new_kinds):
    vs = VehicleState(CFG)
    if armed_before:
        vs.arm(0.0)
    n = len(vs.events)
    assert vs.disarm(2.0) == Outcome(A, text)
    assert kinds(vs)[n:] == new_kinds and vs.armed is False


def test_disarm_keeps_mode():
    vs = guided()
    vs.disarm(0.5)
    assert vs.mode is Mode.GUIDED and not vs.armed
    assert vs.references(1.0, 0.1) == (0.0, 0.0, False)


@pytest.mark.parametrize("start, target, text, new_kinds, end", [
    (Mode.HOLD, Mode.HOLD, "Mode HOLD", [], Mode.HOLD),
    (Mode.HOLD, Mode.GUIDED, "Mode GUIDED", ["mode"], Mode.GUIDED),
    (Mode.GUIDED, Mode.GUIDED, "Mode GUIDED", [], Mode.GUIDED),
    (Mode.GUIDED, Mode.HOLD, "Mode HOLD", ["mode"], Mode.HOLD),
])
def test_set_mode_transitions(start, target, text, new_kinds, end):
    vs = VehicleState(CFG)
    vs.on_companion_heartbeat(0.0)
    vs.set_mode(start, 0.0)
    n = len(vs.events)
    assert vs.set_mode(target, 0.5) == Outcome(A, text)
    assert kinds(vs)[n:] == new_kinds and vs.mode is end


def test_set_mode_unknown_is_denied():
    vs = VehicleState(CFG)
    out = vs.set_mode(99, 0.0)
    assert out.result is D and vs.mode is Mode.HOLD and kinds(vs) == ["refused"]


@pytest.mark.parametrize("arm, mode, expected", [
    (False, Mode.HOLD, (0.0, 0.0, False)),
    (False, Mode.GUIDED, (0.0, 0.0, False)),
    (True, Mode.HOLD, (0.0, 0.0, True)),
    (True, Mode.GUIDED, (1.2, -0.05, True)),
])
def test_references(arm, mode, expected):
    vs = VehicleState(CFG)
    if arm:
        vs.arm(0.0)
    vs.set_mode(mode, 0.0)
    assert vs.references(1.2, -0.05) == expected


def test_setpoint_timeout_fires_just_after_not_before():
    vs = guided()
    t = 0.0
    for _ in range(20):              # setpoints every 0.1 s up to t ~= 2.0 (accumulated)
        t += 0.1
        vs.on_setpoint(t)
        vs.on_companion_heartbeat(t)
        assert vs.check(t) == []
    vs.on_companion_heartbeat(t + 1.0)
    assert vs.check(t + 1.0) == [] and vs.mode is Mode.GUIDED
    events = vs.check(t + 1.0 + 1e-6)
    assert events == [Event(t + 1.0 + 1e-6, "failsafe", "Failsafe: no setpoint for 1.0 s, HOLD",
                            "setpoint_timeout")]
    assert vs.events[-1] == events[0]
    assert (vs.mode, vs.failsafe, vs.armed) == (Mode.HOLD, "setpoint_timeout", True)
    assert vs.references(1.0, 0.1) == (0.0, 0.0, True)
    assert vs.check(t + 5.0) == []   # one event per trigger: HOLD is not checked


def test_setpoint_timeout_tolerates_float_rounding():
    vs = guided()
    vs.on_setpoint(16 * 0.1)
    t = sum([0.1] * 16) + 1.0                # the sender's clock, accumulated in 0.1 s steps
    assert t - 16 * 0.1 > 1.0                # a comparison without margin would fire
    assert vs.check(t) == []
    assert vs.check(t + 1e-6) != []


def test_heartbeat_timeouts_tolerate_float_rounding():
    t = sum([0.1] * 16) + 3.0                # 3.0 s after a HEARTBEAT at 16 * 0.1, rounded up
    assert t - 16 * 0.1 > 3.0
    vs = guided()
    vs.on_companion_heartbeat(16 * 0.1)
    vs.on_setpoint(t)
    assert vs.check(t) == []                 # in check()
    vs2 = guided()
    vs2.check(3.01)
    vs2.on_companion_heartbeat(16 * 0.1)
    assert vs2.set_mode(Mode.GUIDED, t).result is A      # in the set_mode(GUIDED) guard


def test_repeated_guided_does_not_restart_the_timer():
    vs = guided()
    assert vs.set_mode(Mode.GUIDED, 0.9) == Outcome(A, "Mode GUIDED")
    assert [e.cause for e in vs.check(1.01)] == ["setpoint_timeout"]


def test_setpoint_timer_counts_from_guided_entry():
    vs = VehicleState(CFG)
    vs.arm(0.0)
    vs.on_setpoint(0.0)                 # a setpoint long before GUIDED does not count against it
    vs.on_companion_heartbeat(5.0)
    vs.set_mode(Mode.GUIDED, 5.0)
    assert vs.check(6.0) == []
    assert [e.cause for e in vs.check(6.001)] == ["setpoint_timeout"]


def test_heartbeat_loss():
    vs = guided()
    for k in range(1, 7):                # setpoints keep coming; only the HEARTBEAT stops
        vs.on_setpoint(0.5 * k)
    assert vs.check(3.0) == []
    (event,) = vs.check(3.01)
    assert (event.kind, event.cause) == ("failsafe", "companion_heartbeat_lost")
    assert event.text == "Failsafe: companion heartbeat lost, HOLD"
    assert (vs.mode, vs.failsafe, vs.armed) == (Mode.HOLD, "companion_heartbeat_lost", True)


def test_no_heartbeat_ever_counts_from_guided_entry():
    vs = VehicleState(CFG)
    vs.arm(0.0)
    vs.set_mode(Mode.GUIDED, 2.0)
    for k in range(1, 13):
        vs.on_setpoint(2.0 + 0.25 * k)
    assert vs.check(5.0) == []
    assert [e.cause for e in vs.check(5.01)] == ["companion_heartbeat_lost"]


def test_heartbeat_checked_first_one_event():
    vs = guided()
    events = vs.check(10.0)              # both stale
    assert [e.cause for e in events] == ["companion_heartbeat_lost"]
    assert kinds(vs).count("failsafe") == 1


def test_action_disarm():
    vs = guided(cfg=FailsafeConfig(1.0, 3.0, action="disarm"))
    n = len(vs.events)
    (event,) = vs.check(1.5)
    assert kinds(vs)[n:] == ["failsafe"]
    assert event.text == "Failsafe: no setpoint for 1.0 s, HOLD, disarmed"
    assert (vs.armed, vs.mode, vs.failsafe) == (False, Mode.HOLD, "setpoint_timeout")
    assert vs.references(1.0, 0.1) == (0.0, 0.0, False)
    assert vs.system_status == "critical"


def test_reentering_guided_clears_failsafe_and_restarts_timer():
    vs = guided()
    vs.check(1.5)
    assert vs.failsafe == "setpoint_timeout"
    vs.on_companion_heartbeat(9.0)
    n = len(vs.events)
    assert vs.set_mode(Mode.GUIDED, 10.0) == Outcome(A, "Mode GUIDED")
    assert kinds(vs)[n:] == ["mode", "failsafe_cleared"]
    assert vs.failsafe is None and vs.mode is Mode.GUIDED
    assert vs.system_status == "active"
    assert vs.check(11.0) == []          # a full timeout from the mode change
    assert [e.cause for e in vs.check(11.01)] == ["setpoint_timeout"]


def test_guided_denied_while_companion_lost_then_accepted():
    vs = guided()
    vs.check(3.01)
    assert vs.failsafe == "companion_heartbeat_lost"
    n = len(vs.events)
    assert vs.set_mode(Mode.GUIDED, 4.0) == Outcome(D, "Mode change denied: companion lost")
    assert kinds(vs)[n:] == ["refused"]
    assert (vs.mode, vs.failsafe) == (Mode.HOLD, "companion_heartbeat_lost")
    vs.on_companion_heartbeat(5.0)
    assert vs.set_mode(Mode.GUIDED, 5.5).result is A
    assert vs.failsafe is None and vs.mode is Mode.GUIDED


@pytest.mark.parametrize("t_mode, result", [(8.0, A), (8.01, D)])
def test_guided_after_failsafe_needs_a_fresh_heartbeat(t_mode, result):
    vs = guided()
    vs.check(3.01)
    vs.on_companion_heartbeat(5.0)           # fresh for heartbeat_timeout_s = 3.0 s
    assert vs.set_mode(Mode.GUIDED, t_mode).result is result


def test_setpoints_in_hold_never_leave_hold():
    vs = guided()
    vs.check(1.5)
    for k in range(100):
        t = 2.0 + 0.1 * k
        vs.on_setpoint(t)
        vs.on_companion_heartbeat(t)
        assert vs.check(t) == []
    assert vs.mode is Mode.HOLD and vs.failsafe == "setpoint_timeout"
    assert vs.references(1.0, 0.1) == (0.0, 0.0, True)


def test_hold_acknowledges_failsafe():
    vs = guided()
    vs.check(1.5)
    n = len(vs.events)
    assert vs.set_mode(Mode.HOLD, 2.0) == Outcome(A, "Mode HOLD")
    assert kinds(vs)[n:] == ["failsafe_cleared"]
    assert vs.failsafe is None and vs.mode is Mode.HOLD and vs.system_status == "active"


def test_check_only_when_armed_and_guided():
    vs = guided()
    vs.disarm(0.1)
    assert vs.check(100.0) == [] and vs.failsafe is None
    vs2 = guided()
    vs2.set_mode(Mode.HOLD, 0.1)
    assert vs2.check(100.0) == [] and vs2.failsafe is None


def test_arming_in_guided_opens_the_window():
    vs = guided()
    vs.disarm(0.5)
    vs.on_companion_heartbeat(20.0)
    vs.arm(20.0)
    assert vs.check(21.0) == []
    assert [e.cause for e in vs.check(21.01)] == ["setpoint_timeout"]


def test_set_config_takes_effect():
    vs = guided()
    vs.set_config(FailsafeConfig(setpoint_timeout_s=0.2, heartbeat_timeout_s=3.0))
    assert vs.check(0.2) == []
    (event,) = vs.check(0.25)
    assert event.text == "Failsafe: no setpoint for 0.2 s, HOLD"


@pytest.mark.parametrize("kwargs", [
    dict(setpoint_timeout_s=0.0, heartbeat_timeout_s=1.0),
    dict(setpoint_timeout_s=-1.0, heartbeat_timeout_s=1.0),
    dict(setpoint_timeout_s=float("nan"), heartbeat_timeout_s=1.0),
    dict(setpoint_timeout_s=1.0, heartbeat_timeout_s=float("inf")),
    dict(setpoint_timeout_s=1.0, heartbeat_timeout_s=1.0, action="land"),
])
def test_failsafe_config_validation(kwargs):
    with pytest.raises(ValueError):
        FailsafeConfig(**kwargs)


@pytest.mark.parametrize("armed, failsafe, mode, status", [
    (False, False, Mode.HOLD, "standby"),
    (False, False, Mode.GUIDED, "standby"),
    (True, False, Mode.HOLD, "active"),
    (True, False, Mode.GUIDED, "active"),
    (True, True, Mode.HOLD, "critical"),
])
def test_system_status(armed, failsafe, mode, status):
    vs = guided()
    if failsafe:
        vs.check(1.5)
    else:
        vs.set_mode(mode, 0.1)
    if not armed:
        vs.disarm(0.2)
    assert vs.system_status == status


@pytest.mark.parametrize("action", ["hold", "disarm"])
@pytest.mark.parametrize("timeout_s", [1.0, 0.05, 12345.678, 1e9])
def test_all_texts_ascii_at_most_50(timeout_s, action):
    vs = VehicleState(FailsafeConfig(timeout_s, 3.0, action))
    outcomes = [vs.disarm(0.0), vs.arm(0.0, False), vs.arm(0.0), vs.arm(0.0),
                vs.set_mode(Mode.GUIDED, 0.0), vs.set_mode(Mode.GUIDED, 0.0)]
    assert [e.cause for e in vs.check(3.01)] == ["companion_heartbeat_lost"]
    outcomes += [vs.set_mode(Mode.GUIDED, 4.0), vs.set_mode(7, 4.0)]
    vs.on_companion_heartbeat(5.0)
    outcomes += [vs.arm(5.0), vs.set_mode(Mode.GUIDED, 5.0)]
    t = 5.0 + 1.5 * timeout_s
    vs.on_companion_heartbeat(t)
    assert [e.cause for e in vs.check(t)] == ["setpoint_timeout"]
    outcomes += [vs.set_mode(Mode.HOLD, t), vs.arm(t), vs.disarm(t), vs.disarm(t)]
    assert set(kinds(vs)) == {"armed", "disarmed", "mode", "failsafe", "failsafe_cleared",
                              "refused"}
    for text in [e.text for e in vs.events] + [o.text for o in outcomes]:
        assert_text(text)
    assert all(isinstance(o.result, Result) for o in outcomes)


def test_deterministic():
    def run():
        vs = guided()
        for k in range(30):
            vs.on_setpoint(0.1 * k)
            vs.check(0.1 * k)
        vs.check(5.0)
        vs.on_companion_heartbeat(6.0)
        vs.set_mode(Mode.GUIDED, 6.0)
        vs.check(7.5)
        return vs.events
    assert run() == run()
