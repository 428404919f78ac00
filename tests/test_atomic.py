"""Atomic writes: readers see the old file or the new one, and files honour the umask."""

from __future__ import annotations

import os
import stat
import sys

import pytest

from kinetic._atomic import atomic_write_bytes, atomic_write_text, current_umask

posix_only = pytest.mark.skipif(sys.platform == "win32", reason="POSIX permissions")


@pytest.fixture
def umask():
    """Set the process umask for one test and restore it afterwards."""
    saved = os.umask(0o022)
    os.umask(saved)
    yield lambda mask: os.umask(mask)
    os.umask(saved)


@posix_only
@pytest.mark.parametrize("mask", [0o022, 0o002, 0o077, 0o027])
def test_files_get_the_mode_open_would_give(tmp_path, umask, mask):
    umask(mask)
    assert current_umask() == mask
    written = atomic_write_text(tmp_path / "a.csv", "x\n")
    with open(tmp_path / "b.csv", "w") as handle:
        handle.write("x\n")
    expected = 0o666 & ~mask
    assert stat.S_IMODE(written.stat().st_mode) == expected
    assert stat.S_IMODE((tmp_path / "b.csv").stat().st_mode) == expected


@posix_only
def test_rewriting_a_file_applies_the_current_umask(tmp_path, umask):
    umask(0o077)
    path = atomic_write_text(tmp_path / "meta.json", "{}")
    umask(0o022)
    atomic_write_text(path, "{}")
    assert stat.S_IMODE(path.stat().st_mode) == 0o644


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path, monkeypatch):
    path = atomic_write_bytes(tmp_path / "data.bin", b"old")

    def crash(fd):
        raise OSError("disk full")

    monkeypatch.setattr(os, "fsync", crash)
    with pytest.raises(OSError, match="disk full"):
        atomic_write_bytes(path, b"new")
    assert path.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["data.bin"]
