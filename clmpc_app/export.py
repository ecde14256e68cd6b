"""Writing run data: ``--export`` columns (npz, csv) and text files, atomically.

Every file is written to a temporary name beside its target and renamed into place, so a
reader never sees half a file. An export of a run that did not finish (diverged or
interrupted) carries ``complete = 0`` (npz) or a ``# incomplete`` first line (csv).
"""

from __future__ import annotations

import io
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from .atomic import write_bytes_atomic, write_text_atomic
from .core.records import COLUMNS

__all__ = ["write_columns", "write_text_atomic"]


def write_columns(path: Path, columns: Mapping[str, np.ndarray], complete: bool = True) -> None:
    """Write one row per sample with the columns of docs/contracts.md (``.npz`` or ``.csv``)."""
    path = Path(path)
    data = np.column_stack([np.asarray(columns[c], dtype=float) for c in COLUMNS]) \
        if len(columns["t"]) else np.zeros((0, len(COLUMNS)))
    buf = io.BytesIO()
    if path.suffix.lower() == ".npz":
        np.savez(buf, **{c: data[:, i] for i, c in enumerate(COLUMNS)},
                 complete=np.array(int(complete)))
    elif path.suffix.lower() == ".csv":
        if not complete:
            buf.write(b"# incomplete: the run stopped early\n")
        np.savetxt(buf, data, delimiter=",", header=",".join(COLUMNS), comments="",
                   fmt="%.10g")
    else:
        raise ValueError(f"unsupported export suffix {path.suffix!r}")
    write_bytes_atomic(path, buf.getvalue())
