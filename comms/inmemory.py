"""In-memory gamma bus for in-process runs: the lockstep router's semantics, no sockets.

Messages sent during tick k (stamped t_k+1) go into the same ``Channel`` the router
process uses; ``release(t_k+1)``, called once every vehicle has finished tick k,
hands the copies due by then to their recipients for tick k+1 (docs/design.md
section 5). Every message goes through the wire codec, so in-process and
multi-process runs see the same bytes.
"""
from __future__ import annotations

from comms.channel import Channel
from comms.messages import GammaMessage, InboxFilter, encode


class InMemoryBus:
    def __init__(self, channel: Channel, gamma0: dict[int, float] | None = None,
                 max_gamma_rate: float = float("inf")):
        self.channel = channel
        ids = list(channel.recipients)
        self.filters = {i: InboxFilter(i, [j for j in ids if j != i], gamma0, max_gamma_rate)
                        for i in ids}
        self._inbox: dict[int, list[GammaMessage]] = {i: [] for i in ids}

    def send(self, msg: GammaMessage) -> None:
        self.channel.submit(msg.sender, msg.seq, msg.kind, round(msg.t_send * 1e6), encode(msg),
                            dst=msg.dst)

    def release(self, t_now_us: int) -> None:
        for dst, payload in self.channel.release(t_now_us):
            msg = self.filters[dst].accept_payload(payload, t_now_us * 1e-6)
            if msg is not None:
                self._inbox[dst].append(msg)

    def take(self, vehicle_id: int) -> list[GammaMessage]:
        box = self._inbox[vehicle_id]
        self._inbox[vehicle_id] = []
        return box

    def drops(self) -> dict[str, int]:
        total: dict[str, int] = {}
        for f in self.filters.values():
            for reason, count in f.dropped.items():
                total[reason] = total.get(reason, 0) + count
        return total
