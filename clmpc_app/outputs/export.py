"""Writing run data: ``--export`` columns (npz, csv) and text files, atomically.

Rows are written as the run produces them (:class:`ColumnWriter`), so an export never has to
fit in memory: a csv goes to a temporary file beside its target, an npz's columns to one
temporary file each (in a ``.NAME.XXXXXXXX.parts`` folder beside it) that :meth:`close`
packs into the zip. Only :meth:`ColumnWriter.close` puts the file in place (write, fsync,
rename), so a reader never sees half a file, and a run that fails or is killed leaves the
previous file as it was. An export of a run that did not finish (diverged or interrupted)
carries ``complete = 0`` (npz) or a ``# incomplete`` first line (csv).
"""

from __future__ import annotations

import io
import shutil
import tempfile
import zipfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import BinaryIO

import numpy as np

from ..core.records import COLUMNS, PLANT_MEMBER, basis_length
from ..core.records import columns as columns_for
from ..support.atomic import AtomicFile, writable_target, write_text_atomic

__all__ = ["SUFFIXES", "ColumnWriter", "write_columns", "write_text_atomic"]

SUFFIXES = (".npz", ".csv")
INCOMPLETE_LINE = b"# incomplete: the run stopped early\n"
_COPY_BLOCK = 1 << 20


class ColumnWriter:
    """An ``--export`` file written chunk by chunk, put in place by :meth:`close`.

    Parameters
    ----------
    path
        Target ``.npz`` or ``.csv`` (a symbolic link is followed). Nothing is created before
        the first :meth:`write` or :meth:`close`.
    columns
        Column names, in order (the contract's :data:`COLUMNS`, or
        :func:`~clmpc_app.core.records.columns` of the plant's basis length).
    plant
        The run's ``plant.model``; an ``.npz`` stores it as ``plant_model`` (a 0-d string
        array) so that ``clmpc figures`` labels the run with its plant. None: not stored.

    Raises
    ------
    ValueError
        For any other suffix.
    OSError
        From :meth:`write` / :meth:`close` when the disk is full, the folder unwritable, ...;
        the temporary files are removed first and the target is left as it was.
    """

    def __init__(self, path: Path | str, columns: Sequence[str] = COLUMNS,
                 plant: str | None = None) -> None:
        self.path = Path(path)
        self.plant = plant
        self.suffix = self.path.suffix.lower()
        if self.suffix not in SUFFIXES:
            raise ValueError(f"unsupported export suffix {self.path.suffix!r}")
        self.columns = tuple(columns)
        self.rows = 0
        self._csv: AtomicFile | None = None
        self._parts: Path | None = None
        self._spools: list[BinaryIO] = []
        self._closed = False

    # ------------------------------------------------------------------ writing
    def write(self, chunk: Mapping[str, np.ndarray]) -> None:
        """Append the rows of ``chunk`` (one equally long float array per column)."""
        if self._closed:
            raise ValueError(f"{self.path}: the export is closed")
        try:
            self._open()
            n = len(chunk[self.columns[0]])
            if n == 0:
                return
            if self.suffix == ".csv":
                assert self._csv is not None
                data = np.column_stack([np.asarray(chunk[c], dtype=np.float64)
                                        for c in self.columns])
                buf = io.BytesIO()
                np.savetxt(buf, data, delimiter=",", fmt="%.10g")
                self._csv.write(buf.getvalue())
            else:
                for fh, c in zip(self._spools, self.columns, strict=True):
                    fh.write(np.ascontiguousarray(chunk[c], dtype="<f8").tobytes())
            self.rows += n
        except BaseException:
            self.discard()
            raise

    def close(self, complete: bool = True) -> Path:
        """Put the file in place (incomplete runs marked so); return the file written."""
        if self._closed:
            raise ValueError(f"{self.path}: the export is closed")
        try:
            self._open()
            if self.suffix == ".csv":
                target = self._close_csv(complete)
            else:
                target = self._close_npz(complete)
        except BaseException:
            self.discard()
            raise
        self._cleanup()
        return target

    def discard(self) -> None:
        """Drop what was written; the target is left as it was. Idempotent."""
        if self._csv is not None and not self._csv.done:
            self._csv.discard()
        self._cleanup()

    # ------------------------------------------------------------------ internals
    def _open(self) -> None:
        if self.suffix == ".csv":
            if self._csv is None:
                self._csv = AtomicFile(self.path)
                self._csv.write(",".join(self.columns).encode() + b"\n")
        elif self._parts is None:
            target = writable_target(self.path)
            self._parts = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".parts",
                                                dir=target.parent))
            for i, _c in enumerate(self.columns):
                self._spools.append(open(self._parts / f"{i:02d}.f8", "w+b"))  # noqa: SIM115

    def _close_csv(self, complete: bool) -> Path:
        body = self._csv
        assert body is not None
        if complete:
            return body.commit()
        # The marker must come first, and whether the run completes is known only now.
        body.file.flush()
        with AtomicFile(self.path) as out, open(body.tmp, "rb") as src:
            out.write(INCOMPLETE_LINE)
            shutil.copyfileobj(src, out.file, _COPY_BLOCK)
        body.discard()
        return out.target

    def _close_npz(self, complete: bool) -> Path:
        with AtomicFile(self.path) as out, \
                zipfile.ZipFile(out.file, "w", zipfile.ZIP_STORED, allowZip64=True) as zf:
            for fh, c in zip(self._spools, self.columns, strict=True):
                fh.flush()
                fh.seek(0)
                _npy_member(zf, c, fh, self.rows, "<f8")
            with zf.open("complete.npy", "w") as member:
                np.lib.format.write_array(member, np.array(int(complete)), allow_pickle=False)
            if self.plant is not None:
                with zf.open(f"{PLANT_MEMBER}.npy", "w") as member:
                    np.lib.format.write_array(member, np.array(self.plant), allow_pickle=False)
        return out.target

    def _cleanup(self) -> None:
        self._closed = True
        for fh in self._spools:
            fh.close()
        self._spools = []
        if self._parts is not None:
            shutil.rmtree(self._parts, ignore_errors=True)
            self._parts = None


def _npy_member(zf: zipfile.ZipFile, name: str, src: BinaryIO, n: int, descr: str) -> None:
    """Write ``NAME.npy`` (a 1-D array of ``n`` values) into ``zf`` from raw bytes in ``src``."""
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(
        header, {"descr": descr, "fortran_order": False, "shape": (n,)})
    info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
    info.compress_type = zipfile.ZIP_STORED
    info.file_size = header.tell() + n * np.dtype(descr).itemsize   # zip64 decided from this
    with zf.open(info, "w") as member:
        member.write(header.getvalue())
        shutil.copyfileobj(src, member, _COPY_BLOCK)


def write_columns(path: Path | str, columns: Mapping[str, np.ndarray],
                  complete: bool = True, plant: str | None = None) -> Path:
    """Write one row per sample with the columns of docs/contracts.md (``.npz`` or ``.csv``);
    an ``.npz`` also names ``plant`` (the run's ``plant.model``) if given."""
    writer = ColumnWriter(path, columns_for(basis_length(list(columns))), plant)
    writer.write(columns)
    return writer.close(complete)
