"""The camera stream on the companion: a reader thread keeps the newest frame,
each joined to the vehicle's pose at the frame's timestamp (same sim clock as
MAVLink's ``time_boot_ms``).

::

    video = VideoInput(port=5600, history=vehicle.history).start()
    posed = video.wait_frame(after_us=t, timeout_s=2.0)   # PosedFrame or LinkTimeout

A *stall* — no frame for ``stall_intervals`` usual gaps between frames (the
median of the recent ones), and for at least ``min_stall_s`` — is logged once
the first frames have shown the usual gap, and so is its end; each is an event
too (``camera_stall``, ``camera_resumed``). Time is measured on ``clock_us`` (the
vehicle's clock from telemetry, which also stamps the frames), so a stall means
the same at any speed factor of a simulator; without one, on the wall clock.
"""

from __future__ import annotations

import logging
import statistics
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from companion.link import LinkTimeout
from vantage_shared.camera_stream import Frame, FrameReader

log = logging.getLogger(__name__)

MIN_GAPS = 3  # gaps between frames seen before a stall can be judged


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
    def __init__(self, port: int = 5600, host: str = "0.0.0.0", history=None,
                 clock_us: Callable[[], int] | None = None, min_stall_s: float = 1.0,
                 stall_intervals: float = 3.0):
        if not (min_stall_s > 0 and stall_intervals > 1):
            raise ValueError(f"min_stall_s must be > 0 and stall_intervals > 1, got "
                             f"{min_stall_s}, {stall_intervals}")
        self.reader = FrameReader(port=port, host=host)
        self.port = self.reader.port
        self.history = history
        #: the vehicle's clock (µs, the frames' time base); None: the wall clock
        self.clock_us = clock_us
        self.min_stall_s = min_stall_s
        self.stall_intervals = stall_intervals
        #: ``(kind, data)`` for each stall and its end (``camera_stall``, ``camera_resumed``)
        self.on_event: Callable[[str, dict], None] | None = None
        self._cond = threading.Condition()
        self.latest: PosedFrame | None = None
        self.frames = 0
        self.stalls = 0
        self._last_us: int | None = None  # the last frame, on the stall clock
        self._gaps_us: deque[int] = deque(maxlen=15)
        self._stalled = False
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
                self._check_stall()
                continue
            self._frame_arrived(f.time_usec)
            joined = self.history.at(f.time_usec) if self.history is not None else None
            pos, yaw = joined if joined is not None else (None, None)
            pf = PosedFrame(f, pos, yaw, time.monotonic())
            with self._cond:
                self.latest = pf
                self.frames += 1
                self._cond.notify_all()

    # ------------------------------------------------------------ stalls

    def _now_us(self) -> int:
        return self.clock_us() if self.clock_us is not None else int(time.monotonic() * 1e6)

    def stall_after_s(self) -> float:
        """How long without a frame is a stall: ``stall_intervals`` usual gaps
        (the median of the recent ones), at least ``min_stall_s``."""
        usual = statistics.median(self._gaps_us) / 1e6 if self._gaps_us else 0.0
        return max(self.min_stall_s, self.stall_intervals * usual)

    def _frame_arrived(self, time_usec: int) -> None:
        now = time_usec if self.clock_us is not None else self._now_us()
        last, self._last_us = self._last_us, now
        if last is None or now < last:  # the first frame, or the clock restarted
            self._stalled = False
            return
        # a stall's gap too: the median of the recent ones stays the usual gap
        self._gaps_us.append(now - last)
        if self._stalled:
            self._stalled = False
            gap_s = (now - last) / 1e6
            log.warning("camera back on udp %d after %.1f s without a frame", self.port, gap_s)
            self._emit("camera_resumed", stall=self.stalls, gap_s=round(gap_s, 3),
                       last_frame_s=last / 1e6, first_frame_s=now / 1e6)

    def _check_stall(self) -> None:
        last = self._last_us
        if self._stalled or last is None or len(self._gaps_us) < MIN_GAPS:
            return  # stalled already, or the camera's pace is not known yet
        gap_s = (self._now_us() - last) / 1e6
        if gap_s > self.stall_after_s():
            self._stalled = True
            self.stalls += 1
            log.warning("camera stall on udp %d: no frame for %.1f s (the last at t=%.2f s)",
                        self.port, gap_s, last / 1e6)
            self._emit("camera_stall", stall=self.stalls, gap_s=round(gap_s, 3),
                       last_frame_s=last / 1e6)

    def _emit(self, kind: str, **data) -> None:
        if self.on_event is not None:
            try:
                self.on_event(kind, data)
            except Exception:  # a recorder's bug must not stop the frames
                log.exception("video event %s", kind)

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
