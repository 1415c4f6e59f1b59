"""Waits for tests: every one has a deadline and says what it waited for.

Wall-clock deadlines here are guards for conditions that come from threads and
sockets of this process (a fake autopilot, a link); a wait on a simulated
vehicle is measured in its own time (``time_boot_ms`` / ``time_usec``), as
``tests/sitl/conftest.py``'s client and ``companion.vehicle.Vehicle.wait_until`` do.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path


def wait_for(predicate: Callable[[], bool], timeout_s: float, what: str,
             poll_s: float = 0.01) -> None:
    """Return once ``predicate()`` is true; ``AssertionError`` naming ``what``
    after ``timeout_s`` wall seconds (a guard: under load a wait only gets longer)."""
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"waited {timeout_s} s for {what}")
        time.sleep(poll_s)


def written_events(path: Path) -> list[dict]:
    """The events a run folder's ``events.jsonl`` holds so far: whole lines only
    (the writer may be in the middle of the next one)."""
    path = Path(path)
    if not path.exists():
        return []
    text = path.read_text()
    return [json.loads(x) for x in text[:text.rfind("\n") + 1].splitlines() if x.strip()]
