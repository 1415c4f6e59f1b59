"""Small socket and child-process helpers shared by the simulator, the companion,
benches and tests.

Ports come from the OS without a race: whoever listens binds port 0 itself and
then says which port it got, either as a value in the same process
(:func:`local_port`) or as a line on its output that the parent reads
(:func:`wait_for_line`). Nothing here hands out a port to be bound later.
"""

from __future__ import annotations

import os
import re
import select
import socket
import subprocess
import time


def local_port(endpoint) -> int:
    """The local port of a bound socket, or of a pymavlink UDP/TCP connection
    (its socket is ``.port``): the one the OS chose where port 0 was asked for."""
    sock = endpoint if isinstance(endpoint, socket.socket) else getattr(endpoint, "port", None)
    if not isinstance(sock, socket.socket):
        raise TypeError(f"{endpoint!r} has no socket to read a local port from")
    return sock.getsockname()[1]


def wait_for_line(proc: subprocess.Popen, pattern: str, timeout_s: float,
                  what: str) -> tuple[re.Match, str]:
    """Read ``proc``'s piped stdout until a line matches ``pattern``; return the
    match and everything read so far (the caller keeps it: it is not read twice).

    Reads the pipe's file descriptor directly, so the text wrapper's buffer stays
    empty and a later ``proc.communicate()`` or ``proc.stdout.read()`` goes on
    from here. Raises ``RuntimeError`` when ``proc`` exits first and
    ``TimeoutError`` after ``timeout_s`` wall seconds, each naming ``what``."""
    if proc.stdout is None:
        raise ValueError("the process's stdout is not piped")
    regex = re.compile(pattern)
    fd = proc.stdout.fileno()
    buf = b""
    deadline = time.monotonic() + timeout_s
    while True:
        text = buf.decode(errors="replace")
        for line in text[:text.rfind("\n") + 1].splitlines():  # whole lines only
            if (m := regex.search(line)) is not None:
                return m, text
        left = deadline - time.monotonic()
        if left <= 0:
            raise TimeoutError(f"{what}: not said within {timeout_s:.0f} s; it said: "
                               f"{text[-1500:]!r}")
        ready, _, _ = select.select([fd], [], [], min(left, 1.0))
        if not ready:
            continue
        chunk = os.read(fd, 65536)
        if not chunk:
            proc.wait(5)
            raise RuntimeError(f"{what}: the process exited ({proc.returncode}) before saying "
                               f"it; it said: {buf.decode(errors='replace')[-1500:]!r}")
        buf += chunk
