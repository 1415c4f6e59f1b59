"""Ray for the work that can spread over a cluster (``--backend ray``).

Shared by ``vantage eval --mode sitl`` (flown jobs) and ``vantage data
detection`` (render jobs). :func:`ray_session` starts a local Ray instance, or
joins the cluster at ``address`` and ships this checkout to its workers (not the
virtual environment, datasets or outputs: the workers render and fly from the
repository's own configs); :func:`completed` yields each task's result as it
ends, a task that failed as its exception, so the caller reports it and loses
nothing else.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

#: the checkout Ray ships to its workers (working_dir): the folder above this package
REPO = Path(__file__).resolve().parent.parent

# what a cluster's workers are not sent: the venv, datasets, outputs, history
CLUSTER_EXCLUDES = [".venv", "data", "out", ".git", "bench", "docs"]


@contextmanager
def ray_session(address: str | None, num_cpus: int) -> Iterator:
    """The ``ray`` module, initialised for the block: a local instance of
    ``num_cpus`` CPUs, or the cluster at ``address``. An instance already running
    in this process is used as it is and left running."""
    try:
        import ray
    except ImportError:
        raise RuntimeError("--backend ray needs Ray: pip install -r requirements-dev.txt "
                           "(ray is pinned there)") from None
    started = not ray.is_initialized()
    if started:
        if address:
            ray.init(address=address, log_to_driver=False, runtime_env={
                "working_dir": str(REPO), "excludes": CLUSTER_EXCLUDES})
        else:
            ray.init(num_cpus=num_cpus, include_dashboard=False, log_to_driver=False)
    try:
        yield ray
    finally:
        if started:
            ray.shutdown()


def completed(ray, refs: Sequence) -> Iterator[tuple[object, object, Exception | None]]:
    """``(ref, result, None)`` for each task as it ends, or ``(ref, None, error)``
    for one that raised or whose worker died."""
    pending = list(refs)
    while pending:
        done, pending = ray.wait(pending, num_returns=1)
        try:
            yield done[0], ray.get(done[0]), None
        except Exception as err:  # noqa: BLE001 - the caller reports it per task
            yield done[0], None, err
