import os
import stat

import pytest

from vantage_shared.artifacts import (
    UnreadableFile,
    error_line,
    load_torch_file,
    torch_file_problem,
    write_bytes_atomic,
    write_text_atomic,
)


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


def _load_problem(path):
    import warnings

    import torch

    try:
        with warnings.catch_warnings():  # torch warns of a pickle protocol above 2
            warnings.simplefilter("ignore")
            torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:
        return torch_file_problem(path, err)
    raise AssertionError(f"{path} loaded")


def test_torch_file_problem_says_what_is_wrong_with_the_file(tmp_path):
    import fractions
    import pickle

    import torch

    good = tmp_path / "good.pt"
    torch.save({"w": torch.arange(1000.0)}, good)
    data = good.read_bytes()
    cases = {
        "empty.pt": (b"", "the file is empty"),
        "cut.pt": (data[:len(data) // 2], f"truncated: a zip archive with no end "
                                           f"({len(data) // 2:,} bytes)"),
        "text.pt": (b"not a checkpoint at all", "not a PyTorch file"),
        "plain2.pkl": (pickle.dumps({"x": 1}, protocol=2), "a pickle, not a PyTorch checkpoint"),
        "plain4.pkl": (pickle.dumps({"x": 1}, protocol=4), "a pickle, not a PyTorch checkpoint"),
    }
    for name, (content, want) in cases.items():
        (tmp_path / name).write_bytes(content)
        assert _load_problem(tmp_path / name).startswith(want), name
    objects = tmp_path / "objects.pt"
    torch.save({"f": fractions.Fraction(1, 3)}, objects)
    assert _load_problem(objects) == ("it holds a Python object (fractions.Fraction) besides "
                                      "tensors and plain data, which is never loaded")
    # the archive is whole but its pickle is not (torch reads that as a refused
    # class with a name of garbage, or an opcode it does not know)
    for offset in (40, 60):
        start = data.index(b"data.pkl") + offset
        damaged = tmp_path / f"damaged{offset}.pt"
        damaged.write_bytes(data[:start] + b"\x00" * 16 + data[start + 16:])
        assert _load_problem(damaged) == "a damaged zip archive: its pickle is unreadable"


def test_error_line_names_the_type_of_a_message_less_error():
    assert error_line(EOFError()) == "EOFError"
    assert error_line(ValueError("first\nsecond")) == "first"
    assert error_line(ValueError("x" * 500), limit=10) == "x" * 10


def test_load_torch_file_refuses_a_flipped_bit_that_torch_would_load(tmp_path):
    import torch

    good = tmp_path / "good.pt"
    torch.save({"w": torch.arange(1000.0)}, good)
    assert torch.equal(load_torch_file(good)["w"], torch.arange(1000.0))
    data = bytearray(good.read_bytes())
    data[data.index(b"data/0") + 200] ^= 0x01  # one bit of the stored tensor
    flipped = tmp_path / "flipped.pt"
    flipped.write_bytes(bytes(data))
    assert not torch.equal(torch.load(flipped, weights_only=True)["w"], torch.arange(1000.0))
    with pytest.raises(UnreadableFile, match=r"^damaged: \S*data/0 fails its CRC check$"):
        load_torch_file(flipped)
    (tmp_path / "empty.pt").write_bytes(b"")
    with pytest.raises(UnreadableFile, match="^the file is empty$"):
        load_torch_file(tmp_path / "empty.pt")
