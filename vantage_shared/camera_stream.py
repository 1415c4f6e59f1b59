"""The camera stream: stamped frames over UDP (default port 5600), sender and reader.

Wire format (all little-endian; README "Camera stream format" is the reference):

*Datagram* = 28-byte chunk header + payload::

    4s  magic "VNTC"     B  version (1)      B  flags (0)
    H   chunk_index      H  chunk_count      H  reserved (0)
    I   frame_id         I  frame_len        I  chunk_offset      I  frame_crc32

A frame is cut into ``chunk_count`` chunks; chunk ``i`` carries bytes
``[chunk_offset, chunk_offset + len(payload))`` of the frame. The reader
reassembles a frame only when every chunk index arrived, the bytes add up to
``frame_len`` and the CRC-32 of the whole frame matches: a dropped, truncated,
duplicated or corrupt datagram makes its frame be skipped, never delivered half.
Frames are delivered in order; a frame older than one already delivered is dropped.

*Frame* = 128-byte frame header + image bytes::

    4s  magic "VNTF"     H  header_len (128)  H  reserved
    I   frame_id         Q  time_usec (sim clock, the MAVLink time base)
    3d  pos_ned_m        4d q_ned_cam (w, x, y, z; optical frame x right, y down, z fwd)
    4d  fx, fy, cx, cy (pixels; pixel centres at +0.5)
    H   width            H  height           B  encoding (0 raw RGB8, 1 JPEG)
    3x  pad              I  image_len        (pad to 128 bytes)
"""

from __future__ import annotations

import io
import socket
import struct
import time
import zlib
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
from PIL import Image

from vantage_shared.camera_model import DEFAULT_VIDEO_PORT, CameraPose, Intrinsics

CHUNK = struct.Struct("<4sBBHHHIIII")
CHUNK_MAGIC = b"VNTC"
FRAME = struct.Struct("<4sHHIQ3d4d4dHHB3xI")
FRAME_MAGIC = b"VNTF"
FRAME_HEADER_LEN = 128
VERSION = 1
ENCODINGS = {"raw": 0, "jpeg": 1}
_ENCODING_NAMES = {v: k for k, v in ENCODINGS.items()}
RESTART_GAP = 300  # frame ids this far behind the last delivered one mean a new sender
MAX_DATAGRAM = 60000  # loopback; use ~1400 across a real network (MTU)


class StreamError(ValueError):
    """A datagram or frame that does not parse (the reader counts and skips these)."""


@dataclass(frozen=True)
class Frame:
    """One camera frame as the companion receives it."""

    frame_id: int
    time_usec: int
    pose: CameraPose
    intrinsics: Intrinsics
    image: np.ndarray  # (H, W, 3) uint8
    encoding: str = "jpeg"


# ---------------------------------------------------------------- frames


def encode_frame(frame_id: int, time_usec: int, pose: CameraPose, intr: Intrinsics,
                 image: np.ndarray, encoding: str = "jpeg", jpeg_quality: int = 90) -> bytes:
    if encoding not in ENCODINGS:
        raise ValueError(f"encoding must be one of {sorted(ENCODINGS)}, got {encoding!r}")
    image = np.ascontiguousarray(image, dtype=np.uint8)
    if image.shape != (intr.height, intr.width, 3):
        raise ValueError(f"image shape {image.shape} does not match intrinsics "
                         f"{intr.width}x{intr.height}")
    if encoding == "jpeg":
        buf = io.BytesIO()
        Image.fromarray(image).save(buf, "JPEG", quality=jpeg_quality)
        data = buf.getvalue()
    else:
        data = image.tobytes()
    head = FRAME.pack(FRAME_MAGIC, FRAME_HEADER_LEN, 0, frame_id & 0xFFFFFFFF, int(time_usec),
                      *pose.pos_ned_m, *pose.q_ned_cam, intr.fx, intr.fy, intr.cx, intr.cy,
                      intr.width, intr.height, ENCODINGS[encoding], len(data))
    return head.ljust(FRAME_HEADER_LEN, b"\0") + data


def decode_frame(data: bytes) -> Frame:
    if len(data) < FRAME_HEADER_LEN:
        raise StreamError(f"frame of {len(data)} bytes is shorter than its header")
    f = FRAME.unpack_from(data)
    if f[0] != FRAME_MAGIC:
        raise StreamError("bad frame magic")
    header_len, frame_id, time_usec = f[1], f[3], f[4]
    pos, q, k = f[5:8], f[8:12], f[12:16]
    width, height, enc, image_len = f[16], f[17], f[18], f[19]
    body = data[header_len:]
    if len(body) != image_len:
        raise StreamError(f"image is {len(body)} bytes, header says {image_len}")
    if enc not in _ENCODING_NAMES:
        raise StreamError(f"unknown encoding {enc}")
    if enc == ENCODINGS["jpeg"]:
        image = np.asarray(Image.open(io.BytesIO(body)).convert("RGB"))
    else:
        image = np.frombuffer(body, np.uint8)
    if image.size != width * height * 3:
        raise StreamError(f"image has {image.size} values, expected {width}x{height}x3")
    image = image.reshape(height, width, 3)
    return Frame(frame_id, time_usec, CameraPose(tuple(pos), tuple(q)),
                 Intrinsics(width, height, *k), image, _ENCODING_NAMES[enc])


def chunk_frame(frame_id: int, data: bytes, max_datagram: int = MAX_DATAGRAM) -> list[bytes]:
    """Cut one encoded frame into datagrams."""
    size = max_datagram - CHUNK.size
    if size <= 0:
        raise ValueError(f"max_datagram must exceed the {CHUNK.size}-byte chunk header")
    count = max(1, -(-len(data) // size))
    if count > 0xFFFF:
        raise ValueError("frame too large for the chunk counter")
    crc = zlib.crc32(data)
    out = []
    for i in range(count):
        off = i * size
        out.append(CHUNK.pack(CHUNK_MAGIC, VERSION, 0, i, count, 0, frame_id & 0xFFFFFFFF,
                              len(data), off, crc) + data[off:off + size])
    return out


class Reassembler:
    """Datagrams in, whole frames out (see the module docstring for the rules)."""

    def __init__(self, max_pending: int = 4):
        self.max_pending = max_pending
        self._pending: OrderedDict[int, dict] = OrderedDict()
        self._last = -1
        self.delivered = 0
        self.dropped = 0  # frames skipped: incomplete, corrupt or out of order
        self.bad_datagrams = 0

    def push(self, datagram: bytes) -> bytes | None:
        """Feed one datagram; returns a complete, verified frame's bytes or None."""
        if len(datagram) < CHUNK.size:
            self.bad_datagrams += 1
            return None
        magic, ver, _, idx, count, _, fid, flen, off, crc = CHUNK.unpack_from(datagram)
        payload = datagram[CHUNK.size:]
        if magic != CHUNK_MAGIC or ver != VERSION or count == 0 or idx >= count \
                or off + len(payload) > flen:
            self.bad_datagrams += 1
            return None
        if fid + RESTART_GAP < self._last:
            self._last = -1  # ids jumped far back: the sender restarted
            self._pending.clear()
        if fid <= self._last:
            return None  # late chunk of a frame already delivered or skipped
        p = self._pending.get(fid)
        if p is None:
            p = {"buf": bytearray(flen), "got": set(), "bytes": 0, "count": count, "crc": crc,
                 "len": flen}
            self._pending[fid] = p
            while len(self._pending) > self.max_pending:
                self._pending.popitem(last=False)
                self.dropped += 1
        if (count, crc, flen) != (p["count"], p["crc"], p["len"]):
            self.bad_datagrams += 1
            return None
        if idx in p["got"]:
            return None
        p["got"].add(idx)
        p["buf"][off:off + len(payload)] = payload
        p["bytes"] += len(payload)
        if len(p["got"]) < count:
            return None
        del self._pending[fid]
        if p["bytes"] != flen or zlib.crc32(p["buf"]) != crc:
            self.dropped += 1
            return None
        # older partial frames can no longer be delivered in order
        for old in [k for k in self._pending if k < fid]:
            del self._pending[old]
            self.dropped += 1
        self._last = fid
        self.delivered += 1
        return bytes(p["buf"])


# ---------------------------------------------------------------- sockets


class FrameSender:
    """Sends encoded frames to one or more ``(host, port)`` destinations."""

    def __init__(self, dests: list[tuple[str, int]] | None = None,
                 max_datagram: int = MAX_DATAGRAM):
        self.dests = list(dests or [("127.0.0.1", DEFAULT_VIDEO_PORT)])
        self.max_datagram = max_datagram
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4 << 20)
        self.sent = 0

    def send(self, frame_id: int, data: bytes) -> None:
        for dgram in chunk_frame(frame_id, data, self.max_datagram):
            for dest in self.dests:
                try:
                    self.sock.sendto(dgram, dest)
                except OSError:
                    pass  # nobody listening (ECONNREFUSED) or a full buffer: drop, as UDP does
        self.sent += 1

    def close(self) -> None:
        self.sock.close()


class FrameReader:
    """Receives the stream: ``read(timeout_s)`` returns the next whole frame.

    ::

        with FrameReader(port=5600) as video:
            frame = video.read(timeout_s=1.0)     # Frame or None
            frame = video.read_latest()           # newest frame waiting, or None
    """

    def __init__(self, port: int = DEFAULT_VIDEO_PORT, host: str = "0.0.0.0",
                 max_pending: int = 4):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
        self.sock.bind((host, port))
        self.port = self.sock.getsockname()[1]
        self.reassembler = Reassembler(max_pending)
        self.bad_frames = 0

    def _recv(self, timeout_s: float | None) -> bytes | None:
        self.sock.settimeout(timeout_s)
        try:
            return self.sock.recv(65536)
        except (TimeoutError, BlockingIOError):
            return None

    def read(self, timeout_s: float = 1.0) -> Frame | None:
        """Next whole frame, or None after ``timeout_s`` seconds (wall clock)."""
        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            dgram = self._recv(left)
            if dgram is None:
                return None
            data = self.reassembler.push(dgram)
            if data is not None:
                try:
                    return decode_frame(data)
                except (StreamError, OSError, ValueError):
                    self.bad_frames += 1

    def read_latest(self) -> Frame | None:
        """Drain what is waiting; return the newest whole frame (None if none)."""
        latest = None
        while (dgram := self._recv(0.0)) is not None:
            data = self.reassembler.push(dgram)
            if data is not None:
                latest = data
        if latest is None:
            return None
        try:
            return decode_frame(latest)
        except (StreamError, OSError, ValueError):
            self.bad_frames += 1
            return None

    @property
    def stats(self) -> dict:
        r = self.reassembler
        return {"delivered": r.delivered, "dropped": r.dropped,
                "bad_datagrams": r.bad_datagrams, "bad_frames": self.bad_frames}

    def close(self) -> None:
        self.sock.close()

    def __enter__(self) -> FrameReader:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
