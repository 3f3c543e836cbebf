"""In-memory gamma bus for in-process runs: the lockstep router's semantics, no sockets.

Messages sent during tick k (stamped t_k+1) go into the same ``Channel`` the router
process uses; ``release(t_k+1)``, called once every vehicle has finished tick k,
gives the payloads due by then, each with its recipient, for tick k+1 (docs/design.md
section 5); each recipient's intake decodes and screens them as a process does
(autopilot/step.py). Every message goes through the wire codec, so in-process and
multi-process runs see the same bytes.
"""
from __future__ import annotations

from comms.channel import Channel
from comms.messages import GammaMessage, encode


class InMemoryBus:
    def __init__(self, channel: Channel):
        self.channel = channel

    def send(self, msg: GammaMessage) -> None:
        self.channel.submit(msg.sender, msg.seq, msg.kind, round(msg.t_send * 1e6), encode(msg),
                            dst=msg.dst)

    def release(self, t_now_us: int) -> list[tuple[int, bytes]]:
        """(recipient, payload) of every copy due by ``t_now_us``, in release order."""
        return self.channel.release(t_now_us)
