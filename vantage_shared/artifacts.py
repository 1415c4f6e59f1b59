"""Artefacts are written atomically: to a temporary name beside the target,
then renamed, so a killed job never leaves a half-written file."""

from __future__ import annotations

import contextlib
import hashlib
import os
import tempfile
from pathlib import Path

_UMASK = os.umask(0)
os.umask(_UMASK)


def write_bytes_atomic(path: str | Path, data: bytes) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes 0600; artefacts are shared files
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    return path


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def write_text_atomic(path: str | Path, text: str) -> Path:
    return write_bytes_atomic(path, text.encode())


def write_figure_png(path: str | Path, fig, dpi: int = 100) -> Path:
    """Save a matplotlib figure as PNG atomically, and close it."""
    import io

    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    plt.close(fig)
    return write_bytes_atomic(path, buf.getvalue())


def error_line(err: BaseException, limit: int = 160) -> str:
    """An exception's first line, cut at ``limit``; its type's name where it
    has no message (``EOFError()`` from an empty file)."""
    lines = str(err).strip().splitlines()
    return lines[0][:limit] if lines else type(err).__name__


def torch_file_problem(path: str | Path, err: BaseException) -> str:
    """Why ``torch.load(path, weights_only=True)`` failed, in words: torch's own
    messages for a damaged file are an ``OSError`` with no word of the file, or
    advice about ``weights_only`` for a file that is no pickle at all."""
    import pickle
    import re
    import zipfile

    path = Path(path)
    try:
        size = path.stat().st_size
        with open(path, "rb") as f:
            head = f.read(4)
    except OSError as os_err:
        return f"cannot read it: {error_line(os_err)}"
    refused = isinstance(err, pickle.UnpicklingError) and "weights only" in str(err).lower()
    # a class the weights-only unpickler will not make; a damaged pickle names garbage
    named = re.search(r"Unsupported global: GLOBAL ([A-Za-z_][\w.]*) was not", str(err))
    if size == 0:
        return "the file is empty"
    if refused and named:
        return (f"it holds a Python object ({named.group(1)}) besides tensors and plain "
                "data, which is never loaded")
    if head.startswith(b"PK\x03\x04"):
        if not zipfile.is_zipfile(path):
            return f"truncated: a zip archive with no end ({size:,} bytes)"
        if refused:
            return "a damaged zip archive: its pickle is unreadable"
        return f"a damaged zip archive ({error_line(err)})"
    if head[:1] == b"\x80":  # a pickle's protocol mark: refused, or no torch magic number
        return "a pickle, not a PyTorch checkpoint"
    if refused:
        return "not a PyTorch file: neither a zip archive nor a pickle"
    return f"{type(err).__name__}: {error_line(err)}"


class UnreadableFile(ValueError):
    """A torch file that cannot be loaded; the message says why, not which file."""


def load_torch_file(path: str | Path):
    """``torch.load(path, map_location="cpu", weights_only=True)``, each member
    of the file's zip archive first checked against its CRC: torch does not
    check them, so a flipped bit in a stored tensor would load as a wrong
    weight. Raises :class:`UnreadableFile` with :func:`torch_file_problem`'s
    words."""
    import zipfile

    import torch

    try:
        with zipfile.ZipFile(path) as archive:
            bad = archive.testzip()
    except (zipfile.BadZipFile, OSError, EOFError):
        bad = None  # not a whole zip archive: torch.load's failure says what it is
    except (zipfile.LargeZipFile, RuntimeError, ValueError) as err:
        raise UnreadableFile(f"a damaged zip archive ({error_line(err)})") from None
    if bad is not None:
        raise UnreadableFile(f"damaged: {bad} fails its CRC check")
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises many kinds for a damaged file
        raise UnreadableFile(torch_file_problem(path, err)) from None


def load_training_state(path: str | Path):
    """A resumable job's saved state (:func:`load_torch_file`); a damaged one is
    a ``ValueError`` naming it, for the user to delete."""
    try:
        return load_torch_file(path)
    except UnreadableFile as err:
        raise ValueError(f"{path}: unreadable training state ({err}); delete it to start "
                         "over") from None
