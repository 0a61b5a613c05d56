"""Atomic writes: the old file survives a failed write, and a folder is refused by name."""

from __future__ import annotations

import pytest

from taskgraph.atomic import atomic_path, check_output, staged, write_text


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


def test_a_new_file_gets_the_umask_mode_and_a_rewrite_keeps_the_old_mode(tmp_path):
    import os
    import stat

    old = os.umask(0o022)
    try:
        write_text(tmp_path / "new.txt", "x")
        kept = tmp_path / "kept.txt"
        kept.write_text("old")
        kept.chmod(0o640)
        write_text(kept, "new")
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "new.txt").stat().st_mode) == 0o644  # mkstemp alone gives 0600
    assert stat.S_IMODE(kept.stat().st_mode) == 0o640 and kept.read_text() == "new"


def test_a_temp_file_that_cannot_be_made_is_reported_under_the_target_name(tmp_path, monkeypatch):
    import errno
    import tempfile

    def refuse(**kwargs):
        raise PermissionError(errno.EACCES, "Permission denied", str(tmp_path / ".x.png.abc.tmp.png"))

    monkeypatch.setattr(tempfile, "mkstemp", refuse)
    with pytest.raises(PermissionError) as exc:
        write_text(tmp_path / "x.png", "x")
    assert exc.value.filename == str(tmp_path / "x.png") and exc.value.errno == errno.EACCES


def test_check_output_refuses_what_a_write_would_fail_on_and_creates_nothing(tmp_path):
    (tmp_path / "file").write_text("x")
    with pytest.raises(IsADirectoryError, match="is a folder"):
        check_output(tmp_path)
    with pytest.raises(NotADirectoryError, match="file is a file") as exc:
        check_output(tmp_path / "file" / "sub" / "out.json")
    assert exc.value.filename == str(tmp_path / "file" / "sub" / "out.json")
    check_output(tmp_path / "new" / "deeper" / "out.json")  # folders a write would create are fine
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"]


def test_a_link_stays_a_link_and_its_file_is_replaced(tmp_path):
    real = tmp_path / "real.dot"
    real.write_text("old")
    link = tmp_path / "link.dot"
    link.symlink_to(real.name)
    write_text(link, "new")
    assert link.is_symlink() and real.read_text() == "new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["link.dot", "real.dot"]


def test_a_pipe_is_written_into_not_replaced(tmp_path):
    import os
    import stat
    import threading

    fifo = tmp_path / "out.fifo"
    os.mkfifo(fifo)
    got = []
    reader = threading.Thread(target=lambda: got.append(fifo.read_text()))
    reader.start()
    write_text(fifo, "through the pipe")
    reader.join(timeout=10)
    assert got == ["through the pipe"]
    assert stat.S_ISFIFO(os.stat(fifo).st_mode)


def test_check_output_refuses_to_overwrite_an_input_file_or_a_datasets_files(tmp_path):
    model = tmp_path / "card.pt"
    model.write_bytes(b"weights")
    data = tmp_path / "data"
    (data / "episodes").mkdir(parents=True)
    (data / "dataset.yaml").write_text("manifest")
    (data / "episodes" / "000000.npz").write_bytes(b"episode")
    (tmp_path / "link.pt").symlink_to(model.name)
    for target in (model, tmp_path / "link.pt", data / "dataset.yaml", data / "episodes" / "000000.npz"):
        with pytest.raises(FileExistsError, match="is an input of this command"):
            check_output(target, (None, model, data))
    check_output(tmp_path / "other.pt", (model, data))  # new files, even inside the dataset's folder, destroy nothing
    check_output(data / "card.pt", (model, data))
    assert model.read_bytes() == b"weights" and (data / "dataset.yaml").read_text() == "manifest"


def test_the_temp_file_is_beside_the_target_and_synced_before_the_rename(tmp_path, monkeypatch):
    import os

    from taskgraph import atomic

    calls = []
    real_fsync, real_replace = os.fsync, os.replace
    monkeypatch.setattr(atomic.os, "fsync", lambda fd: (calls.append(("fsync", fd)), real_fsync(fd))[1])
    monkeypatch.setattr(atomic.os, "replace", lambda a, b: (calls.append(("replace", a, b)), real_replace(a, b))[1])
    target = tmp_path / "sub" / "x.json"
    write_text(target, "y")
    assert [c[0] for c in calls] == ["fsync", "replace"]  # the data is on disk before the name points at it
    _, source, dest = calls[1]
    assert os.path.dirname(source) == str(target.parent) and dest == target  # a rename within one folder
    assert target.read_text() == "y"


def test_staged_writes_land_together_at_the_end_or_not_at_all(tmp_path):
    a, b = tmp_path / "a.txt", tmp_path / "b.txt"
    a.write_text("old a")
    b.write_text("old b")
    with pytest.raises(RuntimeError), staged():
        write_text(a, "new a")
        assert a.read_text() == "old a"  # held until the block ends
        write_text(b, "new b")
        raise RuntimeError("the command failed after writing both")
    assert (a.read_text(), b.read_text()) == ("old a", "old b")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt", "b.txt"]  # no temp file left
    with staged():
        write_text(a, "new a")
        with staged():  # nested: the outer block renames
            write_text(b, "new b")
        assert b.read_text() == "old b"
    assert (a.read_text(), b.read_text()) == ("new a", "new b")
    for cut in (BrokenPipeError, KeyboardInterrupt):  # a command cut short lands nothing either
        with pytest.raises(cut), staged():
            write_text(a, "cut a")
            raise cut
        assert a.read_text() == "new a"
    write_text(b, "unstaged b")  # outside a block: at once
    assert b.read_text() == "unstaged b"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt", "b.txt"]


def test_a_staged_rename_that_fails_names_its_target_and_leaves_no_temp_file(tmp_path):
    a, b, c = tmp_path / "a.txt", tmp_path / "b", tmp_path / "c.txt"
    with pytest.raises(IsADirectoryError) as info, staged():
        write_text(a, "new a")
        write_text(b, "new b")
        write_text(c, "new c")
        b.mkdir()  # the target became a folder while the command ran
    assert info.value.filename == str(b) and info.value.filename2 is None
    assert a.read_text() == "new a" and not c.exists()  # renamed before the failure / removed after it
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt", "b"]


@pytest.mark.parametrize("where", ["write", "fsync"])
def test_a_write_that_fails_names_the_target_not_the_temp_file(tmp_path, monkeypatch, where):
    import os

    target = tmp_path / "out.bin"
    if where == "fsync":  # on a quota or network file system the disk fills up at the fsync
        def full(fd):
            raise OSError(28, "No space left on device")

        monkeypatch.setattr(os, "fsync", full)
    with pytest.raises(OSError, match="No space left") as info, atomic_path(target) as tmp:
        if where == "write":
            raise OSError(28, "No space left on device", tmp)  # a Path, as open(tmp) gives
    assert info.value.filename == str(target) and info.value.errno == 28
    assert list(tmp_path.iterdir()) == []


@pytest.mark.skipif(not __import__("os").path.exists("/dev/full"), reason="needs /dev/full (Linux)")
def test_a_device_that_refuses_the_write_is_named():
    with pytest.raises(OSError, match="No space left") as info:
        write_text("/dev/full", "x" * 100_000)  # a device is written as it is, not through a temp file
    assert info.value.filename == "/dev/full"
