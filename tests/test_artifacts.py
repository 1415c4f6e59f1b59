import os
import stat

import pytest

from vantage.artifacts import write_bytes_atomic, write_text_atomic


def test_atomic_write_replaces_whole_file_with_normal_permissions(tmp_path):
    p = write_text_atomic(tmp_path / "a" / "b.json", "one")
    assert p.read_text() == "one"
    write_text_atomic(p, "two")
    assert p.read_text() == "two"
    mode = stat.S_IMODE(os.stat(p).st_mode)
    assert mode & 0o044  # readable by others, not mkstemp's 0600
    assert [f.name for f in p.parent.iterdir()] == ["b.json"]


def test_failed_write_leaves_old_file_and_no_temp(tmp_path, monkeypatch):
    p = write_text_atomic(tmp_path / "x.bin", "old")

    def full_disk(fd):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "fsync", full_disk)
    with pytest.raises(OSError, match="No space"):
        write_bytes_atomic(p, b"new")
    assert p.read_text() == "old"
    assert [f.name for f in tmp_path.iterdir()] == ["x.bin"]
