"""A run folder: what one active-perception run leaves behind.

* ``events.jsonl`` — one JSON object per event (``t_wall``, ``kind``, data);
* ``trajectory.csv`` — sim time, vehicle NED position, yaw, mode, the confidence
  of the last frame detected;
* ``best.png`` / ``initial.png`` — views with the target box drawn;
* ``track.png`` — top-down plot of the track, the target, the waypoints, and the
  confidence along the way;
* ``camera.mp4`` — the camera with detections overlaid (every frame detected).
"""

from __future__ import annotations

import csv
import json
import logging
import threading
import time
from collections import deque
from pathlib import Path

import cv2
import numpy as np

log = logging.getLogger(__name__)

#: samples the track plot keeps (the newest; 10 Hz wall: under 3 h): a daemon
#: watching for days must not grow without bound
PLOT_SAMPLES = 100_000


def draw(image: np.ndarray, dets, label: str | None = None, highlight=None) -> np.ndarray:
    """A BGR copy of the RGB ``image`` with the detections (and ``highlight``) drawn."""
    out = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2BGR)
    for d in dets:
        x1, y1, x2, y2 = (int(round(v)) for v in d.box_xyxy)
        colour = (0, 200, 255) if label is None or d.label == label else (160, 160, 160)
        cv2.rectangle(out, (x1, y1), (x2 - 1, y2 - 1), colour, 1)
        cv2.putText(out, f"{d.label} {d.score:.2f}", (x1, max(10, y1 - 3)),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.35, colour, 1, cv2.LINE_AA)
    if highlight is not None:
        x1, y1, x2, y2 = (int(round(v)) for v in highlight)
        cv2.rectangle(out, (x1 - 1, y1 - 1), (x2, y2), (0, 255, 0), 2)
    return out


class RunRecorder:
    def __init__(self, folder: str | Path, label: str = "car", video_fps: float = 10.0):
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.label = label
        self._lock = threading.Lock()
        self._events = open(self.folder / "events.jsonl", "w")
        self._traj = open(self.folder / "trajectory.csv", "w", newline="")
        self._csv = csv.writer(self._traj)
        self._csv.writerow(["time_s", "north_m", "east_m", "down_m", "yaw_rad", "mode",
                            "confidence"])
        # (t, n, e, confidence) and (t, confidence), the newest PLOT_SAMPLES
        self.track: deque[tuple[float, float, float, float]] = deque(maxlen=PLOT_SAMPLES)
        self.conf_series: deque[tuple[float, float]] = deque(maxlen=PLOT_SAMPLES)
        self._writer = None
        self.video_fps = video_fps
        self.video_path = self.folder / "camera.mp4"
        self.frames_written = 0
        self._last_conf = float("nan")

    def event(self, kind: str, data: dict) -> None:
        with self._lock:
            self._events.write(json.dumps({"t_wall": round(time.time(), 3), "kind": kind,
                                           **data}, default=_json_default) + "\n")
            self._events.flush()

    def sample(self, tm) -> None:
        """One trajectory row from the telemetry mirror."""
        if tm.pos_ned_m is None:
            return
        n, e, d = tm.pos_ned_m
        t = tm.time_us / 1e6
        with self._lock:
            self._csv.writerow([f"{t:.3f}", f"{n:.3f}", f"{e:.3f}", f"{d:.3f}",
                                f"{tm.yaw_rad:.4f}", tm.mode, f"{self._last_conf:.4f}"])
            self.track.append((t, n, e, self._last_conf))

    def frame(self, posed, dets, confidence: float, highlight=None) -> None:
        """A detected frame: into the MP4 and the confidence series."""
        self._last_conf = confidence
        self.conf_series.append((posed.time_us / 1e6, confidence))
        img = draw(posed.frame.image, dets, self.label, highlight)
        cv2.putText(img, f"t={posed.time_us / 1e6:6.2f}s  {self.label} {confidence:.2f}",
                    (4, img.shape[0] - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1,
                    cv2.LINE_AA)
        with self._lock:
            if self._writer is None:
                h, w = img.shape[:2]
                self._writer = cv2.VideoWriter(str(self.video_path),
                                               cv2.VideoWriter_fourcc(*"mp4v"),
                                               self.video_fps, (w, h))
            self._writer.write(img)
            self.frames_written += 1

    def view_png(self, name: str, view, detector_dets=()) -> Path | None:
        if view is None or view.image is None:
            return None
        path = self.folder / f"{name}.png"
        img = draw(view.image, detector_dets, self.label, view.box_xyxy)
        cv2.putText(img, f"{view.name}: {self.label} {view.confidence:.2f}", (4, 14),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
        cv2.imwrite(str(path), img)
        return path

    def plot(self, result) -> Path:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.5))
        if self.track:
            tr = np.array(self.track)
            ax.plot(tr[:, 2], tr[:, 1], "-", color="0.4", lw=1, label="track")
        if result.target_ned_m is not None:
            ax.plot(result.target_ned_m[1], result.target_ned_m[0], "r*", ms=14,
                    label=f"{self.label} (estimated)")
        for wp in result.waypoints:
            ax.plot(wp.pos_ned_m[1], wp.pos_ned_m[0], "bo", ms=5)
            ax.annotate(wp.name, (wp.pos_ned_m[1], wp.pos_ned_m[0]), fontsize=8,
                        xytext=(3, 3), textcoords="offset points")
        for v in result.views:
            ax.scatter(v.camera_pos_ned_m[1], v.camera_pos_ned_m[0], c=[v.confidence],
                       cmap="viridis", vmin=0, vmax=1, s=40, edgecolors="k", zorder=3)
        if result.best is not None:
            b = result.best.camera_pos_ned_m
            ax.plot(b[1], b[0], "g^", ms=12, label=f"best {result.best.confidence:.2f}")
        ax.set_xlabel("east (m)")
        ax.set_ylabel("north (m)")
        ax.margins(0.12)  # markers (the target's star) clear of the frame's edge
        ax.set_aspect("equal", adjustable="datalim")
        ax.legend(fontsize=8, loc="best")
        ax.set_title("track, top-down (NED)")
        if self.conf_series:
            cs = np.array(self.conf_series)
            bx.plot(cs[:, 0], cs[:, 1], ".-", ms=3, lw=0.8, label="every frame detected")
        for v in result.views:
            bx.plot(v.time_us / 1e6, v.confidence, "ko", ms=5)
            bx.annotate(v.name, (v.time_us / 1e6, v.confidence), fontsize=8,
                        xytext=(2, 4), textcoords="offset points")
        bx.axhline(0.9, color="r", ls="--", lw=0.8, label="p_thres")
        bx.set_ylim(0, 1.02)
        bx.set_xlabel("sim time (s)")
        bx.set_ylabel(f"confidence ({self.label})")
        bx.legend(fontsize=8, loc="lower right")
        bx.set_title("confidence along the way")
        fig.tight_layout()
        path = self.folder / "track.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        return path

    def close(self) -> None:
        with self._lock:
            if self._writer is not None:
                self._writer.release()
                self._writer = None
            self._events.close()
            self._traj.close()

    def finish(self, result) -> dict:
        """Write the views, the plot, ``result.json``; close the files."""
        paths = {"events": str(self.folder / "events.jsonl"),
                 "trajectory": str(self.folder / "trajectory.csv")}
        for name, view in (("initial", result.initial), ("best", result.best)):
            p = self.view_png(name, view)
            if p is not None:
                paths[name] = str(p)
        paths["plot"] = str(self.plot(result))
        with self._lock:
            if self._writer is not None:
                self._writer.release()
                self._writer = None
                paths["video"] = str(self.video_path)
            self._events.close()
            self._traj.close()
        summary = dict(result.summary(), views=[v.to_dict() for v in result.views], files=paths)
        (self.folder / "result.json").write_text(json.dumps(summary, indent=1,
                                                            default=_json_default))
        return paths


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, tuple | set):
        return list(o)
    return str(o)
