"""A tune folder: the Optuna study in ``DIR/study.db``, its manifest, and a lock.

::

    DIR/tune.json       the normalized tune file and its hash (written once, when DIR is new)
    DIR/study.db        the Optuna study (SQLite through Optuna's RDB storage): every trial,
                        its parameters, values, constraints and per-run metrics
    DIR/.lock           held by the one clmpc tune that uses DIR

The same command on the same DIR resumes the study; a different tune file (anything but
``name``, ``description`` and ``trials``) is refused, naming what changed. ``optuna-dashboard
sqlite:///DIR/study.db`` should open the study (untried: not installed here).
"""

from __future__ import annotations

import datetime
import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from .. import __version__
from ..support.atomic import write_text_atomic
from .spec import Tune, TuneError

MANIFEST = "tune.json"
DATABASE = "study.db"


def changes(old: Mapping[str, Any], new: Mapping[str, Any]) -> list[str]:
    """The entries of two normalized tunes that differ, in the file's words."""
    out = []
    for key in new:
        if old.get(key) == new[key]:
            continue
        if isinstance(new[key], Mapping) and isinstance(old.get(key), Mapping):
            sub = sorted(k for k in set(old[key]) | set(new[key])
                         if old[key].get(k) != new[key].get(k))
            out.append(f"[{key}] " + ", ".join(sub[:3]) + ("…" if len(sub) > 3 else ""))
        else:
            out.append(key)
    return out or ["the format"]


class TuneFolder:
    """An open tune folder, locked for this process until :meth:`close`."""

    def __init__(self, path: Path, manifest: Mapping[str, Any], lock: Any) -> None:
        self.path = path
        self.manifest = dict(manifest)
        self._lock = lock

    @property
    def database(self) -> Path:
        return self.path / DATABASE

    @property
    def url(self) -> str:
        return f"sqlite:///{self.database.resolve()}"

    @classmethod
    def open(cls, path: Path | str, tune: Tune) -> TuneFolder:
        """Create ``path`` for ``tune``, or reopen it to resume the same tune.

        Raises
        ------
        TuneError
            If ``path`` is a file, a foreign non-empty folder, holds another tune, or is in use.
        """
        path = Path(path)
        if path.exists() and not path.is_dir():
            raise TuneError(f"--out {path}: is a file, not a folder")
        have = path / MANIFEST
        if path.is_dir() and not have.exists() and any(path.iterdir()):
            raise TuneError(f"--out {path}: the folder is not empty and holds no tune "
                            f"({MANIFEST}); choose an empty or new folder")
        try:
            path.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise TuneError(f"--out {path}: cannot create the folder ({exc})") from None
        lock = _lock(path)
        try:
            new = {"tool": "clmpc tune", "clmpc": __version__, "name": tune.name,
                   "description": tune.description, "source": tune.source,
                   "hash": tune.digest(), "normalized": tune.normalized(),
                   "trials": tune.trials,
                   "created": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")}
            if have.exists():
                old = json.loads(have.read_text(encoding="utf-8"))
                if old.get("hash") != new["hash"]:
                    changed = "; ".join(changes(old.get("normalized", {}), new["normalized"]))
                    raise TuneError(
                        f"--out {path}: the folder holds tune '{old.get('name')}' started from "
                        f"a different tune file (changed: {changed}); resume it with the file "
                        "it was started with, or choose another --out")
                manifest = old
            else:
                write_text_atomic(have, json.dumps(new, indent=1) + "\n")
                manifest = new
        except TuneError:
            lock.close()
            raise
        except (OSError, ValueError) as exc:
            lock.close()
            raise TuneError(f"{have}: cannot be read ({exc})") from None
        except BaseException:
            lock.close()
            raise
        return cls(path, manifest, lock)

    def close(self) -> None:
        if self._lock is not None:
            self._lock.close()
            self._lock = None


def _lock(path: Path) -> Any:
    """An exclusive POSIX record lock on ``path/.lock`` (gone when the process dies)."""
    fh = open(path / ".lock", "a+")  # noqa: SIM115 - held until TuneFolder.close
    try:
        import fcntl
    except ImportError:  # pragma: no cover - no advisory locks (Windows)
        return fh
    try:
        fcntl.lockf(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        fh.seek(0)
        holder = fh.read().strip() or "?"
        fh.close()
        raise TuneError(f"--out {path}: in use by another clmpc tune (pid {holder}); wait for "
                        "it to finish or stop it") from None
    fh.seek(0)
    fh.truncate()
    fh.write(str(os.getpid()))
    fh.flush()
    return fh
