import json
import math
import threading
import urllib.request
from http.server import ThreadingHTTPServer

import numpy as np

from flightsim.camera.viewer import _handler, _Latest, overlay, save_frames
from vantage_shared.camera_model import CameraPose, Intrinsics
from vantage_shared.camera_stream import FrameReader, FrameSender, decode_frame, encode_frame

INTR = Intrinsics.from_hfov(420, 240, math.radians(78))
POSE = CameraPose.look_at((0.0, 0.0, -5.0), (10.0, 0.0, 0.0))


def test_save_frames_writes_pngs_and_stamps(tmp_path):
    img = np.full((240, 420, 3), 90, np.uint8)
    with FrameReader(port=0, host="127.0.0.1") as reader:
        sender = FrameSender([("127.0.0.1", reader.port)])
        for i in range(3):
            sender.send(i, encode_frame(i, i * 33_333, POSE, INTR, img, "raw"))
        sender.close()
        assert save_frames(reader, tmp_path, 3, timeout_s=2.0) == 3
    lines = [json.loads(x) for x in (tmp_path / "frames.jsonl").read_text().splitlines()]
    assert [x["time_usec"] for x in lines] == [0, 33_333, 66_666]
    assert all((tmp_path / x["file"]).exists() for x in lines)


def test_http_serves_latest_frame_and_page():
    latest = _Latest()
    server = ThreadingHTTPServer(("127.0.0.1", 0), _handler(latest))
    t = threading.Thread(target=server.serve_forever, daemon=True)
    t.start()
    try:
        url = f"http://127.0.0.1:{server.server_address[1]}"
        assert b"stream.mjpg" in urllib.request.urlopen(url + "/", timeout=5).read()
        frame = decode_frame(encode_frame(5, 1, POSE, INTR, np.zeros((240, 420, 3), np.uint8)))
        import io

        buf = io.BytesIO()
        overlay(frame).save(buf, "JPEG")
        latest.put(buf.getvalue())
        body = urllib.request.urlopen(url + "/latest.jpg", timeout=5).read()
        assert body[:2] == b"\xff\xd8"  # a JPEG
    finally:
        server.shutdown()
        server.server_close()
