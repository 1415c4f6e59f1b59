"""``vantage view``: watch the camera stream.

``vantage view`` listens on UDP 5600 and serves the frames as MJPEG over HTTP:
open http://127.0.0.1:8090/ in a browser. ``vantage view --save DIR --count N``
writes N frames as PNG files (with their stamps in ``frames.jsonl``) and exits.
Try it without a simulator: ``vantage world stream`` in another terminal.
"""

from __future__ import annotations

import argparse
import io
import json
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

from PIL import Image, ImageDraw

from vantage_shared.camera_model import DEFAULT_VIDEO_PORT
from vantage_shared.camera_stream import Frame, FrameReader

PAGE = b"""<!doctype html><html><head><title>Vantage camera</title></head>
<body style="background:#111;color:#ddd;font-family:sans-serif">
<h3>Vantage camera</h3><img src="/stream.mjpg" style="width:840px;image-rendering:pixelated">
<p>Frames: UDP stream (README, "Camera stream format").
Still: <a href="/latest.jpg">latest.jpg</a></p>
</body></html>"""


def setup(parser: argparse.ArgumentParser):
    parser.add_argument("--port", type=int, default=DEFAULT_VIDEO_PORT, help="UDP port to read")
    parser.add_argument("--bind", default="0.0.0.0", help="UDP address to listen on")
    parser.add_argument("--http-port", type=int, default=8090,
                        help="port of the browser page (default 8090)")
    parser.add_argument("--http-bind", default="127.0.0.1",
                        help="address it serves on (default 127.0.0.1: this machine only)")
    parser.add_argument("--save", default=None, help="write frames as PNG here instead")
    parser.add_argument("--count", type=int, default=30, help="frames to save (with --save)")
    parser.add_argument("--timeout", type=float, default=10.0,
                        help="with --save: give up after this many seconds without a frame")
    return run


def overlay(frame: Frame) -> Image.Image:
    img = Image.fromarray(frame.image)
    n, e, d = frame.pose.pos_ned_m
    ImageDraw.Draw(img).text(
        (4, 4), f"#{frame.frame_id}  t {frame.time_usec / 1e6:.3f} s  "
                f"N {n:.1f} E {e:.1f} D {d:.1f}", fill=(255, 255, 0))
    return img


def save_frames(reader: FrameReader, out: Path, count: int, timeout_s: float) -> int:
    from vantage_shared.artifacts import write_bytes_atomic, write_text_atomic

    out.mkdir(parents=True, exist_ok=True)
    lines = []
    while len(lines) < count:
        frame = reader.read(timeout_s)
        if frame is None:
            break
        buf = io.BytesIO()
        Image.fromarray(frame.image).save(buf, "PNG")
        name = f"frame_{frame.frame_id:08d}.png"
        write_bytes_atomic(out / name, buf.getvalue())
        lines.append(json.dumps({"file": name, "frame_id": frame.frame_id,
                                 "time_usec": frame.time_usec,
                                 "pos_ned_m": frame.pose.pos_ned_m,
                                 "q_ned_cam": frame.pose.q_ned_cam,
                                 "intrinsics": [frame.intrinsics.fx, frame.intrinsics.fy,
                                                frame.intrinsics.cx, frame.intrinsics.cy]}))
    write_text_atomic(out / "frames.jsonl", "".join(line + "\n" for line in lines))
    return len(lines)


class _Latest:
    def __init__(self):
        self.jpeg: bytes | None = None
        self.seq = 0
        self.cond = threading.Condition()

    def put(self, jpeg: bytes) -> None:
        with self.cond:
            self.jpeg, self.seq = jpeg, self.seq + 1
            self.cond.notify_all()


def _handler(latest: _Latest):
    class Handler(BaseHTTPRequestHandler):
        def log_message(self, *args):  # quiet
            pass

        def do_GET(self):  # noqa: N802 (http.server API)
            if self.path == "/":
                self._send(200, "text/html", PAGE)
            elif self.path == "/latest.jpg":
                if latest.jpeg is None:
                    self._send(503, "text/plain", b"no frame yet\n")
                else:
                    self._send(200, "image/jpeg", latest.jpeg)
            elif self.path == "/stream.mjpg":
                self.send_response(200)
                self.send_header("Content-Type", "multipart/x-mixed-replace; boundary=frame")
                self.end_headers()
                seen = -1
                try:
                    while True:
                        with latest.cond:
                            if latest.seq == seen:
                                latest.cond.wait(timeout=5.0)
                            jpeg, seen = latest.jpeg, latest.seq
                        if jpeg is None:
                            continue
                        self.wfile.write(b"--frame\r\nContent-Type: image/jpeg\r\n"
                                         + f"Content-Length: {len(jpeg)}\r\n\r\n".encode()
                                         + jpeg + b"\r\n")
                except (BrokenPipeError, ConnectionResetError):
                    return
            else:
                self._send(404, "text/plain", b"not found\n")

        def _send(self, code: int, ctype: str, body: bytes) -> None:
            self.send_response(code)
            self.send_header("Content-Type", ctype)
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

    return Handler


def run(args: argparse.Namespace) -> int:
    with FrameReader(args.port, args.bind) as reader:
        if args.save:
            n = save_frames(reader, Path(args.save), args.count, args.timeout)
            print(f"saved {n} frames to {args.save}")
            return 0 if n else 1
        latest = _Latest()
        server = ThreadingHTTPServer((args.http_bind, args.http_port), _handler(latest))
        server.daemon_threads = True
        thread = threading.Thread(target=server.serve_forever, daemon=True)
        thread.start()
        print(f"reading udp://{args.bind}:{args.port}; open "
              f"http://{args.http_bind}:{server.server_address[1]}/")
        try:
            while True:
                frame = reader.read(1.0)
                if frame is None:
                    time.sleep(0.01)
                    continue
                buf = io.BytesIO()
                overlay(frame).save(buf, "JPEG", quality=85)
                latest.put(buf.getvalue())
        finally:
            server.shutdown()
            server.server_close()
