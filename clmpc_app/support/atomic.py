"""Atomic file writes: a temporary file beside the target, fsync, then rename.

A reader never sees half a file, and an interrupted or failed write (a full disk, a signal,
SIGKILL) leaves the previous file as it was (or no file). The rules (docs/reliability.md):

- the temporary file is ``.NAME.XXXXXXXX.tmp`` in the target's folder; it is removed when a
  write fails, and only a SIGKILL can leave one behind;
- a new file gets the mode the umask gives (``0o666 & ~umask``, like ``open()``), a replaced
  file keeps the mode it had;
- a symbolic link is followed: the file it points to is replaced (atomically, in its own
  folder) and the link stays a link;
- only a regular file is ever replaced: a target that is a device, a FIFO, a socket or a
  folder (after following links), or a link that loops, is refused with
  :class:`NotARegularFile` before anything is written (:func:`writable_target`), so an
  output pointed at ``/dev/null`` through a link never leaves a file where the device was.
"""

from __future__ import annotations

import contextlib
import errno
import os
import secrets
import stat
from pathlib import Path
from types import TracebackType
from typing import BinaryIO


class NotARegularFile(OSError):
    """The target of a write exists and is not a regular file, or is a link that loops."""


#: What :func:`file_kind` calls each kind of file that is not a regular one.
_KINDS = ((stat.S_ISDIR, "a folder"), (stat.S_ISCHR, "a character device"),
          (stat.S_ISBLK, "a block device"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
          (stat.S_ISSOCK, "a socket"))


def resolve(path: Path | str) -> Path:
    """The file a write to ``path`` replaces: ``path`` with every symbolic link followed."""
    return Path(os.path.realpath(path))


def file_kind(mode: int) -> str:
    """``"a regular file"``, ``"a FIFO (named pipe)"``, … for an ``st_mode``."""
    if stat.S_ISREG(mode):
        return "a regular file"
    return next((name for test, name in _KINDS if test(mode)), "not a regular file")


def writable_target(path: Path | str) -> Path:
    """The file a write to ``path`` replaces (links followed), if it may be replaced.

    Raises
    ------
    NotARegularFile
        If the target exists and is not a regular file (a device, a FIFO, a socket, a
        folder), or ``path`` is a symbolic link that loops.
    """
    target = resolve(path)
    try:
        mode = os.stat(target).st_mode
    except FileNotFoundError:
        if os.path.islink(target):           # realpath stops at a loop: ELOOP on stat
            raise NotARegularFile(f"{path}: is a symbolic link that loops") from None
        return target
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise NotARegularFile(f"{path}: is a symbolic link that loops") from None
        raise
    if not stat.S_ISREG(mode):
        via = f" (a link to '{target}')" if os.path.islink(path) else ""
        raise NotARegularFile(f"{path}{via}: is {file_kind(mode)}, not a regular file; "
                              "an output only ever replaces a regular file")
    return target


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
        self.target = writable_target(path)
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
