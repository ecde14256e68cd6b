"""A sweep folder: manifest, part files, resume and the merged ``results.parquet``.

::

    DIR/manifest.json      the normalized sweep and its hash (written once, when DIR is new)
    DIR/parts/*.parquet    one file per finished batch, written atomically (temp + rename)
    DIR/results.parquet    every run, sorted by ``run``; rebuilt from parts/ at the end
    DIR/summary/           tables and figures (:mod:`.summary`)

``parts/`` is the record of what has run: a run is done exactly when a part file holds its
row, so an interrupted sweep (Ctrl-C, SIGTERM, SIGKILL, a dead worker) loses at most the
batches in flight and the next identical command runs exactly the missing runs. A lock file
keeps two clients out of one folder.

What is read is checked (:func:`read_manifest`, :func:`read_part`, :func:`read_results`): a
damaged file is a :class:`SweepError` naming it, what is wrong and what to do; a resume moves
a damaged part file to ``parts/rejected/`` and runs its runs again.
"""

from __future__ import annotations

import datetime
import io
import json
import os
import uuid
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from .. import __version__
from ..core.params import SPEC_BY_KEY
from ..core.text import shorten
from ..support.atomic import write_bytes_atomic, write_text_atomic
from .spec import FORMAT, Sweep, SweepError, from_normalized, jsonable

MANIFEST = "manifest.json"
RESULTS = "results.parquet"
PARTS = "parts"
#: Where a resumed sweep moves the part files it cannot use (``parts/rejected/``).
REJECTED = "rejected"
LOCK = ".lock"
META_KEY = b"clmpc.sweep"

#: The columns every row has, before the swept keys and the metrics.
LEAD = ("run", "status", "error")
STATUSES = ("ok", "diverged", "failed")


def manifest_of(sweep: Sweep) -> dict[str, Any]:
    return {
        "format": FORMAT,
        "tool": "clmpc sweep",
        "clmpc": __version__,
        "name": sweep.name,
        "description": sweep.description,
        "source": sweep.source,
        "base": sweep.base_label,
        "hash": sweep.digest(),
        "runs": sweep.n_runs,
        "swept": list(sweep.swept),
        "normalized": sweep.normalized(),
        "created": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
    }


def read_manifest(folder: Path) -> dict[str, Any]:
    """The manifest of a sweep folder, checked: a damaged one is a :class:`SweepError` that
    names the file, what is wrong and what to delete."""
    path = Path(folder) / MANIFEST
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise SweepError(f"{folder}: not a sweep folder (no {MANIFEST})") from None
    except (OSError, ValueError) as exc:
        raise SweepError(f"{path}: cannot be read ({_reason(exc, path)}); "
                         f"{_start_over(folder)}") from None
    problem = _manifest_problem(manifest)
    if problem:
        raise SweepError(f"{path}: damaged manifest: {problem}; {_start_over(folder)}")
    return manifest


def _start_over(folder: Path | str) -> str:
    return f"delete the folder {folder} (or choose another --out) and run the sweep again"


def _reason(exc: BaseException, path: Path | None = None) -> str:
    """An exception as a short message (one line is made of it later); ``path``, already
    named by the message, is left out of it."""
    text = str(exc)
    if path is not None:
        text = text.replace(f"'{path}'", "").replace(str(path), "the file")
    return shorten(f"{type(exc).__name__}: {' '.join(text.split())}", 64)


def _manifest_problem(manifest: Any) -> str | None:
    """What is wrong with a manifest read from disk (None: usable)."""
    if not isinstance(manifest, dict):
        return f"a JSON {type(manifest).__name__}, not an object"
    for key in ("name", "hash", "runs", "swept", "normalized"):
        if key not in manifest:
            return f"missing key {key!r}"
    runs = manifest["runs"]
    if isinstance(runs, bool) or not isinstance(runs, int) or runs < 1:
        return f"'runs' is {shorten(repr(runs), 40)}, not a whole number ≥ 1"
    if not isinstance(manifest["name"], str) or not isinstance(manifest["hash"], str):
        return "'name' and 'hash' must be strings"
    swept = manifest["swept"]
    if not isinstance(swept, list) or not all(isinstance(k, str) and k in SPEC_BY_KEY
                                              for k in swept):
        return "'swept' is not a list of parameter keys"
    norm = manifest["normalized"]
    if not isinstance(norm, dict):
        return "'normalized' is not an object"
    for key in ("base", "set", "grid", "random"):
        if not isinstance(norm.get(key), dict):
            return f"'normalized' has no {key!r} table"
    return None


def sweep_of(manifest: Mapping[str, Any], folder: Path | str) -> Sweep:
    """The sweep a (checked) manifest holds, rebuilt and checked against its hash."""
    try:
        sweep = from_normalized(manifest["normalized"], manifest["name"], str(folder))
    except SweepError:
        raise
    except Exception as exc:  # a damaged normalized sweep: KeyError, TypeError, ...
        raise SweepError(f"{Path(folder) / MANIFEST}: damaged manifest: the stored sweep "
                         f"cannot be rebuilt ({_reason(exc)}); {_start_over(folder)}"
                         ) from None
    if sweep.digest() != manifest["hash"]:
        raise SweepError(f"{folder}: the stored sweep does not reproduce its hash (damaged, "
                         "or written by another clmpc version?)")
    return sweep


class DamagedPart(SweepError):
    """A part file that cannot be used; ``path`` and ``reason`` say which and why."""

    def __init__(self, path: Path, reason: str) -> None:
        super().__init__(f"{shorten(str(path), 120, middle=True)}: damaged part file: "
                         f"{reason}; a resume moves it to {PARTS}/{REJECTED}/ and reruns its "
                         "runs (or delete it)")
        self.path = path
        self.reason = reason


def read_part(path: Path, n_runs: int, swept: Sequence[str] = ()) -> Any:
    """A part file's table, checked: readable, with whole-number runs 0 … ``n_runs`` − 1, a
    known status per row and every swept column.

    Raises
    ------
    DamagedPart
        Naming the file and what is wrong.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        # no reader threads: local workers are forked from this process afterwards
        table = pq.read_table(path, use_threads=False)
    except (OSError, pa.ArrowException) as exc:
        raise DamagedPart(path, f"cannot be read ({_reason(exc, path)})") from None
    problem = _rows_problem(table, n_runs, swept)
    if problem:
        raise DamagedPart(path, problem)
    return table


def _rows_problem(table: Any, n_runs: int, swept: Sequence[str]) -> str | None:
    import pyarrow as pa
    import pyarrow.compute as pc

    for name in (*LEAD[:2], *swept):
        if name not in table.column_names:
            return f"no {name!r} column"
    run = table["run"]
    if not pa.types.is_integer(run.type):
        return f"its 'run' column holds {run.type} values, not whole numbers"
    if run.null_count:
        return "a row has no run number"
    if len(run):
        lo, hi = pc.min(run).as_py(), pc.max(run).as_py()
        if lo < 0 or hi >= n_runs:
            bad = lo if lo < 0 else hi
            return f"holds run {bad}; the sweep's runs are 0 … {n_runs - 1}"
    status = table["status"]
    if not (pa.types.is_string(status.type) or pa.types.is_large_string(status.type)):
        return f"its 'status' column holds {status.type} values, not text"
    odd = sorted(set(status.to_pylist()) - set(STATUSES), key=str)
    if odd:
        return f"holds status {shorten(repr(odd[0]), 40)}; allowed: {', '.join(STATUSES)}"
    return None


def _changes(old: Mapping[str, Any], new: Mapping[str, Any]) -> list[str]:
    """What differs between two normalized sweeps, in the user's words."""
    out = []
    if old.get("base") != new.get("base"):
        keys = sorted(k for k in set(old.get("base", {})) | set(new["base"])
                      if old.get("base", {}).get(k) != new["base"].get(k))
        out.append("the base preset (" + ", ".join(keys[:3]) + ("…" if len(keys) > 3 else "")
                   + ")")
    for key in ("seed", "samples", "paired"):
        if old.get(key) != new.get(key):
            out.append(f"{key} {old.get(key)!r} -> {new.get(key)!r}")
    for table in ("set", "grid", "random"):
        a, b = old.get(table, {}), new.get(table, {})
        keys = [k for k in dict.fromkeys([*a, *b]) if a.get(k) != b.get(k)]
        if list(a) != list(b) and not keys:
            keys = ["(order of keys)"]
        out += [f"[{table}] {k}" for k in keys]
    return out or ["format"]


class SweepFolder:
    """An open sweep folder, locked for this process until :meth:`close`."""

    def __init__(self, path: Path, manifest: Mapping[str, Any], lock: Any,
                 made: Sequence[Path] = ()) -> None:
        self.path = path
        self.manifest = dict(manifest)
        self._lock = lock
        #: The folders this session created, deepest first (:meth:`discard` removes them).
        self.made = list(made)
        #: True when this session wrote the manifest (a new sweep folder).
        self.new = False

    @property
    def parts(self) -> Path:
        return self.path / PARTS

    @classmethod
    def open(cls, path: Path | str, sweep: Sweep) -> SweepFolder:
        """Create ``path`` for ``sweep``, or reopen it to resume the same sweep.

        Raises
        ------
        SweepError
            If ``path`` is not a sweep folder, holds a different sweep, or is in use.
        """
        path = Path(path)
        if path.exists() and not path.is_dir():
            raise SweepError(f"--out {path}: is a file, not a folder")
        new = manifest_of(sweep)
        have = path / MANIFEST
        if path.is_dir() and not have.exists() and any(path.iterdir()):
            raise SweepError(f"--out {path}: the folder is not empty and holds no sweep "
                             f"({MANIFEST}); choose an empty or new folder")
        made = [p for p in (path / PARTS, path, *path.parents) if not p.exists()]
        try:
            (path / PARTS).mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise SweepError(f"--out {path}: cannot create the folder ({exc})") from None
        try:
            lock = _lock(path)
        except BaseException:
            _remove_folders(made)
            raise
        try:
            if have.exists():
                old = read_manifest(path)
                if old.get("hash") != new["hash"]:
                    changed = ", ".join(_changes(old.get("normalized", {}), new["normalized"]))
                    raise SweepError(
                        f"--out {path}: the folder holds sweep '{old.get('name')}' started from "
                        f"a different sweep file (changed: {changed}); resume it with the file "
                        "it was started with, or choose another --out")
                manifest = old
            else:
                write_text_atomic(have, json.dumps(new, indent=1) + "\n")
                manifest = new
            folder = cls(path, manifest, lock, made)
            folder.new = manifest is new
            folder._clean_temporaries()
        except BaseException:
            lock.close()
            raise
        return folder

    def discard(self) -> None:
        """Undo a new folder that nothing was written to: remove the manifest, the lock and
        the folders this session created (only if they are empty), then unlock."""
        if not self.new or self.part_files():
            self.close()
            return
        (self.path / MANIFEST).unlink(missing_ok=True)
        (self.path / LOCK).unlink(missing_ok=True)
        self.close()
        _remove_folders(self.made)

    def close(self) -> None:
        if self._lock is not None:
            self._lock.close()
            self._lock = None

    def _clean_temporaries(self) -> None:
        """Remove what a SIGKILL may have left mid-write (we hold the lock: no writer)."""
        for tmp in self.parts.glob(".*.tmp"):
            tmp.unlink(missing_ok=True)

    def part_files(self) -> list[Path]:
        return sorted(self.parts.glob("part-*.parquet"))

    def done_runs(self, warn: Callable[[str], None] | None = None) -> set[int]:
        """Runs that a (usable) part file holds.

        ``warn``: repair instead of raising: a damaged part file is moved to
        ``parts/rejected/`` (so that its runs run again) and ``warn`` is told which and why.
        """
        done: set[int] = set()
        n, swept = self.manifest["runs"], self.manifest["swept"]
        for part in self.part_files():
            try:
                table = read_part(part, n, swept)
            except DamagedPart as exc:
                if warn is None:
                    raise
                self._reject(exc, warn)
                continue
            done.update(table["run"].to_pylist())
        return done

    def _reject(self, damaged: DamagedPart, warn: Callable[[str], None]) -> None:
        rejected = self.parts / REJECTED
        try:
            rejected.mkdir(exist_ok=True)
            os.replace(damaged.path, rejected / damaged.path.name)
        except OSError as exc:
            raise SweepError(f"{damaged.path}: damaged part file: {damaged.reason}; cannot "
                             f"move it aside ({_reason(exc)}): delete it and run again"
                             ) from None
        warn(f"{damaged.path}: {damaged.reason}; moved to {rejected}{os.sep} and its runs "
             "will run again")

    def write_part(self, sweep_keys: Sequence[str], rows: Sequence[Mapping[str, Any]]) -> Path:
        """Write one batch's rows as a new part file (atomically)."""
        import pyarrow.parquet as pq

        table = rows_table(sweep_keys, rows)
        buf = io.BytesIO()
        pq.write_table(table, buf)
        first = min(int(r["run"]) for r in rows)
        path = self.parts / f"part-{first:07d}-{uuid.uuid4().hex[:8]}.parquet"
        write_bytes_atomic(path, buf.getvalue())
        return path

    def read_parts(self) -> Any:
        """Every row written so far, one per run, sorted by run (a ``pyarrow.Table``)."""
        return merge_tables(self.manifest["swept"], self.part_files(), self.manifest["runs"])

    def write_results(self) -> Any:
        """Merge the parts into ``results.parquet`` (atomically); return the table."""
        import pyarrow.parquet as pq

        table = self.read_parts()
        n = self.manifest["runs"]
        runs = table["run"].to_pylist()
        if runs != list(range(n)):
            missing = sorted(set(range(n)) - set(runs))
            raise SweepError(f"{self.path}: {len(missing)} of {n} runs missing "
                             f"(first: {missing[:5]}); run the sweep again to finish it")
        table = table.replace_schema_metadata({META_KEY: json.dumps(self.manifest).encode()})
        buf = io.BytesIO()
        pq.write_table(table, buf)
        write_bytes_atomic(self.path / RESULTS, buf.getvalue())
        return table


def _remove_folders(made: Sequence[Path]) -> None:
    """Remove the folders in ``made`` (deepest first) that are empty."""
    for folder in made:
        try:
            folder.rmdir()
        except OSError:
            return


def _lock(path: Path) -> Any:
    """An exclusive lock on ``path/.lock`` held by the returned open file.

    A POSIX record lock (``lockf``): it belongs to this process alone, so forked workers do
    not hold it, and it goes when the process dies, even by SIGKILL. The file is opened
    without following a symbolic link (a link could make the pid overwrite another file).
    """
    lock = path / LOCK
    flags = os.O_RDWR | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(lock, flags, 0o644)
    except IsADirectoryError:
        raise SweepError(f"--out {path}: {LOCK} is a folder, not a lock file; delete it "
                         f"(rmdir {lock}) and run again") from None
    except OSError as exc:
        if lock.is_symlink():
            raise SweepError(f"--out {path}: {LOCK} is a symbolic link, not a lock file; "
                             f"delete it (rm {lock}) and run again") from None
        raise SweepError(f"--out {path}: cannot open the lock file {lock} ({_reason(exc)})"
                         ) from None
    fh = os.fdopen(fd, "r+")  # held until SweepFolder.close
    try:
        import fcntl
    except ImportError:  # pragma: no cover - no advisory locks (Windows)
        return fh
    try:
        fcntl.lockf(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        fh.seek(0)
        holder = shorten(fh.read(40).strip(), 20) or "?"
        fh.close()
        raise SweepError(f"--out {path}: in use by another clmpc sweep (pid {holder}); "
                         "wait for it to finish or stop it") from None
    fh.seek(0)
    fh.truncate()
    fh.write(str(os.getpid()))
    fh.flush()
    return fh


def arrow_type(key: str) -> Any:
    """The column type of a swept key, from its kind in the parameter spec."""
    import pyarrow as pa

    kind = SPEC_BY_KEY[key].kind
    return {
        "float": pa.float64(), "int": pa.int64(), "bool": pa.bool_(),
        "choice": pa.string(), "text": pa.string(), "changes": pa.string(),
        "vector": pa.list_(pa.float64()), "segments": pa.list_(pa.list_(pa.float64())),
    }[kind]


def column_value(key: str, value: Any) -> Any:
    """A swept value as stored: vectors as lists, plant changes as JSON ``[[t, [W…]], …]``."""
    if SPEC_BY_KEY[key].kind == "changes":
        return json.dumps(jsonable(value))
    return jsonable(value)


def rows_table(sweep_keys: Sequence[str], rows: Sequence[Mapping[str, Any]]) -> Any:
    """Rows → a table: ``run, status, error``, the swept keys, then every metric.

    A metric that is null in every row of the batch is typed float64 (every nullable metric
    is a number) and an empty list column ``list<float64>``, so parts always merge.
    """
    import pyarrow as pa

    names = list(LEAD) + list(sweep_keys)
    for row in rows:
        names += [k for k in row if k not in names]
    arrays = []
    for name in names:
        values = [row.get(name) for row in rows]
        if name in sweep_keys:
            arrays.append(pa.array([column_value(name, v) for v in values],
                                   type=arrow_type(name)))
        elif name in LEAD:
            arrays.append(pa.array(values, type=pa.int64() if name == "run" else pa.string()))
        else:
            arrays.append(_metric_array(values))
    return pa.table(arrays, names=names)


def _metric_array(values: list[Any]) -> Any:
    import pyarrow as pa

    arr = pa.array(values)
    if pa.types.is_null(arr.type):
        return arr.cast(pa.float64())
    if pa.types.is_list(arr.type) and pa.types.is_null(arr.type.value_type):
        return arr.cast(pa.list_(pa.float64()))
    return arr


def merge_tables(sweep_keys: Sequence[str], parts: Iterable[Path], n_runs: int | None = None
                 ) -> Any:
    """Concatenate part files, one row per run, sorted by run.

    A run held by several parts (a batch written twice) keeps the row of the part whose file
    name sorts first, whatever the order of ``parts``: the choice is the same every time.
    With ``n_runs`` every part is checked (:func:`read_part`) and a damaged one raises
    :class:`DamagedPart`.
    """
    import numpy as np
    import pyarrow as pa
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    parts = sorted(parts, key=lambda p: Path(p).name)
    if n_runs is None:
        tables = [pq.read_table(p, use_threads=False) for p in parts]
    else:
        tables = [read_part(Path(p), n_runs, sweep_keys) for p in parts]
    if not tables:
        return rows_table(sweep_keys, []).slice(0, 0)
    names = list(LEAD) + list(sweep_keys)
    for t in tables:
        names += [n for n in t.column_names if n not in names]
    try:
        table = pa.concat_tables(tables, promote_options="default").select(names)
    except (pa.ArrowException, KeyError) as exc:
        where = Path(parts[0]).parent
        raise SweepError(f"{where}: the part files do not fit together ({_reason(exc)}); "
                         "move the odd one aside (or delete it) and run the sweep again"
                         ) from None
    runs = table["run"].to_numpy()
    _, first = np.unique(runs, return_index=True)
    if len(first) != len(runs):
        table = table.take(pa.array(np.sort(first)))
    return table.take(pc.sort_indices(table["run"]))


def read_results(folder: Path | str) -> tuple[Any, dict[str, Any], bool]:
    """``(table, manifest, complete)`` of a sweep folder: ``results.parquet`` when the sweep
    finished, else the parts written so far.

    Raises
    ------
    SweepError
        Not a sweep folder, or a damaged manifest, part file or ``results.parquet`` (one
        line naming the file, what is wrong and what to do).
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    folder = Path(folder)
    manifest = read_manifest(folder)
    n, swept = manifest["runs"], manifest["swept"]
    results = folder / RESULTS
    if results.exists():
        fix = "delete it and run the sweep again to merge it anew from the part files"
        try:
            table = pq.read_table(results, use_threads=False)
        except (OSError, pa.ArrowException) as exc:
            raise SweepError(f"{results}: cannot be read ({_reason(exc, results)}); {fix}"
                             ) from None
        problem = _rows_problem(table, n, swept)
        if problem is None and table["run"].to_pylist() != list(range(n)):
            problem = f"does not hold runs 0 … {n - 1} once each"
        if problem:
            raise SweepError(f"{results}: damaged: {problem}; {fix}")
    else:
        table = merge_tables(swept, sorted((folder / PARTS).glob("part-*.parquet")), n)
    return table, manifest, table.num_rows == n
