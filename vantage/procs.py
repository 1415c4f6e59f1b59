"""``vantage sim`` and ``vantage companion`` as child processes, as a user starts them.

Shared by ``vantage demo`` and ``vantage eval --mode sitl``: each child runs in
its own process group (so its own children go with it) on ports picked free,
and :func:`stop` ends it with SIGTERM, then SIGKILL.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

from vantage_shared.net import free_udp_port

REPO = Path(__file__).resolve().parent.parent
_LIVE: set[subprocess.Popen] = set()  # every child started here and not yet stopped


def _env() -> dict:
    return dict(os.environ, PYTHONUNBUFFERED="1")


def start_sim(world: str, world_seed: int, log_path: Path, speed_factor: float = 2.0,
              extra: list[str] | None = None,
              gcs_target: int = 0) -> tuple[subprocess.Popen, int, int]:
    """``vantage sim --world ... --headless`` sending the API link and the camera to
    two free ports (and the GCS link to ``gcs_target``, 0: none); returns (process,
    api_port, video_port). Its output goes to ``log_path``."""
    api, video = free_udp_port(), free_udp_port()
    with open(log_path, "w") as log:
        proc = subprocess.Popen(
            [sys.executable, "-m", "vantage.cli", "sim", "--world", world, "--world-seed",
             str(world_seed), "--speed-factor", str(speed_factor), "--api-port", "0",
             "--gcs-port", "0", "--api-target", str(api), "--gcs-target", str(gcs_target),
             "--video-port", str(video), "--headless", *(extra or [])],
            cwd=REPO, stdout=log, stderr=subprocess.STDOUT, start_new_session=True,
            env=_env())
    _LIVE.add(proc)
    return proc, api, video


def detector_flags(name: str, file: str | Path | None) -> list[str]:
    """``vantage companion``'s ``--detector`` / ``--detector-file`` for detector
    ``name`` from ``file``; none for the models folder's ``ssd-vgg`` (no file)."""
    if name == "ssd-vgg" and file is None:
        return []
    return ["--detector", name] + ([] if file is None else
                                   ["--detector-file", str(Path(file).resolve())])


def start_companion(api: int, video: int, models: str | Path, mission: str | Path,
                    out: str | Path, extra: list[str] | None = None) -> subprocess.Popen:
    """``vantage companion --mission FILE`` on the sim's ports, output piped (text)."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "vantage.cli", "companion", "--connect",
         f"udpin:127.0.0.1:{api}", "--video", str(video), "--models", str(models),
         "--mission", str(mission), "--out", str(out), *(extra or [])],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        start_new_session=True, env=_env())
    _LIVE.add(proc)
    return proc


def stop(proc: subprocess.Popen, sig=signal.SIGTERM, wait_s: float = 10.0) -> None:
    """End ``proc`` and its process group: ``sig``, then SIGKILL after ``wait_s``."""
    _LIVE.discard(proc)
    if proc.poll() is not None:
        return
    try:
        os.killpg(proc.pid, sig)
        proc.wait(wait_s)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(5)
    except ProcessLookupError:
        pass


def stop_all() -> None:
    """Stop every child still running (an interrupted evaluation leaves none behind:
    they run in their own sessions, so a terminal's Ctrl-C does not reach them)."""
    for proc in list(_LIVE):
        stop(proc, wait_s=5.0)


def json_lines(text: str) -> list[dict]:
    """The JSON objects printed one per line in a child's output."""
    out = []
    for line in text.splitlines():
        line = line.strip()
        if line.startswith("{"):
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError:
                pass
    return out
