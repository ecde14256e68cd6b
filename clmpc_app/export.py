"""Writing run data: ``--export`` columns (npz, csv) and text files, atomically.

Every file is written to a temporary name beside its target and renamed into place, so a
reader never sees half a file. An export of a run that did not finish (diverged or
interrupted) carries ``complete = 0`` (npz) or a ``# incomplete`` first line (csv).
"""

from __future__ import annotations

import io
import os
import tempfile
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from .records import COLUMNS


def _atomic(path: Path, data: bytes) -> None:
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent or ".")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_text_atomic(path: Path, text: str) -> None:
    _atomic(path, text.encode("utf-8"))


def write_columns(path: Path, columns: Mapping[str, np.ndarray], complete: bool = True) -> None:
    """Write one row per sample with the columns of DESIGN.md section 3 (``.npz`` or ``.csv``)."""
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
    _atomic(path, buf.getvalue())
