"""The delay protocols of Sec. 4.3 on one link's estimation block (vehicle i, neighbour j).

Both ends run the same eq. (14) block over the link {i, j}; a protocol decides when
each end resets the estimate of a gamma so the two copies stay equal although the
message takes an unknown time tau to cross (clocks are synchronized, so the
receiver computes tau from the time tag):

- ``handshake``: i sends (gamma_i, t_k); j replies "received" and updates its copy
  at T_j = t_k + 2 tau plus two control periods (its reply leaves at the next tick,
  and i reads it at the first tick after it arrives); i updates when the reply
  arrives, about t_k + 2 tau.
  Refinement (named deviation): the reply carries T_j, and i updates at
  max(T_j, arrival of the reply), so the two ends meet exactly whenever the way back
  is not slower than the way out; otherwise the residual error is the paper's
  tau-tilde. No reply within ``timeout_s``: the message counts as lost and the
  trigger may send again.
- ``tau_max``: j replies if the message arrived before t_k + tau_max and updates at
  exactly t_k + tau_max; i updates at t_k + tau_max if the reply came by then,
  otherwise it sends a new message with the current gamma at once. If j got the
  message but i missed the reply, only j updates (as the paper says).

An update applies the value sent at t_k advanced by the desired progress since
then, gamma_hat := gamma(t_k) + v_bar_d (t_update - t_k): both ends can compute it
and it removes the bias of a value that is tau old. Times are sim time [s].
Queries never change state (``send_due``); ``commit_send`` records.
"""
from __future__ import annotations

from dataclasses import dataclass, field

EPS_S = 1e-9
PROTOCOLS = ("handshake", "tau_max")


@dataclass(slots=True)
class Pending:
    seq: int
    gamma: float
    t_send: float
    acked: bool = False


@dataclass
class LinkProtocol:
    kind: str
    own: int
    neighbour: int
    block: object            # EstimatorBlock over (own, neighbour)
    speed_profile: object
    tau_max_s: float
    timeout_s: float
    reply_latency_s: float
    margin_s: float = 0.0    # handshake: guard time added to T_j for a slower way back
    pending: Pending | None = None
    resend: bool = False
    scheduled: list = field(default_factory=list)  # (t_apply, member, gamma, t_send)
    counts: dict = field(default_factory=lambda: {"late": 0, "stale_ack": 0,
                                                  "timeouts": 0, "resends": 0})

    def __post_init__(self):
        if self.kind not in PROTOCOLS:
            raise ValueError(f"delay protocol {self.kind!r} not one of {PROTOCOLS}")

    def _apply(self, member: int, gamma: float, t_send: float, t_apply: float) -> None:
        self.block.reset(member, gamma + self.speed_profile.speed(gamma) * (t_apply - t_send))

    def due_updates(self, t_now: float) -> None:
        """Apply what is due at t_now: scheduled updates, tau_max decisions, timeouts."""
        keep = []
        for item in self.scheduled:
            t_apply, member, gamma, t_send = item
            if t_apply <= t_now + EPS_S:
                self._apply(member, gamma, t_send, t_apply)
            else:
                keep.append(item)
        self.scheduled = keep
        p = self.pending
        if p is None:
            return
        if self.kind == "tau_max" and t_now + EPS_S >= p.t_send + self.tau_max_s:
            if p.acked:
                self._apply(self.own, p.gamma, p.t_send, p.t_send + self.tau_max_s)
            else:
                self.resend = True          # no reply in time: send the current gamma now
                self.counts["resends"] += 1
            self.pending = None
        elif self.kind == "handshake" and t_now + EPS_S >= p.t_send + self.timeout_s:
            self.pending = None
            self.counts["timeouts"] += 1

    def on_state(self, seq: int, t_send: float, gamma: float, t_now: float) -> float | None:
        """The neighbour's gamma arrived (processed at t_now). Returns the time this end
        will update (sent back in the "received" reply), or None: no reply."""
        tau = t_now - t_send
        if self.kind == "handshake":
            # the reply leaves one period later and is read up to one period late
            t_apply = t_now + 2.0 * self.reply_latency_s + tau + self.margin_s
        elif t_now + EPS_S < t_send + self.tau_max_s:
            t_apply = t_send + self.tau_max_s
        else:
            self.counts["late"] += 1         # after tau_max: the sender counts it lost
            return None
        self.scheduled.append((t_apply, self.neighbour, gamma, t_send))
        return t_apply

    def on_ack(self, ack_seq: int, t_now: float, t_update: float) -> None:
        """The reply to message ``ack_seq`` arrived; ``t_update``: when the other end updates."""
        p = self.pending
        if p is None or ack_seq != p.seq:
            self.counts["stale_ack"] += 1
            return
        if self.kind == "handshake":
            t_apply = t_update if t_now <= t_update + EPS_S else t_now
            self.scheduled.append((t_apply, self.own, p.gamma, p.t_send))
            self.due_updates(t_now)
            self.pending = None
        else:
            p.acked = True

    def idle(self) -> bool:
        """Nothing in flight: no message awaiting its reply, no update of this end's own
        estimate waiting."""
        return self.pending is None and not any(m == self.own for _, m, _, _ in self.scheduled)

    def send_due(self, gamma_own: float, epsilon2: float) -> bool:
        """Send on this link: a forced resend, or the trigger on an idle link."""
        if self.resend:
            return True
        return self.idle() and abs(gamma_own - self.block.estimate(self.own)) >= epsilon2

    def commit_send(self, seq: int, gamma_own: float, t_send: float) -> None:
        self.pending = Pending(seq, gamma_own, t_send)
        self.resend = False
