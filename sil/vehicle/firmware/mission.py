"""The vehicle's stored mission and the MAVLink mission protocol's two directions,
as state only (the plant process sends and receives the messages).

Items are (lat_e7, lon_e7, alt_m) waypoints, in the order they were uploaded.
Upload (a companion or a GCS sends MISSION_COUNT, the vehicle asks for every item in
order, then acknowledges): one upload at a time; an item out of order is asked for
again; an upload silent for ``timeout_s`` is abandoned and the old mission kept.
Download needs no state: any item can be asked for at any time.
"""
from __future__ import annotations

from typing import NamedTuple

MAX_ITEMS = 1000

Item = tuple[int, int, float]


class Reply(NamedTuple):
    kind: str        # "request" (ask for item ``seq``) | "ack" (end, with ``result``)
    seq: int = 0
    result: str = "" # "accepted" | "no_space" | "invalid_sequence" | "error"


class _Upload(NamedTuple):
    source: str
    count: int
    items: tuple
    last_s: float


class MissionStore:
    def __init__(self, timeout_s: float = 5.0):
        self.items: list[Item] = []
        self.timeout_s = timeout_s
        self._upload: _Upload | None = None

    def begin_upload(self, count: int, source: str, t_s: float) -> Reply:
        if not 0 <= count <= MAX_ITEMS:
            return Reply("ack", result="no_space")
        if count == 0:
            self.items, self._upload = [], None
            return Reply("ack", result="accepted")
        self._upload = _Upload(source, count, (), t_s)
        return Reply("request", 0)

    def upload_item(self, seq: int, item: Item, source: str, t_s: float) -> Reply | None:
        """One uploaded item; None if no upload from ``source`` is under way."""
        up = self._upload
        if up is None or up.source != source:
            return None
        if seq != len(up.items):
            return Reply("request", len(up.items))   # out of order: ask again
        items = up.items + (item,)
        if len(items) == up.count:
            self.items, self._upload = list(items), None
            return Reply("ack", result="accepted")
        self._upload = up._replace(items=items, last_s=t_s)
        return Reply("request", len(items))

    def expire(self, t_s: float) -> str | None:
        """Abandon an upload silent for timeout_s; returns its source if one was."""
        up = self._upload
        if up is not None and t_s - up.last_s > self.timeout_s:
            self._upload = None
            return up.source
        return None

    def uploading(self, source: str) -> bool:
        return self._upload is not None and self._upload.source == source

    def abort(self, source: str) -> None:
        """Give up ``source``'s upload (a bad item); the stored mission stays."""
        if self.uploading(source):
            self._upload = None

    def clear(self) -> None:
        self.items, self._upload = [], None

    def item(self, seq: int) -> Item | None:
        return self.items[seq] if 0 <= seq < len(self.items) else None
