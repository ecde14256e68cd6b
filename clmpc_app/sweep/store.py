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
"""

from __future__ import annotations

import datetime
import io
import json
import os
import uuid
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from .. import __version__
from ..core.params import SPEC_BY_KEY
from ..support.atomic import write_bytes_atomic, write_text_atomic
from .spec import FORMAT, Sweep, SweepError, jsonable

MANIFEST = "manifest.json"
RESULTS = "results.parquet"
PARTS = "parts"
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
    path = Path(folder) / MANIFEST
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise SweepError(f"{folder}: not a sweep folder (no {MANIFEST})") from None
    except (OSError, ValueError) as exc:
        raise SweepError(f"{path}: cannot be read ({exc})") from None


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

    def __init__(self, path: Path, manifest: Mapping[str, Any], lock: Any) -> None:
        self.path = path
        self.manifest = dict(manifest)
        self._lock = lock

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
        try:
            (path / PARTS).mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise SweepError(f"--out {path}: cannot create the folder ({exc})") from None
        lock = _lock(path)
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
            folder = cls(path, manifest, lock)
            folder._clean_temporaries()
        except BaseException:
            lock.close()
            raise
        return folder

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

    def done_runs(self) -> set[int]:
        """Runs that a part file holds."""
        import pyarrow.parquet as pq

        done: set[int] = set()
        for part in self.part_files():
            # no reader threads: local workers are forked from this process afterwards
            table = pq.read_table(part, columns=["run"], use_threads=False)
            done.update(table["run"].to_pylist())
        return done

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
        return merge_tables(self.manifest["swept"], self.part_files())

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


def _lock(path: Path) -> Any:
    """An exclusive lock on ``path/.lock`` held by the returned open file.

    A POSIX record lock (``lockf``): it belongs to this process alone, so forked workers do
    not hold it, and it goes when the process dies, even by SIGKILL.
    """
    fh = open(path / ".lock", "a+")  # noqa: SIM115 - held until SweepFolder.close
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


def merge_tables(sweep_keys: Sequence[str], parts: Iterable[Path]) -> Any:
    """Concatenate part files, one row per run (the first written wins), sorted by run."""
    import numpy as np
    import pyarrow as pa
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    tables = [pq.read_table(p) for p in parts]
    if not tables:
        return rows_table(sweep_keys, []).slice(0, 0)
    names = list(LEAD) + list(sweep_keys)
    for t in tables:
        names += [n for n in t.column_names if n not in names]
    table = pa.concat_tables(tables, promote_options="default").select(names)
    runs = table["run"].to_numpy()
    _, first = np.unique(runs, return_index=True)
    if len(first) != len(runs):
        table = table.take(pa.array(np.sort(first)))
    return table.take(pc.sort_indices(table["run"]))


def read_results(folder: Path | str) -> tuple[Any, dict[str, Any], bool]:
    """``(table, manifest, complete)`` of a sweep folder: ``results.parquet`` when the sweep
    finished, else the parts written so far."""
    import pyarrow.parquet as pq

    folder = Path(folder)
    manifest = read_manifest(folder)
    results = folder / RESULTS
    if results.exists():
        table = pq.read_table(results)
    else:
        table = merge_tables(manifest["swept"], sorted((folder / PARTS).glob("part-*.parquet")))
    return table, manifest, table.num_rows == manifest["runs"]
