"""The inter-vehicle gamma message (docs/design.md section 6): schema, codec and inbox filter.

Wire format, version 2, little endian, 36 bytes:
    magic 'G' (u8) | version (u8) | kind (u8) | pad (u8) | sender (u16) | dst (u16)
    | ack_sender (u16) | pad (u16) | seq (u32) | ack_seq (u32) | t_send [s, sim time] (f64)
    | gamma [m] (f64)
``dst`` 0 means every neighbour of the sender; otherwise that one vehicle (the
per-link messages of the Sec. 4.3 protocols). Version 1 (32 bytes, no dst) is
refused with reason ``version``.
``kind``:
- STATE carries a vehicle's gamma; ACK is the "received" reply of the Sec. 4.3
  delay protocols (ack_sender/ack_seq name the message it answers; its ``gamma``
  field carries the time [s] at which the replying end updates its estimate);
- READY (vehicle -> router, seq = k): in real time, "I am at tick k" (the router
  stops once every vehicle has reached the end); in lockstep, sent once at the start
  as the fence of comms/lockstep_clock.py (whose own READY / RELEASE marks travel on
  UDP, not here). RELEASE is reserved (schema v2 kept it): the router refuses it
  from vehicles and vehicles drop it. A real-time READY's ``ack_seq`` is 1 + the
  tick at which the sender's target reached the end of its path (0: not yet), so the
  router can end a run until the path end (docs/design.md section 5), and its ``gamma``
  the mission epoch the sender keeps time by (UNIX s; 0: none yet), so that a router
  started again picks the mission up;
- LOST (router only): vehicle ``sender`` has been silent (real time);
- STOP (router only, ``sender`` = ROUTER_ID = 0, never a vehicle's id): every target
  has reached the end of the path; the addressee stops after its tick (real time).
  The router refuses it on every ``tx`` key and the inbox filter drops one from any
  other sender (``stop_not_from_router``).

The mission time (real time; docs/deployment.md "Mission time"):
- HELLO (vehicle -> router): the sender has (re)started and asks for the mission
  time; repeated until a CLOCK answers;
- CLOCK (router only, ``sender`` ROUTER_ID, addressed): ``gamma`` carries the mission
  epoch, the UNIX time [s] of tick 0 (0: not decided yet, the router waits for the
  fleet), ``t_send`` the router's wall clock at sending [UNIX s],
  ``ack_seq`` the highest sequence number the router has had from the addressee (a
  restarted vehicle numbers on from it, so its neighbours do not drop its messages as
  duplicates); the inbox filter drops one from any other sender
  (``clock_not_from_router``);
- JOINED (router only, ``sender`` the vehicle, like LOST): vehicle ``sender`` has
  restarted or come back after a loss; what it knew of its neighbours is gone, so each
  neighbour owes it its gamma.
"""
from __future__ import annotations

import math
import struct
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass

SCHEMA_VERSION = 2
MAGIC = 0x47  # 'G'
STATE, ACK, READY, RELEASE = 0, 1, 2, 3
# LOST: from the router only (the access control lets nobody else put on rx/<i>):
# vehicle ``sender`` has been silent past run.vehicle_timeout_s (real time)
LOST = 4
# STOP: from the router only, sender ROUTER_ID (vehicle ids are 1..255): the run ends
STOP = 5
ROUTER_ID = 0
HELLO, CLOCK, JOINED = 6, 7, 8   # the mission time and rejoining (module docstring)
KINDS = (STATE, ACK, READY, RELEASE, LOST, STOP, HELLO, CLOCK, JOINED)
FROM_ROUTER = {STOP: "stop_not_from_router", CLOCK: "clock_not_from_router"}
_FORMAT = struct.Struct("<BBBBHHHHIIdd")
WIRE_SIZE = _FORMAT.size
MAX_ABS_GAMMA = 1e7  # [m]: far beyond any path; larger is garbage
MAX_EPOCH_S = 1e10   # a CLOCK's epoch [UNIX s]: year 2286; larger is garbage


class DecodeError(ValueError):
    """A payload that is not a valid gamma message; ``reason`` is a short counter key."""

    def __init__(self, reason: str, detail: str = ""):
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason


@dataclass(frozen=True, slots=True)
class GammaMessage:
    sender: int
    seq: int
    t_send: float        # sim time the value refers to [s]
    gamma: float         # path parameter [m]
    kind: int = STATE
    ack_sender: int = 0
    ack_seq: int = 0
    dst: int = 0         # 0: every neighbour


def encode(msg: GammaMessage) -> bytes:
    return _FORMAT.pack(MAGIC, SCHEMA_VERSION, msg.kind, 0, msg.sender, msg.dst, msg.ack_sender,
                        0, msg.seq, msg.ack_seq, msg.t_send, msg.gamma)


def decode(payload: bytes) -> GammaMessage:
    """Parse and range-check a payload; raise DecodeError(reason) on anything wrong."""
    if len(payload) >= 2 and payload[0] == MAGIC and payload[1] != SCHEMA_VERSION:
        raise DecodeError("version", f"schema {payload[1]}, this build reads {SCHEMA_VERSION}")
    if len(payload) != WIRE_SIZE:
        raise DecodeError("malformed", f"{len(payload)} bytes, expected {WIRE_SIZE}")
    magic, version, kind, _, sender, dst, ack_sender, _, seq, ack_seq, t_send, gamma = \
        _FORMAT.unpack(payload)
    if magic != MAGIC:
        raise DecodeError("malformed", f"magic 0x{magic:02x}")
    if kind not in KINDS:
        raise DecodeError("malformed", f"kind {kind}")
    if not (math.isfinite(t_send) and math.isfinite(gamma)):
        raise DecodeError("non_finite")
    # t_send: sim time, or a CLOCK's UNIX time; beyond MAX_EPOCH_S it is garbage (and
    # round(t_send * 1e6) downstream would overflow near the float's top)
    bad_gamma = not 0.0 <= gamma <= MAX_EPOCH_S if kind in (CLOCK, READY) \
        else abs(gamma) > MAX_ABS_GAMMA
    if not 0.0 <= t_send <= MAX_EPOCH_S or bad_gamma:
        raise DecodeError("out_of_range", f"gamma={gamma}, t_send={t_send}")
    return GammaMessage(sender, seq, t_send, gamma, kind, ack_sender, ack_seq, dst)


SEQ_SLACK = 100            # sequence numbers a sender may skip (lost messages) ...
SEQ_PER_S = 100.0          # ... plus this many per second since its last accepted one
FUTURE_MARGIN_S = 2.0      # a stamp this far past the receiver's clock is from the future
GAMMA_SLACK_M = 20.0       # gamma may move this much plus max_gamma_rate * dt between messages


class InboxFilter:
    """Drops (and counts by reason) what a vehicle must not act on.

    Reasons: the DecodeError reasons, ``unknown_sender``, ``own_message``,
    ``stop_not_from_router`` / ``clock_not_from_router`` (a STOP / CLOCK whose sender
    is not the router or that is addressed to another vehicle), ``future_stamp`` (t_send beyond the receiver's clock ``now_s`` + FUTURE_MARGIN_S;
    checked where there is a clock to check against: lockstep and in-process, and in
    real time the mission time, comms/mission_time.py), ``seq_jump``
    (further ahead of the sender's last accepted sequence number than lost messages
    explain), ``gamma_jump`` (a STATE gamma further from the sender's last accepted one,
    or from its known gamma(0), than max_gamma_rate allows), ``duplicate`` (same or
    older sequence number than the last accepted from that sender), ``stale`` (sent
    before the last accepted one). A dropped message changes no state, so a forged one
    cannot make later genuine messages look like duplicates.
    """

    def __init__(self, own_id: int, known_senders: Iterable[int],
                 gamma0: dict[int, float] | None = None, max_gamma_rate: float = math.inf):
        self.own_id = own_id
        self.known = frozenset(known_senders)
        self.dropped: Counter[str] = Counter()
        self.accepted = 0
        self._last: dict[tuple[int, int], tuple[int, float]] = {}
        # per sender: (seq, t_send) and (gamma, t_send) of the last accepted; all start at 0
        self._seq = {j: (0, 0.0) for j in self.known}
        self._gamma = {j: ((gamma0 or {}).get(j, 0.0), 0.0) for j in self.known}
        self.max_gamma_rate = max_gamma_rate

    def accept_payload(self, payload: bytes, now_s: float | None = None) -> GammaMessage | None:
        try:
            msg = decode(payload)
        except DecodeError as exc:
            self.dropped[exc.reason] += 1
            return None
        return msg if self.accept(msg, now_s) else None

    def accept(self, msg: GammaMessage, now_s: float | None = None) -> bool:
        if msg.kind in FROM_ROUTER:   # the router's alone; no per-sender state changes
            if msg.sender != ROUTER_ID or msg.dst != self.own_id:
                return self._drop(FROM_ROUTER[msg.kind])
            self.accepted += 1
            return True
        if msg.sender == self.own_id:
            return self._drop("own_message")
        if msg.sender not in self.known:
            return self._drop("unknown_sender")
        if now_s is not None and msg.t_send > now_s + FUTURE_MARGIN_S:
            return self._drop("future_stamp")
        seq0, t_seq = self._seq[msg.sender]
        if msg.seq > seq0 + SEQ_SLACK + SEQ_PER_S * max(0.0, msg.t_send - t_seq):
            return self._drop("seq_jump")
        if msg.kind == STATE:
            g0, t_g = self._gamma[msg.sender]
            if abs(msg.gamma - g0) > GAMMA_SLACK_M + self.max_gamma_rate * abs(msg.t_send - t_g):
                return self._drop("gamma_jump")
        key = (msg.sender, msg.kind)
        last = self._last.get(key)
        if last is not None:
            if msg.seq <= last[0]:
                return self._drop("duplicate")
            if msg.t_send < last[1]:
                return self._drop("stale")
        self._last[key] = (msg.seq, msg.t_send)
        if msg.seq > seq0:
            self._seq[msg.sender] = (msg.seq, msg.t_send)
        if msg.kind == STATE:
            self._gamma[msg.sender] = (msg.gamma, msg.t_send)
        self.accepted += 1
        return True

    def _drop(self, reason: str) -> bool:
        self.dropped[reason] += 1
        return False


# Ground truth a plant sends the router for distance-dependent delays (never to a
# vehicle): tick (u32), x North [m] (f64), y East [m] (f64).
_TRUTH = struct.Struct("<Idd")


def encode_truth(tick: int, x_m: float, y_m: float) -> bytes:
    return _TRUTH.pack(tick, x_m, y_m)


def decode_truth(payload: bytes) -> tuple[int, float, float]:
    if len(payload) != _TRUTH.size:
        raise DecodeError("malformed", f"truth sample of {len(payload)} bytes")
    tick, x, y = _TRUTH.unpack(payload)
    if not (math.isfinite(x) and math.isfinite(y)):
        raise DecodeError("non_finite")
    return tick, x, y
