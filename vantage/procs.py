"""``vantage sim`` and ``vantage companion`` as child processes, as a user starts them.

Shared by ``vantage demo`` and ``vantage eval --mode sitl``: each child runs in
its own process group (so its own children go with it), and :func:`stop` ends it
with SIGTERM, then SIGKILL. Ports come from the OS with no race: the companion
starts first on port 0 and says which ports it bound (:func:`start_companion`),
then the sim starts sending there (:func:`start_sim`, its own ports also 0).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

from vantage_shared.net import wait_for_line

REPO = Path(__file__).resolve().parent.parent
#: ``vantage companion``'s first line: the ports it bound (vantage.daemon.serve)
COMPANION_PORTS = r"^vantage companion: mavlink .*\(udp port (\d+)\), video udp (\d+)$"
#: ``vantage sim``'s line of its links: the API and GCS ports it bound (flightsim.sitl)
SIM_PORTS = r"^vantage sim: sysid \d+, udp api (\d+)->\S+, gcs (\d+)->"
_LIVE: set[subprocess.Popen] = set()  # every child started here and not yet stopped


def _env() -> dict:
    return dict(os.environ, PYTHONUNBUFFERED="1")


def start_sim(world: str, world_seed: int, log_path: Path, api_target: int, video_port: int,
              speed_factor: float = 2.0, extra: list[str] | None = None,
              gcs_target: int = 0) -> subprocess.Popen:
    """``vantage sim --world ... --headless`` sending the API link to ``api_target``
    and the camera to ``video_port`` (ports already bound: the companion's, from
    :func:`start_companion`), the GCS link to ``gcs_target`` (0: none); its own
    ports are the OS's. Its output goes to ``log_path``."""
    with open(log_path, "w") as log:
        proc = subprocess.Popen(
            [sys.executable, "-m", "vantage.cli", "sim", "--world", world, "--world-seed",
             str(world_seed), "--speed-factor", str(speed_factor), "--api-port", "0",
             "--gcs-port", "0", "--api-target", str(api_target), "--gcs-target",
             str(gcs_target), "--video-port", str(video_port), "--headless", *(extra or [])],
            cwd=REPO, stdout=log, stderr=subprocess.STDOUT, start_new_session=True,
            env=_env())
    _LIVE.add(proc)
    return proc


def detector_flags(name: str, file: str | Path | None) -> list[str]:
    """``vantage companion``'s ``--detector`` / ``--detector-file`` for detector
    ``name`` from ``file``; none for the models folder's ``ssd-vgg`` (no file)."""
    if name == "ssd-vgg" and file is None:
        return []
    return ["--detector", name] + ([] if file is None else
                                   ["--detector-file", str(Path(file).resolve())])


def start_companion(models: str | Path, mission: str | Path | None, out: str | Path,
                    extra: list[str] | None = None,
                    startup_timeout_s: float = 120.0) -> tuple[subprocess.Popen, int, int]:
    """``vantage companion --mission FILE`` (watch mode without one) on ports the OS
    picks, output piped (text). Returns once it has bound them: (process, its
    MAVLink port, its video port), for :func:`start_sim` to send to. What it said
    until then is ``process.startup_output``; the pipe goes on from there."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "vantage.cli", "companion", "--connect", "udpin:127.0.0.1:0",
         "--video", "0", "--models", str(models),
         *([] if mission is None else ["--mission", str(mission)]), "--out", str(out),
         *(extra or [])],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        start_new_session=True, env=_env())
    _LIVE.add(proc)
    try:
        ports, said = wait_for_line(proc, COMPANION_PORTS, startup_timeout_s,
                                    "vantage companion's ports")
    except BaseException:
        stop(proc)
        raise
    proc.startup_output = said
    return proc, int(ports[1]), int(ports[2])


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
