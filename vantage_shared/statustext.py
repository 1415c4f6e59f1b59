"""Long STATUSTEXTs: MAVLink 2 splits a text over 50 bytes into chunks.

A STATUSTEXT carries 50 bytes of text. MAVLink 2 added ``id`` and
``chunk_seq``: a text of up to 50 bytes goes as one message with ``id`` 0; a
longer one as 50-byte chunks sharing an ``id`` (1–65535), ``chunk_seq``
counting from 0, and the first chunk shorter than 50 bytes (NUL-padded on the
wire) ends it, an empty one where the text fills its chunks exactly. MAVSDK
and QGroundControl put them back together; :class:`StatustextAssembler` does
it for the companion. Texts are UTF-8: a character split between two chunks
is garbled by a receiver that decodes each chunk alone, as pymavlink does
(Vantage's own texts are ASCII).
"""

from __future__ import annotations

STATUSTEXT_BYTES = 50
#: the longest text sent: eight chunks (a failed-validation message with its
#: field and value fits; a burst of 256 chunks, chunk_seq's limit, would not help)
MAX_TEXT_BYTES = 8 * STATUSTEXT_BYTES


def statustext_chunks(text: str, text_id: int) -> list[tuple[bytes, int, int]]:
    """``text`` as STATUSTEXT ``(text, id, chunk_seq)`` fields, cut at
    :data:`MAX_TEXT_BYTES`; ``text_id`` (1–65535) is used only when it takes
    more than one message."""
    data = text.encode()[:MAX_TEXT_BYTES]
    if len(data) <= STATUSTEXT_BYTES:
        return [(data, 0, 0)]
    if not 0 < text_id < 65536:
        raise ValueError(f"STATUSTEXT id must be 1-65535, got {text_id}")
    chunks = [data[i:i + STATUSTEXT_BYTES] for i in range(0, len(data), STATUSTEXT_BYTES)]
    if len(chunks[-1]) == STATUSTEXT_BYTES:
        chunks.append(b"")  # nothing shorter than 50 bytes would end it
    return [(c, text_id, seq) for seq, c in enumerate(chunks)]


class StatustextAssembler:
    """``add(text_id, chunk_seq, text) -> str | None``: the whole text once its
    last chunk is in (a lost chunk shows as "…"), else None. At most ``pending``
    unfinished texts are kept: one whose end was lost is dropped after that."""

    def __init__(self, pending: int = 8):
        self.pending = pending
        self._parts: dict[int, dict[int, str]] = {}

    def add(self, text_id: int, chunk_seq: int, text: str) -> str | None:
        if text_id == 0:
            return text
        parts = self._parts.pop(text_id, {})  # re-inserted: the newest last
        parts[chunk_seq] = text
        # pymavlink strips the NUL padding; a chunk with a split character
        # re-encodes to more bytes than it had, never fewer
        if len(text.encode()) < STATUSTEXT_BYTES:
            return "".join(parts.get(i, "…") for i in range(chunk_seq + 1))
        self._parts[text_id] = parts
        while len(self._parts) > self.pending:
            del self._parts[next(iter(self._parts))]
        return None
