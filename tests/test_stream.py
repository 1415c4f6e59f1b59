import math
import socket

import numpy as np
import pytest

from vantage_shared.camera_model import CameraPose, Intrinsics
from vantage_shared.camera_stream import (
    CHUNK,
    FrameReader,
    FrameSender,
    Reassembler,
    chunk_frame,
    decode_frame,
    encode_frame,
)

INTR = Intrinsics.from_hfov(420, 240, math.radians(78))
POSE = CameraPose.look_at((1.0, 2.0, -10.0), (20.0, 5.0, 0.0))


def _image(seed):
    rng = np.random.default_rng(seed)
    return rng.integers(0, 255, (240, 420, 3), dtype=np.uint8)


def _frame(fid, encoding="raw"):
    return encode_frame(fid, 1_000_000 + fid * 33_333, POSE, INTR, _image(fid), encoding)


def test_round_trip_keeps_stamps_pose_intrinsics_and_pixels():
    f = decode_frame(_frame(7))
    assert (f.frame_id, f.time_usec) == (7, 1_000_000 + 7 * 33_333)
    assert f.pose == POSE and f.intrinsics == INTR
    assert np.array_equal(f.image, _image(7))
    j = decode_frame(_frame(8, "jpeg"))  # lossy but close
    assert j.encoding == "jpeg" and np.abs(j.image.astype(int) - _image(8)).mean() < 60


def test_reassembly_skips_frames_with_dropped_or_truncated_datagrams():
    r = Reassembler()
    frames = {i: _frame(i) for i in range(5)}
    chunks = {i: chunk_frame(i, frames[i], max_datagram=20000) for i in frames}
    assert all(len(c) >= 16 for c in chunks.values())  # 302 KB in 20 KB datagrams
    out = []

    def feed(dgrams):
        for d in dgrams:
            got = r.push(d)
            if got is not None:
                out.append(decode_frame(got).frame_id)

    feed(chunks[0])
    feed(chunks[1][:5] + chunks[1][6:])  # frame 1: one datagram lost
    feed(chunks[2][:-1] + [chunks[2][-1][:-10]])  # frame 2: last datagram truncated
    c3 = list(chunks[3])
    c3[4] = c3[4][:CHUNK.size] + bytes(len(c3[4]) - CHUNK.size)  # frame 3: payload corrupted
    feed(c3)
    feed(chunks[4][::-1] + chunks[4][:2])  # frame 4: reordered and duplicated chunks
    assert out == [0, 4]
    assert r.dropped >= 2  # 1 and 3 were given up; 2 never completes
    feed(chunks[0])  # a late repeat of an old frame is not delivered again
    assert out == [0, 4]


def test_garbage_datagrams_are_counted_not_delivered():
    r = Reassembler()
    for junk in (b"", b"xx", b"VNTC" + bytes(40), bytes(100)):
        assert r.push(junk) is None
    assert r.bad_datagrams >= 3
    for d in chunk_frame(0, _frame(0)):
        got = r.push(d)
    assert got is not None and decode_frame(got).frame_id == 0


def test_frames_over_loopback_udp():
    with FrameReader(port=0, host="127.0.0.1") as reader:
        sender = FrameSender([("127.0.0.1", reader.port)])
        try:
            for i in range(3):
                sender.send(i, _frame(i, "jpeg"))
            got = [reader.read(timeout_s=2.0) for _ in range(3)]
        finally:
            sender.close()
        assert [f.frame_id for f in got] == [0, 1, 2]
        assert reader.read(timeout_s=0.05) is None
        # a broken datagram in the middle of the stream is skipped
        raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        raw.sendto(b"VNTC" + bytes(30), ("127.0.0.1", reader.port))
        raw.close()
        sender = FrameSender([("127.0.0.1", reader.port)])
        sender.send(3, _frame(3, "jpeg"))
        sender.close()
        assert reader.read(timeout_s=2.0).frame_id == 3
        assert reader.stats["bad_datagrams"] == 1


def test_encode_rejects_mismatched_image():
    with pytest.raises(ValueError, match="does not match"):
        encode_frame(0, 0, POSE, INTR, np.zeros((10, 10, 3), np.uint8))
