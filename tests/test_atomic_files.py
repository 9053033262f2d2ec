"""Atomic writes: the old file or the new one, never part of one; no temporary file left; the one temporary name."""

from __future__ import annotations

import os

import pytest

from resact_bench.atomic_files import (
    atomic_replace,
    atomic_write_bytes,
    atomic_write_text,
    remove_stale_temp_files,
    temp_path,
)


def test_a_write_replaces_the_file_durably_and_leaves_no_temporary_file(tmp_path, monkeypatch):
    path = tmp_path / "summary.json"
    path.write_text("old")
    synced = []
    real_fsync = os.fsync
    monkeypatch.setattr(os, "fsync", lambda fd: synced.append(os.readlink(f"/proc/self/fd/{fd}")) or real_fsync(fd))
    atomic_write_text(path, "new")
    monkeypatch.undo()
    assert path.read_text() == "new" and sorted(p.name for p in tmp_path.iterdir()) == ["summary.json"]
    assert synced == [str(temp_path(path)), str(tmp_path)]  # the data before the rename, the rename after it


def test_a_failed_write_leaves_the_old_file_and_no_temporary_file(tmp_path):
    path = tmp_path / "checkpoint.pt"
    path.write_bytes(b"old")
    with pytest.raises(OSError, match="disk full"), atomic_replace(path) as tmp:
        tmp.write_bytes(b"half")
        raise OSError("disk full")
    assert path.read_bytes() == b"old" and sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint.pt"]


def test_a_leftover_temporary_file_is_never_written_through(tmp_path):
    path, elsewhere = tmp_path / "storage_id", tmp_path / "elsewhere"
    elsewhere.write_bytes(b"keep")
    temp_path(path).symlink_to(elsewhere)  # a killed write's leftover, or a planted link
    atomic_write_bytes(path, b"id")
    assert path.read_bytes() == b"id" and elsewhere.read_bytes() == b"keep"


def test_stale_temporary_files_of_a_killed_write_are_removed(tmp_path):
    for name in (".checkpoint.pt.tmp", ".checkpoint.prev.pt.tmp", ".evals.jsonl.tmp", "keep.tmp"):
        (tmp_path / name).write_bytes(b"half")
    removed = remove_stale_temp_files(tmp_path)
    assert sorted(p.name for p in removed) == [".checkpoint.prev.pt.tmp", ".checkpoint.pt.tmp", ".evals.jsonl.tmp"]
    assert [p.name for p in tmp_path.iterdir()] == ["keep.tmp"]
    assert temp_path(tmp_path / "evals.jsonl") == tmp_path / ".evals.jsonl.tmp"  # the one name remove_... knows
