"""The camera stream on the companion: a reader thread keeps the newest frame,
each joined to the vehicle's pose at the frame's timestamp (same sim clock as
MAVLink's ``time_boot_ms``).

::

    video = VideoInput(port=5600, history=vehicle.history).start()
    posed = video.wait_frame(after_us=t, timeout_s=2.0)   # PosedFrame or LinkTimeout
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass

from companion.link import LinkTimeout
from vantage_shared.camera_stream import Frame, FrameReader

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PosedFrame:
    frame: Frame
    #: vehicle position (NED, m) and yaw (rad) at ``frame.time_usec``; None when
    #: telemetry does not cover that time
    vehicle_pos_ned_m: tuple[float, float, float] | None
    vehicle_yaw_rad: float | None
    received_wall: float

    @property
    def time_us(self) -> int:
        return self.frame.time_usec


class VideoInput:
    def __init__(self, port: int = 5600, host: str = "0.0.0.0", history=None):
        self.reader = FrameReader(port=port, host=host)
        self.port = self.reader.port
        self.history = history
        self._cond = threading.Condition()
        self.latest: PosedFrame | None = None
        self.frames = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> VideoInput:
        self._thread = threading.Thread(target=self._loop, name="companion-video", daemon=True)
        self._thread.start()
        return self

    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                f = self.reader.read(timeout_s=0.1)
            except OSError:
                if self._stop.is_set():
                    return
                time.sleep(0.05)
                continue
            if f is None:
                continue
            joined = self.history.at(f.time_usec) if self.history is not None else None
            pos, yaw = joined if joined is not None else (None, None)
            pf = PosedFrame(f, pos, yaw, time.monotonic())
            with self._cond:
                self.latest = pf
                self.frames += 1
                self._cond.notify_all()

    def wait_frame(self, after_us: int = -1, timeout_s: float = 2.0) -> PosedFrame:
        """The newest frame stamped after ``after_us`` (sim µs); :class:`LinkTimeout`
        when none arrives within ``timeout_s`` wall seconds."""
        with self._cond:
            ok = self._cond.wait_for(lambda: self.latest is not None
                                     and self.latest.time_us > after_us, timeout_s)
            if not ok:
                raise LinkTimeout(f"camera frame after t={after_us / 1e6:.2f} s on udp "
                                  f"{self.port}", timeout_s)
            return self.latest

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self.reader.close()
