"""MAVLink 2 signing keys, read the same way by the simulator and the companion."""

from __future__ import annotations

import hashlib
from pathlib import Path

#: 2015-01-01 00:00 UTC: MAVLink signing timestamps count 10 µs from here
SIGNING_EPOCH_S = 1420070400


def load_signing_key(path: str | Path) -> bytes:
    """A 32-byte MAVLink signing key from a file: 64 hex digits, 32 raw bytes, or
    a passphrase (SHA-256 of the stripped text, as MAVProxy's ``signing setup``)."""
    data = Path(path).read_bytes()
    text = data.strip()
    try:
        if len(text) == 64:
            return bytes.fromhex(text.decode("ascii"))
    except (ValueError, UnicodeDecodeError):
        pass
    if len(data) == 32:
        return data
    if not text:
        raise ValueError(f"signing key file {path} is empty")
    return hashlib.sha256(text).digest()
