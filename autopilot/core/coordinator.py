"""State of one vehicle's coordinator between ticks: the estimation blocks of eq. (14).

Modes (``CoordinationParams.mode``):
- ``continuous``: eq. (13) with the neighbours' gammas received every tick.
- ``event``: eq. (15) on the estimates of eq. (14); broadcast when
  |gamma_i - gamma_hat_i| >= epsilon^2 in any of the vehicle's blocks (Sec. 4.2).
- ``periodic``: eq. (15) on the same estimates, reset by broadcasts every
  ``period_ticks`` (the baseline the paper's logic-based scheme is compared with).

Neighbour estimators (``estimator``, docs/design.md section 6; the maths, the
measurements and the choice are in docs/coordination-estimators.md):
- per-link blocks (Sec. 4.3: "as many independent estimation blocks as the number of
  its neighbors"): one block per neighbour j over (gamma_hat_i, gamma_hat_j), run by
  both ends with the same matrix (``coordination.link_block_rows``), which uses
  only what both ends know (the topology, both ends' resets, v_bar_d), so the two
  copies stay equal without any vehicle hearing a non-neighbour:
  - ``anchor`` (default): pure prediction gamma_hat_dot = v_bar_d from each
    vehicle's last broadcast (its anchor, the same in all its blocks), except the
    leaves of a star, whose row is their exact law (15). On a star (the paper's
    graph) the estimates are then exact and xi converges as with the full eq. (14);
    elsewhere it is ``nominal``.
  - ``nominal``: pure prediction for every vehicle.
  - ``per_link``: eq. (14) with the link's own Laplacian [[1,-1],[-1,1]] (the old
    default); each link settles on its own agreement, which leaves a dead zone of
    up to epsilon^2 in xi.
  - ``degree``: the link's Laplacian rows divided by the degrees (the real law's
    weights); the same dead zone.
  A vehicle sends on every link free to take a message when any of its blocks
  triggers (with the delay protocols, a link awaiting a reply is not free).
- ``fleet``: one block over the whole fleet with the full L, as eq. (14) writes it;
  every copy must see every reset, so broadcasts must reach every vehicle (the
  control law still uses only neighbours' estimates).

Queries never change state: ``broadcast_due`` answers, ``commit_broadcast`` records.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from autopilot.core.coordination import (LINK_BLOCKS, correction_speed, estimator_rates,
                                         link_block_rows, should_broadcast, sparse_rows)
from autopilot.core.link_protocol import LinkProtocol

MODES = ("continuous", "event", "periodic")
ESTIMATORS = LINK_BLOCKS + ("fleet",)   # the first is the default


@dataclass(frozen=True, slots=True)
class CoordinationParams:
    mode: str
    k_xi: float          # [1/s]
    epsilon2: float      # trigger threshold epsilon^2 [m]
    estimator: str = ESTIMATORS[0]
    period_ticks: int = 1  # periodic mode: broadcast every this many control ticks
    protocol: str = "none"           # Sec. 4.3: none | handshake | tau_max
    tau_max_s: float = 5.0
    handshake_timeout_s: float = 10.0
    reply_latency_s: float = 0.1     # a reply leaves one control period after receipt
    handshake_margin_s: float = 0.0  # guard time for a reply slower than its message

    def __post_init__(self):
        if self.mode not in MODES or self.estimator not in ESTIMATORS:
            raise ValueError(f"mode {self.mode!r} / estimator {self.estimator!r}")
        if self.protocol != "none" and (self.mode != "event" or self.estimator not in LINK_BLOCKS):
            raise ValueError("delay protocols need event mode and per-link estimators")


class EstimatorBlock:
    """Estimates gamma_hat of ``members`` with eq. (14) on the block's own Laplacian."""

    def __init__(self, members: Sequence[int], laplacian_rows: Sequence[Sequence[float]],
                 gamma0: dict[int, float]):
        self.members = tuple(members)
        self.rows = sparse_rows(laplacian_rows)
        self.index = {m: k for k, m in enumerate(self.members)}
        self.gamma_hat = [float(gamma0[m]) for m in self.members]

    def estimate(self, vehicle: int) -> float:
        return self.gamma_hat[self.index[vehicle]]

    def reset(self, vehicle: int, gamma: float) -> None:
        """gamma_hat_i(t_k) = gamma_i(t_k) on a broadcast (Sec. 4.2)."""
        self.gamma_hat[self.index[vehicle]] = gamma

    def advance(self, speed_profile, k_xi: float, dt: float) -> None:
        """Eq. (14) over dt [s], forward Euler."""
        g = self.gamma_hat
        rates = estimator_rates(g, self.rows, [speed_profile.speed(x) for x in g], k_xi)
        self.gamma_hat = [x + dt * d for x, d in zip(g, rates)]


def _block_laplacian(members: Sequence[int], neighbours_of: dict[int, Sequence[int]]):
    """Rows of D^-1 (D - A) restricted to the graph over ``members``."""
    rows = []
    for a in members:
        nb = [b for b in neighbours_of[a] if b in members]
        rows.append([1.0 if b == a else (-1.0 / len(nb) if b in nb else 0.0) for b in members])
    return rows


class Coordinator:
    """Vehicle ``own``'s view of its neighbours' gammas and its broadcast logic."""

    def __init__(self, own: int, neighbours_of: dict[int, Sequence[int]],
                 params: CoordinationParams, speed_profile, gamma0: dict[int, float]):
        self.own = own
        self.neighbours = tuple(sorted(neighbours_of[own]))
        self.params = params
        self.speed_profile = speed_profile
        self.latest = {j: float(gamma0[j]) for j in self.neighbours}  # continuous mode
        if params.estimator == "fleet":
            ids = sorted(neighbours_of)
            fleet = EstimatorBlock(ids, _block_laplacian(ids, neighbours_of), gamma0)
            self.blocks = {j: fleet for j in self.neighbours}
        else:
            self.blocks = {j: EstimatorBlock((own, j), link_block_rows(params.estimator, own, j,
                                                                        neighbours_of), gamma0)
                           for j in self.neighbours}
        self._unique_blocks = list({id(b): b for b in self.blocks.values()}.values())
        self.protocols = {} if params.protocol == "none" else {
            j: LinkProtocol(params.protocol, own, j, self.blocks[j], speed_profile,
                            params.tau_max_s, params.handshake_timeout_s, params.reply_latency_s,
                            params.handshake_margin_s)
            for j in self.neighbours}
        self._replies: list[tuple[int, int, float]] = []
        self.lost: set[int] = set()   # neighbours the router declared silent
        self.owed: set[int] = set()   # neighbours owed this vehicle's gamma (rejoined)

    def lose(self, neighbour: int) -> None:
        """A neighbour went silent: eq. (15) goes on over the others (with none left,
        v_tilde_d = 0: the target follows v_bar_d alone). It rejoins with its next gamma."""
        if neighbour in self.neighbours:
            self.lost.add(neighbour)

    def rejoined(self, neighbour: int) -> None:
        """A neighbour restarted or came back after a loss: what it knew of this vehicle
        is gone, so this vehicle owes it its gamma (sent with the next tick, trigger or
        not)."""
        if neighbour in self.neighbours:
            self.owed.add(neighbour)

    def resume(self, gamma_own: float) -> None:
        """This vehicle restarted mid-run at ``gamma_own``: its own estimate restarts
        there in every block; its neighbours' estimates are unknown until each is heard
        (coordinating without them meanwhile, as with a lost one), and each is owed
        this vehicle's gamma at once."""
        for block in self._unique_blocks:
            block.reset(self.own, gamma_own)
        self.lost.update(self.neighbours)
        self.owed.update(self.neighbours)

    def hears(self, sender: int) -> bool:
        """Whether a gamma from ``sender`` is used (fleet blocks use every vehicle's)."""
        return sender != self.own and any(sender in b.index for b in self._unique_blocks)

    def on_gamma(self, sender: int, gamma: float) -> None:
        """A neighbour's broadcast gamma arrived (delay protocol ``none``: use it now)."""
        self.lost.discard(sender)   # heard again: it rejoins
        if sender in self.latest:
            self.latest[sender] = gamma
        for block in self._unique_blocks:
            if sender in block.index:
                block.reset(sender, gamma)

    def neighbour_values(self) -> list[float]:
        live = [j for j in self.neighbours if j not in self.lost]
        if self.params.mode == "continuous":
            return [self.latest[j] for j in live]
        return [self.blocks[j].estimate(j) for j in live]

    def correction(self, gamma_own: float) -> float:
        """v_tilde_d of eq. (13) (continuous) or eq. (15) (on estimates) [m/s]; 0 with
        every neighbour lost."""
        values = self.neighbour_values()
        return correction_speed(gamma_own, values, self.params.k_xi) if values else 0.0

    def advance(self, dt: float) -> None:
        if self.params.mode != "continuous":
            for block in self._unique_blocks:
                block.advance(self.speed_profile, self.params.k_xi, dt)

    def own_estimate_error(self, gamma_own: float) -> float:
        """max over blocks of |gamma_i - gamma_hat_i| [m]."""
        return max(abs(gamma_own - b.estimate(self.own)) for b in self._unique_blocks)

    def broadcast_due(self, gamma_own: float, tick: int) -> bool:
        mode = self.params.mode
        if mode == "continuous":
            return True
        if mode == "periodic":
            return tick % self.params.period_ticks == 0
        return any(should_broadcast(gamma_own, b.estimate(self.own), self.params.epsilon2)
                   for b in self._unique_blocks)

    def commit_broadcast(self, gamma_own: float) -> None:
        """The vehicle sent gamma_own: its own estimate in every block resets to it."""
        for block in self._unique_blocks:
            block.reset(self.own, gamma_own)

    # ---- the general tick interface (every protocol) ----------------------------

    def apply_due(self, t_now: float) -> None:
        """Updates the delay protocols scheduled for t_now (nothing for ``none``)."""
        for p in self.protocols.values():
            p.due_updates(t_now)

    def receive_state(self, sender: int, seq: int, t_send: float, gamma: float,
                      t_now: float) -> None:
        self.lost.discard(sender)
        if sender not in self.protocols:
            self.on_gamma(sender, gamma)        # protocol none: use it on receipt
            return
        t_update = self.protocols[sender].on_state(seq, t_send, gamma, t_now)
        if t_update is not None:
            self._replies.append((sender, seq, t_update))

    def receive_ack(self, sender: int, ack_seq: int, t_now: float, t_update: float) -> None:
        if sender in self.protocols:
            self.protocols[sender].on_ack(ack_seq, t_now, t_update)

    def sends_due(self, gamma_own: float, tick: int) -> list[int]:
        """Destinations to send gamma to now: [0] (every neighbour) or neighbour ids; a
        neighbour owed it (``rejoined``) gets it whatever the trigger says."""
        if not self.protocols:
            return [0] if self.owed or self.broadcast_due(gamma_own, tick) else []
        due = [j for j, p in self.protocols.items()
               if j in self.owed or p.send_due(gamma_own, self.params.epsilon2)]
        # as with protocol none, a trigger on one link sends on every link free to take
        # it: the vehicle's own estimate then restarts from the same gamma in all its
        # blocks (the common anchor the ``anchor`` estimator relies on)
        return [j for j, p in self.protocols.items() if j in due or p.idle()] if due else []

    def commit_sends(self, sends: list[tuple[int, int]], gamma_own: float, t_send: float) -> None:
        """Record the messages sent: [(dst, seq)]."""
        self.owed.difference_update([j for j, _ in sends] if self.protocols else self.neighbours)
        if not self.protocols:
            self.commit_broadcast(gamma_own)
            return
        for dst, seq in sends:
            self.protocols[dst].commit_send(seq, gamma_own, t_send)

    def take_replies(self) -> list[tuple[int, int, float]]:
        """The "received" replies owed: [(dst, acked seq, when this end updates [s])]."""
        out, self._replies = self._replies, []
        return out

    def block_estimates(self) -> list[tuple[int, float, float]]:
        """[(neighbour, gamma_hat_own, gamma_hat_neighbour)] of each link's block."""
        return [(j, self.blocks[j].estimate(self.own), self.blocks[j].estimate(j))
                for j in self.neighbours]
