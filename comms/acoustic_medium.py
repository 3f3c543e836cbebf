"""The acoustic medium: every gamma message is a frame on a shared underwater channel
(docs/channel.md "Acoustic medium"; the physics in docs/acoustic.md).

Same interface as ``comms.channel.Channel`` (submit, release, next_due_us,
min_delay_us, the ledger), pure and deterministic: no clock, no I/O; every random
draw from a link's seeded ``numpy.random.Generator``. Times are integer microseconds
of sim time (the router's clock in real time); positions metres in the world frame.

A submission is one frame from the sender's modem (comms/acoustic_frames.py), with one
ledger record per recipient. Medium access:
- TDMA: slot j of the cycle ``order`` starts at j * slot_s (sim time from 0) and
  belongs to ``order[j mod n]``; a frame waits for its sender's next slot starting
  at or after its submission, one frame per slot;
- ALOHA: a frame starts at its submission if the modem is idle, else when the modem's
  last frame ends.
Waiting frames: a newer STATE replaces a waiting STATE with the same ``dst``; a newer
ACK replaces a waiting ACK to the same ``dst`` that answers an older message of the
same vehicle (the peer holds one message pending per link, the newest, so an answer
to an older one would be dropped as stale: autopilot/core/link_protocol.py). Nothing
else is replaced. The replacement takes the replaced frame's place (its start: every
frame of an encoding has one size); the replaced frame's records end ``dropped:replaced``.

Frame F (sender s, start t0, airtime A) reaches modem r during
[t0 + d(s, r)/c, t0 + d(s, r)/c + A], d from the true positions at submission; it is
delivered at the end. Its fate at a recipient is decided in ``release`` once that
reception has ended (with lookahead 0 every message stamped <= t_now has been
submitted then, so everything that can overlap it is known): ``dropped:half_duplex``
if r transmits during any of it; else the interference is every frame from a vehicle
other than r and s whose reception at r overlaps; ``capture = "sinr"``: an overlapped
frame whose in-band SINR is below ``capture_threshold_db`` (8 dB, ns-3 UAN's default
PER model) is ``dropped:collided``; otherwise success with probability 1 - FER(SINR), a
failure is ``dropped:collided`` with interference, ``dropped:snr`` without; ``capture = "none"``: any overlap is ``dropped:collided``,
else the SNR draw. One uniform draw per reception record, whatever its fate, from the
(src, dst) link's generator in reception order, so a link's stream depends only on
how many frames it has carried.
"""
from __future__ import annotations

import heapq
import math
from dataclasses import dataclass

from comms import acoustic_physics as phys
from comms.acoustic_accounting import Accounting
from comms.acoustic_frames import decode_frame, encode_frame, frame_bytes
from comms.channel import Channel
from comms.messages import ACK, STATE, decode, encode
from comms.modem_profiles import ModemProfile


@dataclass(frozen=True)
class AcousticSettings:
    """``[channel.acoustic]`` resolved (runtime/config_acoustic.py): the modem profile
    with its overrides applied; times [s], speeds [m/s]."""

    modem: ModemProfile
    mac: str = "tdma"                 # "tdma" | "aloha"
    order: tuple[int, ...] = ()       # TDMA slot owners of one cycle
    slot_s: float = 4.0
    guard_s: float = 1.0
    encoding: str = "compact"         # "compact" | "full"
    capture: str = "sinr"             # "sinr" | "none"
    spreading_k: float = 1.5
    shipping: float = 0.5
    wind_mps: float = 0.0
    sound_speed_mps: float = 1500.0
    capture_threshold_db: float = 8.0   # capture "sinr": an overlapped frame needs this SINR


@dataclass(slots=True, eq=False)
class Frame:
    sender: int
    number: int                       # the sender's frame count: (sender, number) is unique
    kind: int
    dst: int
    ack_sender: int
    ack_seq: int
    payload: bytes                    # what the recipients get: encode(decoded frame)
    records: list                     # LedgerRecord per recipient
    ranges: dict                      # vehicle id -> range [m] from the sender at submission
    start_us: int = 0

    def reception_us(self, receiver: int, airtime_us: int, speed_mps: float) -> tuple[int, int]:
        begin = self.start_us + round(1e6 * self.ranges.get(receiver, 0.0) / speed_mps)
        return begin, begin + airtime_us


class AcousticMedium(Channel):
    """``rngs[(src, dst)]``: each directed link's generator (comms/build.py);
    ``positions(t_s)`` -> {id: (x, y)} [m], every vehicle's true position."""

    def __init__(self, recipients: dict[int, tuple[int, ...]], vehicle_ids, rngs: dict,
                 settings: AcousticSettings, positions=None):
        super().__init__(recipients, {}, positions)
        self.ids = tuple(sorted(vehicle_ids))
        self.rngs = rngs
        self.cfg = settings
        m = settings.modem
        self.frame_bytes = frame_bytes(settings.encoding)
        self.airtime_us = round(1e6 * m.airtime_s(self.frame_bytes))
        self.noise_db = phys.band_noise_db(*m.band_khz(), settings.shipping, settings.wind_mps)
        self.order = settings.order or self.ids
        self.slot_us = round(1e6 * settings.slot_s)
        self.waiting: dict[int, list[Frame]] = {i: [] for i in self.ids}
        self.last_start_us: dict[int, int | None] = {i: None for i in self.ids}
        self.numbers = {i: 0 for i in self.ids}
        self.seq_seen: dict[int, int] = {}           # highest seq had from each sender
        self.on_air: list[Frame] = []                # frames that may still overlap a reception
        self.receptions: list[tuple] = []            # heap: (end_us, src, dst, number, frame, rec)
        self.released_us = -1
        self.acct = Accounting(self.ids)

    def min_delay_us(self) -> int:
        """0: a collision needs no lookahead. Fates are decided at the end of a reception,
        when every frame that can overlap it has been submitted (lockstep releases
        t_r only once every message stamped <= t_r is in)."""
        return 0

    # ---- submission ----------------------------------------------------------------

    def submit(self, sender: int, seq: int, kind: int, t_send_us: int, payload: bytes,
               t_ref_us: int | None = None, dst: int = 0) -> None:
        """One frame of ``payload`` (a wire gamma message) from ``sender``'s modem,
        queued at ``t_ref_us`` (the send stamp; real time: the router's clock)."""
        ref = t_send_us if t_ref_us is None else t_ref_us
        ref = max(ref, self.released_us)   # real time: never before what is decided
        t_send = t_send_us * 1e-6
        records = self._open_records(sender, seq, kind, t_send_us, dst)
        self._launch_until(sender, ref)
        if not records:
            return          # no recipient: the modem sends nothing
        msg = decode(payload)
        carried = decode_frame(encode_frame(msg, self.cfg.encoding), self.cfg.encoding,
                               lambda i: self.seq_seen.get(i, 0))
        self.seq_seen[sender] = max(self.seq_seen.get(sender, 0), carried.seq)
        self.numbers[sender] += 1
        frame = Frame(sender, self.numbers[sender], kind, dst, msg.ack_sender, msg.ack_seq,
                      encode(carried), records, self._ranges(sender, t_send))
        queue = self.waiting[sender]
        for k, old in enumerate(queue):
            if self._replaces(frame, old):
                frame.start_us = old.start_us
                queue[k] = frame
                for rec in old.records:
                    rec.fate = "dropped:replaced"
                    self._fates["dropped"] += 1
                    self.acct.lost(rec.dst, "replaced")
                self.acct.replaced(sender)
                return
        frame.start_us = self._first_start(sender, ref)
        self.last_start_us[sender] = frame.start_us
        queue.append(frame)

    @staticmethod
    def _replaces(new: Frame, old: Frame) -> bool:
        if new.kind != old.kind or new.dst != old.dst:
            return False
        if new.kind == STATE:
            return True
        return new.kind == ACK and new.ack_sender == old.ack_sender and new.ack_seq > old.ack_seq

    def _first_start(self, sender: int, ref_us: int) -> int:
        """The start of a new frame queued at ``ref_us`` behind the sender's others."""
        last = self.last_start_us[sender]
        if self.cfg.mac == "aloha":
            return ref_us if last is None else max(ref_us, last + self.airtime_us)
        earliest = ref_us if last is None else max(ref_us, last + 1)   # one frame per slot
        if sender not in self.order:
            raise ValueError(f"vehicle {sender} owns no TDMA slot (order {list(self.order)})")
        offset = self.order.index(sender) * self.slot_us
        cycle = len(self.order) * self.slot_us
        return offset + cycle * max(0, -(-(earliest - offset) // cycle))

    def _ranges(self, sender: int, t_send_s: float) -> dict[int, float]:
        """Range [m] from the sender to every other vehicle at ``t_send_s`` (a position
        not known yet, real time's start-up only, counts as range 0)."""
        if self.positions is None:
            return {}
        pos = self.positions(t_send_s)
        if sender not in pos:
            return {}
        xs, ys = pos[sender]
        return {i: math.hypot(x - xs, y - ys) for i, (x, y) in pos.items() if i != sender}

    # ---- the air -----------------------------------------------------------------------

    def _launch_until(self, sender: int, t_us: int) -> None:
        """Put on the air every waiting frame of ``sender`` starting at or before ``t_us``."""
        queue = self.waiting[sender]
        while queue and queue[0].start_us <= t_us:
            frame = queue.pop(0)
            self.on_air.append(frame)
            c = self.cfg.sound_speed_mps
            self.acct.transmitted(sender, frame.start_us, frame.start_us + self.airtime_us)
            for i in self.ids:
                if i != sender:
                    self.acct.heard(i, *frame.reception_us(i, self.airtime_us, c))
            for rec in frame.records:
                begin, end = frame.reception_us(rec.dst, self.airtime_us, c)
                rec.t_due = end * 1e-6
                heapq.heappush(self.receptions, (end, sender, rec.dst, frame.number, frame, rec))

    def next_due_us(self) -> int | None:
        """The next event: a frame's start or a reception's end."""
        starts = [q[0].start_us for q in self.waiting.values() if q]
        if self.receptions:
            starts.append(self.receptions[0][0])
        return min(starts, default=None)

    def release(self, t_now_us: int, t_deliver_s: float | None = None):
        """Decide every reception ended by ``t_now_us``, in (end, src, dst) order;
        returns ``[(dst, payload)]`` of those delivered (``t_deliver_s``: what the
        ledger records as delivery time; default the reception's end)."""
        for sender in self.ids:
            self._launch_until(sender, t_now_us)
        self.released_us = max(self.released_us, t_now_us)
        out = []
        while self.receptions and self.receptions[0][0] <= t_now_us:
            end, _, dst, _, frame, rec = heapq.heappop(self.receptions)
            reason = self._fate(frame, dst, end - self.airtime_us, end)
            if reason is None:
                rec.fate = "delivered"
                rec.t_deliver = end * 1e-6 if t_deliver_s is None else t_deliver_s
                self._fates["delivered"] += 1
                self.acct.delivered(dst)
                out.append((dst, frame.payload))
            else:
                rec.fate = f"dropped:{reason}"
                rec.t_due = math.nan
                self._fates["dropped"] += 1
                self.acct.lost(dst, reason)
        horizon = t_now_us - self.airtime_us   # undecided receptions start after this
        reach = self.airtime_us + round(1e6 * self._max_range() / self.cfg.sound_speed_mps)
        self.on_air = [f for f in self.on_air if f.start_us + reach >= horizon]
        return out

    def _max_range(self) -> float:
        return max((r for f in self.on_air for r in f.ranges.values()), default=0.0)

    def _fate(self, frame: Frame, receiver: int, begin: int, end: int) -> str | None:
        """None (delivered) or the drop reason of ``frame``'s reception [begin, end] at
        ``receiver``; draws the link's one uniform number."""
        draw = float(self.rngs[(frame.sender, receiver)].random())
        c, air = self.cfg.sound_speed_mps, self.airtime_us
        interferers = []
        for other in self.on_air:
            if other is frame:
                continue
            if other.sender == receiver:
                if other.start_us < end and other.start_us + air > begin:
                    return "half_duplex"
                continue
            if other.sender == frame.sender:
                continue   # a modem's own frames follow one another
            b, e = other.reception_us(receiver, air, c)
            if b < end and e > begin:
                interferers.append(other)
        if interferers and self.cfg.capture == "none":
            return "collided"
        signal = self._level_db(frame, receiver)
        noise = phys.db_to_power(self.noise_db) + sum(
            phys.db_to_power(self._level_db(f, receiver)) for f in interferers)
        sinr_db = signal - phys.power_to_db(noise)
        # an interferer of the same modem shares the band, the symbols and (FH-FSK) the
        # hopping pattern: the band's processing gain does not reject it as it does noise,
        # so an overlapped frame is captured only above the threshold
        if interferers and sinr_db < self.cfg.capture_threshold_db:
            return "collided"
        if draw < 1.0 - self.frame_error(sinr_db):
            return None
        return "collided" if interferers else "snr"

    def _level_db(self, frame: Frame, receiver: int) -> float:
        """Received level [dB re µPa] of ``frame`` at ``receiver``."""
        m = self.cfg.modem
        return phys.received_level_db(m.source_level_db, frame.ranges.get(receiver, 0.0),
                                      m.carrier_khz, self.cfg.spreading_k)

    def frame_error(self, sinr_db: float) -> float:
        """Probability [0, 1] that a frame received at ``sinr_db`` [dB] is lost."""
        m = self.cfg.modem
        ebn0 = phys.ebn0_db(sinr_db, 1e3 * m.bandwidth_khz, m.bit_rate_bps)
        return phys.frame_error_probability(phys.bit_error_rate(m.modulation, ebn0),
                                            8 * self.frame_bytes)

    def acoustic_summary(self, t_end_s: float) -> dict:
        """The ``acoustic`` block of metrics.json over [0, t_end_s] (comms/acoustic_accounting.py)."""
        m = self.cfg.modem
        head = {"modem": m.name, "mac": self.cfg.mac, "encoding": self.cfg.encoding,
                "capture": self.cfg.capture, "frame_bytes": self.frame_bytes,
                "frame_airtime_s": self.airtime_us * 1e-6}
        return dict(head, **self.acct.summary(round(t_end_s * 1e6), m))

