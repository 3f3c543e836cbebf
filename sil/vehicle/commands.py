"""The flight controller's commands (COMMAND_LONG, COMMAND_INT, SET_MODE): every one
either happens or is refused, and its COMMAND_ACK says which (docs/ground-stations.md,
"Commands").

ACCEPTED only for what was done: after an accepted mode command the vehicle is in the
mode asked for (comms/mavlink_modes.py decodes every form of it); a mode it does not
have, a form it cannot read, bad arguments: DENIED, with a STATUSTEXT saying why
before the ACK (as ArduPilot orders them); a command it does not know: UNSUPPORTED.
Wiring only: the state machine (sil/vehicle/firmware/state.py) decides arming and
modes, ``server`` (sil/vehicle/server.py) holds the links' outboxes and counters.
"""
from __future__ import annotations

import math

from comms.mavlink_modes import MODE_COMMANDS, requested_mode
from comms.mavlink_vehicle import (CMD_ARM_DISARM, CMD_GET_HOME_POSITION,
                                   CMD_REQUEST_CAPABILITIES, CMD_REQUEST_MESSAGE,
                                   CMD_SET_MESSAGE_INTERVAL, CMD_SHUTDOWN, REQUESTABLE_IDS,
                                   STREAM_IDS, Command)
from sil.vehicle.firmware.state import Mode
from sil.vehicle.firmware.streams import MAX_RATE_HZ

COMMAND_NAMES = {   # a refused command's reason: <name>_<result>
    CMD_ARM_DISARM: "arm_disarm", CMD_SHUTDOWN: "shutdown",
    CMD_SET_MESSAGE_INTERVAL: "message_interval", CMD_REQUEST_MESSAGE: "request_message",
    CMD_REQUEST_CAPABILITIES: "request_message", CMD_GET_HOME_POSITION: "request_message",
    **{command: "set_mode" for command in MODE_COMMANDS}}
_ONE_SHOT = {CMD_REQUEST_CAPABILITIES: "AUTOPILOT_VERSION", CMD_GET_HOME_POSITION: "HOME_POSITION"}


def handle_command(server, link: str, cmd: Command, source, t_s: float) -> None:
    """Do ``cmd`` (from ``source`` on ``link`` at sim time ``t_s``) and acknowledge it."""
    p, state, ack = cmd.params, server.fc.state, server.ack
    if cmd.command == CMD_ARM_DISARM:
        if p[0] not in (0.0, 1.0):
            return ack(link, cmd.command, "denied", source, f"Arm: param1 {p[0]:g} not 0/1")
        why = server.gate.arm_refusal() if server.gate is not None and p[0] == 1.0 else None
        if why is not None:
            return ack(link, cmd.command, "failed", source, why)
        out = state.arm(t_s) if p[0] == 1.0 else state.disarm(t_s)
        return ack(link, cmd.command, out.result.value, source)
    if cmd.command in MODE_COMMANDS:
        return set_mode(server, link, cmd, source, t_s)
    if cmd.command == CMD_SHUTDOWN:   # param1: 1 reboot, 2 shut down, 3 bootloader
        if p[0] != 2.0:
            return ack(link, cmd.command, "denied", source,
                       f"Reboot/shutdown: param1 {p[0]:g}: only 2 (shut down) served")
        if state.armed:   # as ArduPilot: never while armed
            return ack(link, cmd.command, "denied", source,
                       "Shutdown refused: vehicle armed (disarm first)")
        if server.shutdown_at is None:
            server.shutdown_at = t_s
            for name in server.codecs:
                server.say(name, "info", "Shutting down")
        return ack(link, cmd.command, "accepted", source)
    if cmd.command == CMD_SET_MESSAGE_INTERVAL:
        name = STREAM_IDS.get(int(p[0])) if math.isfinite(p[0]) else None
        if name is None or not math.isfinite(p[1]) or (p[1] != -1 and p[1] < 0):
            return ack(link, cmd.command, "denied", source, f"Interval: message {p[0]:g} not streamed")
        hz = 0.0 if p[1] == -1 else (-1.0 if p[1] == 0 else 1e6 / p[1])   # [us] -> [Hz]
        if hz > MAX_RATE_HZ:
            return ack(link, cmd.command, "denied", source, "Interval: faster than 50 Hz")
        server.rates[link].set_rate(name, hz)
        return ack(link, cmd.command, "accepted", source)
    if cmd.command in (CMD_REQUEST_MESSAGE, CMD_REQUEST_CAPABILITIES, CMD_GET_HOME_POSITION):
        name = _ONE_SHOT.get(cmd.command) or \
            (REQUESTABLE_IDS.get(int(p[0])) if math.isfinite(p[0]) else None)
        if name is None:
            return ack(link, cmd.command, "denied", source, f"Request: message {p[0]:g} unknown")
        ack(link, cmd.command, "accepted", source)
        server.requested[link].append(name)
        return None
    return ack(link, cmd.command, "unsupported", source, f"Command {cmd.command} unsupported")


def set_mode(server, link: str, cmd: Command, source, t_s: float) -> None:
    """A mode command in any form (comms/mavlink_modes.py): ACCEPTED once the vehicle is
    in the mode asked for, else DENIED (a mode it does not have, a form it cannot
    read) or the state machine's or the face's refusal, each with its reason."""
    name, why = requested_mode(server.codecs[link].vehicle_type, cmd.command, cmd.params)
    if name is None:
        return server.ack(link, cmd.command, "denied", source, why)
    why = server.gate.mode_refusal(name) if server.gate is not None else None
    if why is not None:
        return server.ack(link, cmd.command, "failed", source, why)
    # the state machine's refusal is one of its events: its STATUSTEXT goes on every link
    result = server.fc.state.set_mode(Mode[name], t_s).result.value
    if result == "accepted" and server.fc.state.mode.name != name:   # never ACK what is not so
        return server.ack(link, cmd.command, "failed", source, f"Mode {name} not entered")
    return server.ack(link, cmd.command, result, source)
