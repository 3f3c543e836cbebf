"""The flight controller's MAVLink services: commands, parameters, mission, streams.

Wiring only (docs/design.md section 3): typed requests from comms/mavlink_vehicle.py go
to the FlightController (sil/vehicle/flight_controller.py) and the mission store; every
answer is a packet for the link the request came on. Commands are
sil/vehicle/commands.py's (each done or refused), the mission protocol
sil/vehicle/mission_service.py's (as ArduPilot serves it: item 0 home). Events of the state machine
(arming, mode changes, failsafes, refusals) become STATUSTEXT on every link.

Every refusal is counted by kind and reason (``refusals``, metrics.json ``refusals``):
``commands`` (a COMMAND_LONG or SET_MODE answered other than ACCEPTED:
``<command>_<result>``, e.g. ``set_mode_denied``, or ``command_unsupported``),
``params`` (a PARAM_SET refused: ``set_<reason>`` of sil/vehicle/firmware/params.py;
a PARAM_REQUEST_READ of an unknown one: ``read_unknown``), ``mission`` (a MISSION_ACK
other than ACCEPTED, by its result), ``ftp`` (MAVLink FTP, not served: ``not_served``)
``named_values`` (a companion NAMED_VALUE_FLOAT not kept for the GCS) and ``texts``
(a companion STATUSTEXT over TEXTS_PER_S, not forwarded: ``rate``). The companion's
STATUSTEXTs go on to a ground station (as ArduPilot routes them).

Links are named: "companion" (the CPF autopilot) and "gcs" (a ground station).
"""
from __future__ import annotations

import math
from collections import Counter

from comms.mavlink_vehicle import (Command, FtpRequest, MissionRequest, NamedValue, ParamRequest,
                                   StreamRequest, Text, VehicleCodec, bytewise_int)
from comms.statustext import TextAssembler
from sil.vehicle.commands import COMMAND_NAMES, handle_command
from sil.vehicle.firmware.mission import MissionStore
from sil.vehicle.mission_service import serve_mission
from sil.vehicle.firmware.streams import MAX_RATE_HZ, StreamRates
from sil.vehicle.flight_controller import TELEMETRY_PARAMS, FlightController

MAX_NAMES = 16          # distinct NAMED_VALUE_FLOAT names kept for forwarding
_SEVERITY = {"failsafe": "critical", "refused": "warning", "failsafe_cleared": "notice"}
REFUSAL_KINDS = ("commands", "params", "mission", "ftp", "named_values", "texts")
TEXTS_PER_S = 5    # companion STATUSTEXTs forwarded to a GCS, at most, per second


class VehicleServer:
    """Answers requests; ``packets`` gathers what to send, per link, until taken."""

    def __init__(self, fc: FlightController, codecs: dict[str, VehicleCodec],
                 rates: dict[str, StreamRates], on_params=None, wall=None):
        """``wall()``: the wall clock [s], for the mission protocol's timeout (sim time
        stands still before a run starts, while a companion uploads)."""
        self.fc, self.codecs, self.rates = fc, codecs, rates
        self.mission = MissionStore()
        # the vehicle's home (lat_e7, lon_e7, AMSL alt [m]): mission item 0, as ArduPilot's
        # (sil/vehicle/telemetry.py ``home_global``; the plant sets it)
        self.home_global = lambda: (0, 0, 0.0)
        self.wall = wall if wall is not None else (lambda: 0.0)
        self.on_params = on_params          # called after an accepted PARAM_SET
        self.gate = None                    # an ArduPilot face (sil/vehicle/faces/ardupilot.py): refusals
        self.out: dict[str, list[bytes]] = {name: [] for name in codecs}
        self.requested: dict[str, list[str]] = {name: [] for name in codecs}  # one-shot messages
        self._announced = 0
        self.named_values: dict = {}   # the companion's newest NAMED_VALUE_FLOAT per name
        self.text_window = [-1.0, 0]   # companion texts: (start [s], count) of this second
        self.texts = TextAssembler()   # the companion's long texts, whole again
        self.refused_commands = 0           # the sum of refusals["commands"]
        self.refusals: dict[str, Counter[str]] = {kind: Counter() for kind in REFUSAL_KINDS}
        # sim time [s] of an accepted MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN (param1 2): the
        # plant's loop then ends (sil/vehicle/process.py); None while running
        self.shutdown_at: float | None = None

    # ---- what goes out ------------------------------------------------------------

    def take(self, link: str) -> list[bytes]:
        self.announce()
        out, self.out[link] = self.out[link], []
        return out

    def announce(self) -> None:
        """STATUSTEXT for every state-machine event not yet announced, on every link."""
        events = self.fc.state.events
        if len(events) == self._announced:   # the usual case, a few times a tick
            return
        for ev in events[self._announced:]:
            for name, codec in self.codecs.items():
                self.out[name].extend(codec.statustext(_SEVERITY.get(ev.kind, "info"), ev.text))
        self._announced = len(events)

    def say(self, link: str, severity: str, text: str) -> None:
        self.out[link].extend(self.codecs[link].statustext(severity, text))

    # ---- requests -----------------------------------------------------------------

    def handle(self, link: str, request, source: tuple[int, int], t_s: float) -> None:
        """One typed request from ``source`` (system, component) on ``link``."""
        if isinstance(request, Command):
            handle_command(self, link, request, source, t_s)   # sil/vehicle/commands.py
        elif isinstance(request, ParamRequest):
            self._param(link, request, source, t_s)
        elif isinstance(request, MissionRequest):
            serve_mission(self, link, request, source)   # sil/vehicle/mission_service.py
        elif isinstance(request, FtpRequest):
            self.refusals["ftp"]["not_served"] += 1
            self.out[link].append(self.codecs[link].ftp_nak(request, source))
        elif isinstance(request, NamedValue):
            if link == "companion" and "gcs" in self.codecs:   # kept only for a GCS
                self._named_value(request)
        elif isinstance(request, Text):   # the companion's news, for a person watching
            if link == "companion" and "gcs" in self.codecs:
                self._forward_text(request, t_s)
        elif isinstance(request, StreamRequest):
            for name in request.names:
                self.rates[link].set_rate(name, min(request.rate_hz, MAX_RATE_HZ))

    def _forward_text(self, text: Text, t_s: float) -> None:
        """At most TEXTS_PER_S a second of sim time go on to the GCS (a companion cannot
        flood it); the rest are counted."""
        if t_s - self.text_window[0] >= 1.0:
            self.text_window = [t_s, 0]
        if self.text_window[1] >= TEXTS_PER_S:
            self.refusals["texts"]["rate"] += 1
            return
        for whole in self.texts.feed("companion", text.text_id, text.chunk_seq, text.text):
            self.text_window[1] += 1
            self.say("gcs", text.severity, whole)

    def _named_value(self, value: NamedValue) -> None:
        if not math.isfinite(value.value):
            self.refusals["named_values"]["not_finite"] += 1
        elif value.name not in self.named_values and len(self.named_values) >= MAX_NAMES:
            self.refusals["named_values"]["too_many_names"] += 1
        else:
            self.named_values[value.name] = value    # the newest, for a GCS

    def ack(self, link: str, command: int, result: str, source, text: str = "") -> None:
        """COMMAND_ACK of ``command`` to ``source``; a refusal counted, ``text`` (its
        reason) said first, as ArduPilot orders them."""
        codec = self.codecs[link]
        if result != "accepted":
            self.refused_commands += 1
            self.refusals["commands"][f"{COMMAND_NAMES.get(command, 'command')}_{result}"] += 1
            if text:
                self.say(link, "warning", text)
        self.out[link].append(codec.command_ack(command, result, source))

    def _param(self, link: str, req: ParamRequest, source, t_s: float) -> None:
        table, codec = self.fc.params, self.codecs[link]
        if req.kind == "list":
            self.out[link] += [self._param_value(codec, n) for n in table.names()]
            return
        if req.kind == "read":
            name = req.name if req.index < 0 else (
                table.names()[req.index] if req.index < len(table) else None)
            if name is None or name not in table.names():
                self.refusals["params"]["read_unknown"] += 1
                return self.say(link, "warning", f"Param {req.name or req.index} unknown")
            self.out[link].append(self._param_value(codec, name))
            return
        result = table.set(req.name, req.value, t_s, f"{link}:{source[0]}/{source[1]}")
        if not result.ok:
            self.refusals["params"][f"set_{result.reason}"] += 1
            meant = bytewise_int(req.value) if result.reason == "not_whole" else None
            self.say(link, "warning", result.text if meant is None else   # a bytewise client's
                     f"{req.name}: {meant} sent bytewise; params are C-cast")
            if req.name in table.names():   # the GCS learns the value did not change
                self.out[link].append(self._param_value(codec, req.name))
            return
        self.fc.apply_params()
        if req.name in TELEMETRY_PARAMS and "gcs" in self.rates:   # the GCS link's defaults
            self.rates["gcs"].set_default(TELEMETRY_PARAMS[req.name], result.value)
        if self.on_params is not None:
            self.on_params()
        for name in self.codecs:   # every link sees the new value (as ArduPilot does)
            self.out[name].append(self._param_value(self.codecs[name], req.name))

    def _param_value(self, codec: VehicleCodec, name: str) -> bytes:
        table = self.fc.params
        return codec.param_value(name, table.get(name), table.spec(name).kind, len(table),
                                 table.index(name))
