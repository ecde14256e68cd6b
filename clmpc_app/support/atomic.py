"""Atomic file writes: a temporary file beside the target, fsync, then rename.

A reader never sees half a file, and an interrupted or failed write (a full disk, a signal,
SIGKILL) leaves the previous file as it was (or no file). The rules (docs/reliability.md):

- the temporary file is ``.NAME.XXXXXXXX.tmp`` in the target's folder; it is removed when a
  write fails, and only a SIGKILL can leave one behind;
- a new file gets the mode the umask gives (``0o666 & ~umask``, like ``open()``), a replaced
  file keeps the mode it had;
- a symbolic link is followed: the file it points to is replaced (atomically, in its own
  folder) and the link stays a link.
"""

from __future__ import annotations

import contextlib
import os
import secrets
import stat
from pathlib import Path
from types import TracebackType
from typing import BinaryIO


def resolve(path: Path | str) -> Path:
    """The file a write to ``path`` replaces: ``path`` with every symbolic link followed."""
    return Path(os.path.realpath(path))


def temp_path(target: Path, suffix: str = ".tmp") -> Path:
    """A fresh name ``.NAME.XXXXXXXX<suffix>`` beside ``target`` (not created)."""
    return target.parent / f".{target.name}.{secrets.token_hex(4)}{suffix}"


class AtomicFile:
    """A binary file written under a temporary name and renamed onto ``path`` by :meth:`commit`.

    Use as a context manager (commit on a clean exit, discard on an exception) or call
    :meth:`commit` / :meth:`discard` yourself.

    Parameters
    ----------
    path
        The file to create or replace; a symbolic link is followed.

    Raises
    ------
    OSError
        If the temporary file cannot be created (e.g. the folder is not writable).
    """

    def __init__(self, path: Path | str) -> None:
        self.target = resolve(path)
        try:
            mode: int | None = stat.S_IMODE(os.stat(self.target).st_mode)
        except FileNotFoundError:
            mode = None
        flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0)
        while True:
            tmp = temp_path(self.target)
            try:
                # 0o600 while an existing file's own mode is not yet applied: a private file's
                # new content is never readable by others; a new file gets 0o666 & ~umask.
                fd = os.open(tmp, flags, 0o600 if mode is not None else 0o666)
                break
            except FileExistsError:
                continue
        self.tmp = tmp
        try:
            if mode is not None:
                os.fchmod(fd, mode)
            self.file: BinaryIO = os.fdopen(fd, "wb")
        except BaseException:
            os.close(fd)
            tmp.unlink(missing_ok=True)
            raise
        self.done = False

    def write(self, data: bytes) -> int:
        return self.file.write(data)

    def commit(self) -> Path:
        """Flush, fsync and rename onto the target; return the target."""
        if self.done:
            raise ValueError(f"{self.target}: already committed or discarded")
        try:
            self.file.flush()
            os.fsync(self.file.fileno())
            self.file.close()
            os.replace(self.tmp, self.target)
        except BaseException:
            self.discard()
            raise
        self.done = True
        _fsync_dir(self.target.parent)
        return self.target

    def discard(self) -> None:
        """Close and remove the temporary file; the target is left as it was."""
        self.done = True
        with contextlib.suppress(OSError):
            self.file.close()
        with contextlib.suppress(OSError):   # e.g. the folder became unwritable
            self.tmp.unlink(missing_ok=True)

    def __enter__(self) -> AtomicFile:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if self.done:
            return
        if exc_type is None:
            self.commit()
        else:
            self.discard()


def _fsync_dir(folder: Path) -> None:
    """Make the rename itself durable; not every file system lets a folder be fsynced."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def write_bytes_atomic(path: Path | str, data: bytes) -> Path:
    """Replace ``path`` by ``data`` atomically; return the file written (symlinks followed)."""
    with AtomicFile(path) as fh:
        fh.write(data)
    return fh.target


def write_text_atomic(path: Path | str, text: str) -> Path:
    """Replace ``path`` by ``text`` (UTF-8) atomically; return the file written."""
    return write_bytes_atomic(path, text.encode("utf-8"))
