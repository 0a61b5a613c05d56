"""Atomic file writes, shared by every package: a temp file in the same folder, then a rename.

A reader never sees a half-written file, and an interrupted write leaves the old file intact.
Links are followed, and pipes and devices are written as they are (see :func:`atomic_path`).
"""

from __future__ import annotations

import contextlib
import errno
import os
import stat
import tempfile
from collections.abc import Iterator
from pathlib import Path

__all__ = ["atomic_path", "check_output", "current_umask", "staged", "write_text", "write_bytes", "save_figure"]

_held: list[tuple[str, Path]] | None = None  # inside staged(): the finished temp files and their targets


def check_output(path: str | os.PathLike, inputs: tuple = ()) -> None:
    """Refuse, before any work, an output path that a write would fail on: a folder, or a file as a parent,
    or one that would destroy an input.

    ``inputs`` are the command's input files and dataset folders (None entries are skipped): the output
    may not be one of those files, nor a dataset's manifest or episode file. Raises :class:`OSError`
    naming ``path`` (the CLI reports it with exit code 2). Creates nothing.
    """
    target = Path(path)
    for source in inputs:
        if source is not None and _overwrites(target, Path(source)):
            raise FileExistsError(errno.EEXIST, f"is an input of this command ({source}); writing it would "
                                  "destroy it: give another file name", str(target))
    if target.is_dir():
        raise IsADirectoryError(errno.EISDIR, "is a folder; give a file name", str(target))
    for parent in target.parents:
        if parent.exists():
            if not parent.is_dir():
                raise NotADirectoryError(errno.ENOTDIR, f"cannot be created: {parent} is a file", str(target))
            if not os.access(parent, os.W_OK | os.X_OK):
                raise PermissionError(errno.EACCES, f"cannot be written: no write permission in {parent}", str(target))
            return


def _overwrites(target: Path, source: Path) -> bool:
    """True when writing ``target`` would replace the file ``source``, or the manifest or an episode of the
    dataset folder ``source``."""
    if not target.is_file():  # a new file destroys nothing
        return False
    if source.is_dir():
        real, folder = target.resolve(), source.resolve()
        return real == folder / "dataset.yaml" or folder / "episodes" in real.parents
    return source.is_file() and os.path.samefile(target, source)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it is fsynced and renamed onto ``path``.

    A symbolic link stays one: the file it points to is replaced. A target that exists and is not a
    regular file (a pipe, ``/dev/stdout``, a device) cannot be replaced, so it is written directly.
    """
    target = Path(path)
    check_output(target)  # a folder, or a file where a folder should be: else the errors name the temp file
    try:
        special = not stat.S_ISREG(os.stat(target).st_mode)
    except OSError:  # absent: written the usual way
        special = False
    if special:
        try:
            yield target
        except OSError as exc:
            _name_target(exc, target)
            raise
        return
    target = Path(os.path.realpath(target)) if target.is_symlink() else target
    target.parent.mkdir(parents=True, exist_ok=True)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp" + target.suffix, dir=target.parent)
    except OSError as exc:  # else the error names the temp file, which the user never asked for
        raise type(exc)(exc.errno, exc.strerror, str(target)) from None
    os.close(fd)
    held = False
    try:
        try:
            yield Path(tmp)
            with open(tmp, "rb") as fh:
                os.fsync(fh.fileno())  # where a full disk or quota often shows first
            os.chmod(tmp, _mode_for(target))  # mkstemp makes it 0600
        except OSError as exc:
            _name_target(exc, target, tmp)
            raise
        if _held is not None:
            _held.append((tmp, target))
            held = True
        else:
            os.replace(tmp, target)
    finally:
        if not held:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)


def _name_target(exc: OSError, target: Path, tmp: str | None = None) -> None:
    """Make a write's error name the file asked for, not the temp file (nor no file, as a full disk's does)."""
    if exc.errno is not None and (exc.filename is None or os.fspath(exc.filename) == tmp):
        exc.filename = str(target)


@contextlib.contextmanager
def staged() -> Iterator[None]:
    """Hold back the files that atomic writes finish inside the block, and rename them all into place
    when it ends; when it ends with an exception, remove them instead.

    A command that writes several outputs (a model, its config and its plot) and is then cut short
    (an error, a full disk, Ctrl-C, its output pipe closed by ``| head``) so leaves every one of them
    as it was, not some old and some new. Only the renames at the end can still fail part way (a
    target turned into a folder meanwhile): the error names that target. A write to a pipe or a
    device is not held. Within the block a held file is not yet at its path.
    """
    global _held
    if _held is not None:  # nested: the outer block renames
        yield
        return
    _held = held = []
    try:
        yield
    except BaseException:
        _remove(held)
        raise
    finally:
        _held = None
    for i, (tmp, target) in enumerate(held):
        try:
            os.replace(tmp, target)
        except BaseException as exc:
            _remove(held[i:])
            if isinstance(exc, OSError):
                exc.filename, exc.filename2 = str(target), None
            raise


def _remove(held) -> None:
    for tmp, _ in held:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)


def current_umask() -> int:
    """The process's umask (reading it means setting it, so it is set straight back)."""
    umask = os.umask(0)
    os.umask(umask)
    return umask


def _mode_for(target: Path) -> int:
    """The permissions a plain ``open(target, "w")`` would give: the old file's, else 0666 less the umask."""
    try:
        return target.stat().st_mode & 0o7777
    except FileNotFoundError:
        return 0o666 & ~current_umask()


def write_bytes(path: str | os.PathLike, data: bytes) -> None:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def write_text(path: str | os.PathLike, text: str) -> None:
    write_bytes(path, text.encode("utf-8"))


def save_figure(fig, path: str | os.PathLike, dpi: int = 110) -> None:
    """Save a matplotlib figure atomically (format from the suffix, PNG by default) and close it."""
    import matplotlib.pyplot as plt

    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi, format=Path(path).suffix.lower().lstrip(".") or "png")
    plt.close(fig)
