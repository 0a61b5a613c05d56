"""Atomic writes: the old file survives a failed write, and a folder is refused by name."""

from __future__ import annotations

import pytest

from taskgraph.atomic import atomic_path, write_text


def test_a_failed_write_leaves_the_old_file_and_no_temp_file(tmp_path):
    target = tmp_path / "out.json"
    write_text(target, "old")
    with pytest.raises(RuntimeError, match="half way"), atomic_path(target) as tmp:
        tmp.write_text("new, but unfinished")
        raise RuntimeError("half way")
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["out.json"]


def test_a_folder_as_target_is_refused_naming_the_folder(tmp_path):
    with pytest.raises(IsADirectoryError) as exc:
        write_text(tmp_path, "x")
    assert exc.value.filename == str(tmp_path) and "give a file name" in exc.value.strerror
    assert list(tmp_path.iterdir()) == []
