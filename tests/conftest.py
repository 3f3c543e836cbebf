"""Shared fixtures: the paper scenarios, run once per session in one process."""
from __future__ import annotations

import os
import signal
import sys
from pathlib import Path

import pytest

# A test run started in the background of a non-interactive shell (``pytest &``)
# inherits SIGINT ignored, and so would every cpf process the tests start: the Ctrl-C
# tests need Python's default handling, which a user's terminal gives.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "configs" / "paper"


def run_paper(name: str, seed: int, *extra: str):
    """Simulate configs/paper/<name>.toml in process; return (metrics, recorder)."""
    from runtime.config import load_scenario
    from sil.runner.inprocess import simulate
    from sil.results.outputs import analyse

    loaded = load_scenario(PAPER / f"{name}.toml", [f"run.seed={seed}", *extra])
    result = simulate(loaded)
    _, metrics = analyse(loaded, result.recorder, mode="inprocess",
                            wall_time_s=result.wall_time_s, sim_time_s=result.sim_time_s,
                            saturated_steps=result.saturated_steps,
                            plant_steps=result.plant_steps)
    return metrics, result


@pytest.fixture(scope="session")
def paper_runs():
    """metrics of the four paper scenarios for seeds 1-3 (about 10 s in all)."""
    names = ("strategy1-event", "strategy2-event", "strategy2-continuous",
             "strategy2-periodic")
    return {(n, s): run_paper(n, s)[0] for n in names for s in (1, 2, 3)}


def deliver_due(flight: list, t_us: int, coordinators: dict, t: float):
    """Hand the coordinators every message of ``flight`` due by ``t_us``, in order.
    ``flight`` holds (due_us, order, kind "state" | "ack", src, dst, fields); returns
    (what is still in flight, STATE messages delivered, ACKs delivered)."""
    due = sorted(m for m in flight if m[0] <= t_us)
    states = acks = 0
    for _, _, kind, src, dst, f in due:
        if kind == "state":
            coordinators[dst].receive_state(src, f[0], f[1], f[2], t)
            states += 1
        else:
            coordinators[dst].receive_ack(src, f[0], t, f[1])
            acks += 1
    return [m for m in flight if m[0] > t_us], states, acks


# ---- kinds of tests: unit / multiprocess, and realtime ------------------------------------
# Every collected test gets exactly one of ``unit`` or ``multiprocess``, and ``realtime`` on
# top when it runs on the wall clock (markers registered in pyproject.toml):
#   unit          the fast set: in this process, starts no process and no network session,
#                 under ~1 s on an idle machine (a parametrized test: all its cases together);
#                 in-process runs of short scenarios and loopback UDP sockets of this
#                 process included;
#   multiprocess  the rest: starts a process or a session (cpf subprocesses, lockstep and
#                 realtime runs, forked nodes, Zenoh sessions, MAVProxy, a Dask cluster), or
#                 runs full-length scenarios in process for seconds (the "slow" entries);
#   realtime      its outcome depends on the wall clock: realtime-mode runs, elapsed-time
#                 bounds, connect/failsafe/grace timeouts that must expire.
# The rule (kind_of): TESTS[(file, test)] if listed, else ``multiprocess`` if the test uses
# a fixture of NOT_UNIT_FIXTURES, else FILES[file]. A test file in neither table fails the
# collection (a new file must be classified here); tests/test_markers.py checks the tables
# against the files, and a unit test that starts a process fails (_unit_starts_nothing).
UNIT, MULTI = "unit", "multiprocess"
FILES = {
    # pure laws, codecs, configuration, in-process intakes and short in-process runs
    "test_acoustic_medium.py": UNIT, "test_acoustic_config.py": UNIT,
    "test_config.py": UNIT, "test_coordination.py": UNIT,
    "test_coordinator.py": UNIT, "test_determinism.py": UNIT, "test_dynamics.py": UNIT,
    "test_epsilon_tradeoff.py": UNIT, "test_estimator_table.py": UNIT,
    "test_estimators.py": UNIT, "test_firmware_guard.py": UNIT,
    "test_firmware_params.py": UNIT, "test_firmware_state.py": UNIT,
    "test_fleet_tool.py": UNIT, "test_hostile_files.py": UNIT, "test_impairments.py": UNIT,
    "test_inner_loop.py": UNIT, "test_kalman_observer.py": UNIT, "test_layering.py": UNIT,
    "test_link_protocol.py": UNIT, "test_lockstep_clock.py": UNIT, "test_markers.py": UNIT,
    "test_mavlink_signing.py": UNIT, "test_mavlink_wire.py": UNIT, "test_messages.py": UNIT,
    "test_observer.py": UNIT, "test_outer_loop.py": UNIT,
    "test_path_config.py": UNIT, "test_path_shapes.py": UNIT, "test_paths.py": UNIT,
    "test_plausibility.py": UNIT, "test_mission_time.py": UNIT, "test_statustext.py": UNIT, "test_realtime_priority.py": UNIT,
    "test_repo_standalone.py": UNIT, "test_run_end.py": UNIT,
    "test_vehicle_hostile.py": UNIT, "test_node_life_cycle.py": UNIT,
    "test_vehicle_identity.py": UNIT,     # identity, encodings, mode commands: in process
    "test_gcs_identities.py": UNIT,       # gcs_system_ids: config, loopback sockets
    "test_mission_service.py": UNIT,      # the mission as ArduPilot serves it, in process
    "test_parameter_declaration.py": UNIT, "test_profiles.py": UNIT,
    "test_link_failures.py": UNIT,
    "test_router_senders.py": UNIT,       # the router's sender threads, fake links
    "test_ground_speed_loop.py": UNIT,    # the SIL ArduPilot face's speed loop, in process
    "test_station_keeping.py": UNIT,
    "test_surge_model.py": UNIT,          # the observer without a water-speed sensor
    "test_identify_surge.py": UNIT,       # tools/identify_surge.py on synthetic tlogs
    "test_keys.py": UNIT,                 # cpf keys in process; its router test is listed in TESTS
    "test_collect_inputs.py": UNIT,       # cpf collect of node directories made in process
    "test_acoustic_physics.py": UNIT,     # acoustic link physics and modem profiles: pure
    "test_acoustic_study.py": UNIT,       # tools/acoustic_study.py; its --quick grid in TESTS
    # mostly in process; the tests below that start a process are listed in TESTS
    "test_cli.py": UNIT, "test_mavlink_link.py": UNIT, "test_overlay.py": UNIT,
    "test_plots.py": UNIT, "test_run_recording.py": UNIT, "test_sweep.py": UNIT,
    # slow, in process (no process started)
    "test_fuzz_intake.py": MULTI,         # Hypothesis, 300 examples per intake, ~5 s
    "test_comms_claims.py": MULTI,        # five 520 s runs, ~5 s
    "test_paper_claims.py": MULTI,        # paper_runs: twelve 520 s runs, ~12 s
    "test_acoustic_claims.py": MULTI,     # six 520 s runs over acoustic TDMA, ~10 s
    # processes and sessions; the few that open none are listed in TESTS
    "test_ardupilot_profile.py": MULTI,   # realtime runs of stock-boat faces, a GCS
    "test_mavproxy.py": MULTI,            # MAVProxy against a realtime run
    "test_mavsdk.py": MULTI,              # MAVSDK against realtime runs, one per face
    "test_multiprocess.py": MULTI,        # lockstep/realtime runs, standalone nodes
    "test_collect_field.py": MULTI,       # standalone nodes in lockstep, then cpf collect
    "test_hostile_measurements.py": MULTI,  # in-process and lockstep runs with forged samples
    "test_stop_any_instant.py": MULTI,    # nodes and cpf run stopped during their start-up
    "test_spawn.py": MULTI,               # forked node processes
    "test_sweep_dask.py": MULTI,          # a Dask scheduler and two workers
    "test_vehicle_failsafe.py": MULTI,    # lockstep runs under fire, a realtime run
    "test_vehicle_gcs.py": MULTI,         # realtime runs with a GCS
    "test_zenoh_auth.py": MULTI,          # Zenoh sessions with credentials
    "test_zenoh_bus.py": MULTI,           # Zenoh sessions
    "test_identity.py": MULTI,            # Zenoh sessions bound to their ids, a router process
    "test_rejoin.py": MULTI,              # a realtime fleet of standalone nodes, one restarted
    "test_mavproxy_bridge.py": MULTI,     # MAVProxy bridging a stock face, realtime
    "test_netns_fleet.py": MULTI,         # a fleet across network namespaces, real time
    "test_under_load.py": MULTI,          # tools/under_load.py: busy processes, a command
}
TESTS = {
    ("test_cli.py", "test_help_explains"): MULTI,                       # python -m cpf.cli
    ("test_mavlink_link.py", "test_udp_exchange_setpoint_and_measurement"): MULTI,  # mavutil reader
    ("test_mavlink_link.py", "test_tlog_readable_by_pymavlink"): MULTI,             # mavutil reader
    ("test_mavlink_link.py", "test_tlog_survives_sigterm_after_close"): MULTI,      # a writer process
    ("test_overlay.py", "test_overlay_help_explains"): MULTI,           # python -m cpf.cli
    ("test_plots.py", "test_import_does_not_load_matplotlib"): MULTI,   # a fresh interpreter
    ("test_run_recording.py", "test_killed_cpf_run_leaves_rows_and_says_it_was_running"): MULTI,
    ("test_run_recording.py", "test_interrupted_inprocess_run_keeps_streamed_rows"): MULTI,
    ("test_sweep.py", "test_a_failed_run_is_recorded_and_does_not_stop_the_sweep"): MULTI,
    ("test_sweep.py", "test_ctrl_c_stops_every_run_keeps_finished_ones_and_writes_the_summary"): MULTI,
    ("test_sweep.py", "test_a_killed_sweep_leaves_no_run_behind"): MULTI,
    ("test_keys.py", "test_a_router_with_the_shore_bundle_lets_in_a_boat_and_logs_a_refused_session"): MULTI,
    # slow: in process, over ~1 s each here (a parametrized test: all its cases together)
    ("test_estimators.py", "test_anchor_on_a_star_converges_as_the_full_eq14"): MULTI,   # 6 x 600 s
    ("test_estimators.py", "test_coordination_converges_below_eps2"): MULTI,  # 27 x 600 s, ~5 s
    ("test_estimators.py", "test_link_ends_equal_under_any_broadcasts"): MULTI,  # 27 random runs
    ("test_kalman_observer.py", "test_current_estimate_converges_with_noise"): MULTI,  # ~4 s
    ("test_path_config.py", "test_example_runs_follow_their_paths"): MULTI,   # full-length runs
    ("test_epsilon_tradeoff.py", "test_tiny_grid_trades_messages_for_coordination_and_matches_budgets"): MULTI,
    ("test_fleet_tool.py", "test_a_fleet_of_254_vehicles_runs_and_255_is_refused"): MULTI,
    # the module's --quick grid (17 runs of 60 s and the figure, ~8 s) behind each of these
    ("test_acoustic_study.py", "test_quick_grid_has_every_point_and_a_figure"): MULTI,
    ("test_acoustic_study.py", "test_periodic_at_the_budget_sends_the_event_triggered_frames"): MULTI,
    ("test_acoustic_study.py", "test_every_slot_fills_every_tdma_slot_and_outspends_event_triggering"): MULTI,
    ("test_acoustic_study.py", "test_frame_error_grows_with_range_and_fails_past_the_one_percent_range"): MULTI,
    ("test_kalman_observer.py", "test_inprocess_paper_run_with_kalman"): MULTI,   # 520 s runs
    ("test_plots.py", "test_plot_run_writes_exactly_three"): MULTI,    # three PNGs, ~1.3 s
    ("test_run_recording.py", "test_ledger_streamed_in_batches_equals_the_sorted_whole"): MULTI,
    ("test_run_recording.py", "test_streamed_run_equals_in_memory_run_across_chunks"): MULTI,
    # in a file of processes, these start none
    ("test_spawn.py", "test_no_fork_while_another_thread_runs"): UNIT,  # asks, forks nothing
    ("test_sweep_dask.py", "test_malformed_scheduler_address_exits_2"): UNIT,   # parsed, never dialled
    ("test_zenoh_auth.py", "test_a_bad_credentials_file_is_a_clear_error_that_never_shows_a_password"): UNIT,
    ("test_zenoh_auth.py", "test_generated_credentials_are_private_and_never_overwritten"): UNIT,
    ("test_zenoh_bus.py", "test_config_router_and_client_keys"): UNIT,  # a Config, no session
    ("test_zenoh_bus.py", "test_config_rejects_bad_arguments"): UNIT,
    ("test_zenoh_bus.py", "test_config_accepts_ipv6_and_hostnames"): UNIT,
    ("test_zenoh_bus.py", "test_keys_and_id_validation"): UNIT,         # refused before opening
    ("test_identity.py", "test_a_garbage_zid_file_is_a_clear_error_naming_it"): UNIT,
    ("test_identity.py", "test_a_node_with_a_garbage_zid_file_exits_2_before_any_session"): UNIT,
    ("test_identity.py", "test_a_node_without_its_zid_file_says_so"): UNIT,
}
# Fixtures that start processes or sessions, or are slow: every test using one is multiprocess.
NOT_UNIT_FIXTURES = {
    "paper_runs",       # conftest.py: twelve full paper runs in process, ~12 s (slow)
    "done_sweep",       # test_sweep.py: a cpf sweep, one cpf run subprocess per run
    "cluster",          # test_sweep_dask.py: dask scheduler and workers
    "realtime_run",     # test_vehicle_gcs.py: cpf run --mode realtime
    "mavsdk_run",       # test_mavsdk.py: cpf run --mode realtime and MAVSDK
    "links",            # test_zenoh_bus.py: Zenoh router and clients
    "star",             # test_zenoh_auth.py: an authenticating Zenoh router
    "bound_star",       # test_identity.py: the same, every client bound to its Zenoh id
}
# On the wall clock: whole files, and tests of files otherwise not.
REALTIME_FILES = {"test_under_load.py", "test_router_senders.py", "test_ardupilot_profile.py", "test_mavproxy.py", "test_mavsdk.py",
                  "test_vehicle_gcs.py", "test_rejoin.py", "test_mavproxy_bridge.py",
                  "test_netns_fleet.py"}
REALTIME_TESTS = {
    ("test_mavlink_link.py", "test_udp_exchange_setpoint_and_measurement"),  # a bounded empty wait
    ("test_multiprocess.py", "test_realtime_mode_runs_on_the_wall_clock"),
    ("test_multiprocess.py", "test_the_acoustic_medium_keeps_its_slots_in_real_time"),
    ("test_multiprocess.py", "test_sigterm_and_harness_death_under_cpu_load_leave_no_process"),
    ("test_multiprocess.py", "test_a_silent_vehicle_is_lost_its_neighbours_told_and_the_run_ends_naming_it"),
    ("test_multiprocess.py", "test_a_realtime_run_until_the_path_end_ends_cleanly"),
    ("test_multiprocess.py", "test_a_realtime_run_that_cannot_finish_ends_at_its_cap"),
    ("test_sweep_dask.py", "test_unreachable_scheduler_is_a_clear_error_and_runs_nothing"),
    ("test_vehicle_failsafe.py", "test_killed_autopilot_leaves_its_vehicle_in_hold"),
    ("test_zenoh_auth.py", "test_no_or_wrong_credentials_cannot_connect"),   # connect timeouts
    ("test_identity.py", "test_a_second_session_of_a_connected_vehicle_is_refused_and_it_goes_on_publishing"),
    ("test_identity.py", "test_a_stolen_bundle_speaks_for_its_vehicle_only_while_it_is_away"),
    ("test_identity.py", "test_a_vehicle_killed_and_started_again_is_let_in_at_once"),  # < 3 s
    ("test_identity.py", "test_a_silent_link_holds_its_zid_until_the_lease_expires"),   # a lease
    ("test_identity.py", "test_the_transport_managers_trace_names_a_refused_second_session"),
    ("test_keys.py", "test_a_router_with_the_shore_bundle_lets_in_a_boat_and_logs_a_refused_session"),
    ("test_zenoh_bus.py", "test_client_started_before_router_connects_when_it_comes_up"),
    ("test_zenoh_bus.py", "test_client_whose_router_never_comes_up_fails_in_bounded_time"),
    ("test_zenoh_bus.py", "test_close_is_idempotent_and_link_unusable_after"),
    ("test_zenoh_bus.py", "test_close_wakes_a_blocked_receive"),
}

# Start-up and stop races (``startup``, on top of the kind): CI runs them a second time
# beside a busy process on every core (tools/under_load.py, .ci/run), where they show.
STARTUP_FILES = {"test_stop_any_instant.py", "test_spawn.py"}
STARTUP_TESTS = {
    ("test_multiprocess.py", "test_lockstep_reproduces_inprocess_exactly"),   # bring-up, fences
    ("test_multiprocess.py", "test_killing_a_child_stops_the_rest_and_names_it"),
    ("test_multiprocess.py", "test_ctrl_c_stops_every_process"),
    ("test_multiprocess.py", "test_harness_death_takes_children_with_it"),
    ("test_multiprocess.py", "test_standalone_processes_find_each_other_from_the_config"),
    ("test_multiprocess.py", "test_realtime_mode_runs_on_the_wall_clock"),
    ("test_multiprocess.py", "test_a_taken_port_is_reported_not_stolen"),
    ("test_multiprocess.py", "test_sigterm_and_harness_death_under_cpu_load_leave_no_process"),
    ("test_multiprocess.py", "test_two_lockstep_runs_started_at_once_without_port_options_both_succeed"),
    ("test_zenoh_bus.py", "test_client_started_before_router_connects_when_it_comes_up"),
    ("test_run_recording.py", "test_killed_cpf_run_leaves_rows_and_says_it_was_running"),
}


def kind_of(file: str, name: str, fixtures) -> str:
    """unit or multiprocess for test ``name`` of tests/``file`` using ``fixtures``, by the
    rule above; a file in no table is a ``pytest.UsageError``."""
    if (file, name) in TESTS:
        return TESTS[(file, name)]
    if NOT_UNIT_FIXTURES.intersection(fixtures):
        return MULTI
    if file not in FILES:
        raise pytest.UsageError(
            f"tests/{file}: no kind (unit or multiprocess) for its tests: add it to FILES "
            f"(or its tests to TESTS) in tests/conftest.py")
    return FILES[file]


def pytest_collection_modifyitems(config, items):
    for item in items:
        file, name = item.path.name, item.originalname
        if any(m.name in (UNIT, MULTI) for m in item.iter_markers()):
            raise pytest.UsageError(f"{item.nodeid}: marks its own kind; kinds are given "
                                    f"in tests/conftest.py only")
        kind = kind_of(file, name, item.fixturenames)
        if kind == UNIT and NOT_UNIT_FIXTURES.intersection(item.fixturenames):
            raise pytest.UsageError(f"{item.nodeid}: listed as unit but uses "
                                    f"{sorted(NOT_UNIT_FIXTURES & set(item.fixturenames))}")
        item.add_marker(kind)
        if file in REALTIME_FILES or (file, name) in REALTIME_TESTS:
            item.add_marker("realtime")
        if file in STARTUP_FILES or (file, name) in STARTUP_TESTS:
            item.add_marker("startup")


_LIBRARY_HELPERS = {"fc-list", "fc-match"}     # matplotlib's font probing, not the test's


@pytest.fixture(autouse=True)
def _unit_starts_nothing(request, monkeypatch):
    """A unit test that starts a process (subprocess, fork) or opens a Zenoh session (zenoh
    imported already, as by comms.zenoh_bus) fails, naming what it started: it is a
    multiprocess test (see TESTS above)."""
    if request.node.get_closest_marker(UNIT) is None:
        yield
        return
    import subprocess

    def refuse(what):
        raise AssertionError(f"{request.node.nodeid} is marked unit but starts {what}: "
                             f"mark it multiprocess in tests/conftest.py")
    real_execute = subprocess.Popen._execute_child

    def execute_child(self, args, executable, *rest, **kw):
        argv = [args] if isinstance(args, (str, bytes)) else list(args)
        if Path(str(executable or argv[0])).name not in _LIBRARY_HELPERS:
            refuse(f"a subprocess {argv[:3]}")
        return real_execute(self, args, executable, *rest, **kw)
    monkeypatch.setattr(subprocess.Popen, "_execute_child", execute_child)
    monkeypatch.setattr(os, "fork", lambda: refuse("os.fork()"))
    for name in ("posix_spawn", "posix_spawnp"):
        if hasattr(os, name):
            monkeypatch.setattr(os, name, lambda *a, _n=name, **k: refuse(f"os.{_n}()"))
    zenoh = sys.modules.get("zenoh")
    if zenoh is not None:
        monkeypatch.setattr(zenoh, "open", lambda *a, **k: refuse("a Zenoh session"))
    yield


@pytest.fixture
def handlers():
    """A node command installs its stop handlers in this process: put them back."""
    saved = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    yield
    for s, h in saved.items():
        signal.signal(s, h)
