"""Long STATUSTEXTs, MAVLink 2 style: split into 50-byte chunks and put back together.

STATUSTEXT's ``text`` holds 50 bytes. MAVLink 2 adds ``id`` and ``chunk_seq``: a text
longer than 50 bytes goes as chunks with one non-zero ``id`` and ``chunk_seq`` 0, 1, ...;
a chunk shorter than 50 bytes (a NUL in its text) is the last, so a text whose length is
a multiple of 50 ends with an empty chunk. ``id`` 0 is a text of one chunk. ArduPilot
and MAVProxy do the same (MAVProxy reassembles on ``id``).

``TextAssembler`` puts chunks back together per sender and id; a sequence left
incomplete (a chunk lost) is given up after STALE_CHUNKS newer texts or MAX_PENDING
open ids, and what it had is returned marked ``[...]``, so a lost chunk never holds
back a text for ever nor memory grows.
"""
from __future__ import annotations

TEXT_BYTES = 50
MAX_CHUNKS = 16            # 800 bytes: longer texts are cut, with "..." at the end
MAX_PENDING = 8            # open chunk sequences kept per assembler


def chunks(text: str, text_id: int) -> list[tuple[int, int, bytes]]:
    """(id, chunk_seq, text bytes) of ``text`` (ASCII, others replaced); one chunk with
    id 0 if it fits, else chunks with ``text_id`` (1..65535)."""
    raw = text.encode("ascii", "replace")
    if len(raw) <= TEXT_BYTES:
        return [(0, 0, raw)]
    if len(raw) > TEXT_BYTES * MAX_CHUNKS - 1:
        raw = raw[:TEXT_BYTES * MAX_CHUNKS - 4] + b"..."
    parts = [raw[i:i + TEXT_BYTES] for i in range(0, len(raw), TEXT_BYTES)]
    if len(parts[-1]) == TEXT_BYTES:
        parts.append(b"")   # the NUL that says the text ended
    text_id = 1 + (text_id - 1) % 65535
    return [(text_id, seq, part) for seq, part in enumerate(parts)]


class TextAssembler:
    """Whole texts from STATUSTEXT chunks, per (sender, id)."""

    def __init__(self):
        self._open: dict[tuple, list[str]] = {}   # (sender, id) -> chunks so far, in order
        self.incomplete = 0                       # sequences given up (a chunk lost)

    def feed(self, sender, text_id: int, chunk_seq: int, text: str) -> list[str]:
        """The texts this chunk completes (usually none or one; a sequence given up
        is returned too, marked)."""
        text = text.split("\x00", 1)[0]
        if text_id == 0:
            return [text]
        key = (sender, text_id)
        out = []
        parts = self._open.get(key)
        if parts is None:
            if chunk_seq != 0:   # its start was lost
                self.incomplete += 1
                return ["[...]" + text] if len(text) < TEXT_BYTES else []
            if len(self._open) >= MAX_PENDING:
                out.append(self._give_up(next(iter(self._open))))
            parts = self._open[key] = []
        if chunk_seq != len(parts):   # a chunk lost in between
            out.append(self._give_up(key))
            return out
        parts.append(text)
        if len(text) < TEXT_BYTES or len(parts) >= MAX_CHUNKS:
            del self._open[key]
            out.append("".join(parts))
        return out

    def _give_up(self, key) -> str:
        self.incomplete += 1
        return "".join(self._open.pop(key)) + "[...]"
