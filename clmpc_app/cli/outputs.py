"""The output files of ``clmpc run`` (``--record``, ``--metrics``, ``--export``): checked up
front, written at the end, every failure an :class:`OutputError` (one line, exit 2)."""

from __future__ import annotations

import argparse
import errno
import json
from pathlib import Path
from typing import Any

from ..analysis import compare
from ..core.params import Params
from ..outputs import export
from .args import check_output
from .errors import UserError, shown


class OutputError(UserError):
    """Writing an output file failed (full disk, no permission, read-only file system...)."""

    def __init__(self, flag: str, path: Path, exc: BaseException, existed: bool) -> None:
        super().__init__(flag, str(path))
        self.flag, self.path, self.exc, self.existed = flag, path, exc, existed

    def __str__(self) -> str:
        exc = self.exc
        if isinstance(exc, OSError) and exc.strerror:
            code = errno.errorcode.get(exc.errno or 0)
            why = f"{exc.strerror} ({code})" if code else exc.strerror
        else:
            why = str(exc) or type(exc).__name__
        kept = "the previous file is unchanged" if self.existed else "no file was written"
        return f"{self.flag} {shown(self.path)}: cannot write: {why}; {kept}"


def open_recording(path: Path, params: Params) -> Any:
    """A rerun recorder writing ``path``. rerun is imported here, at the first sample of a
    run that records, so that the runs that do not record never load it (start-up time)."""
    from ..outputs.recording import Recorder

    return Recorder.to_file(path, params)


class Output:
    """One output of ``clmpc run``; :meth:`guard` turns its failures into :class:`OutputError`."""

    def __init__(self, flag: str, path: Path) -> None:
        self.flag, self.path = flag, path
        self.existed = path.exists()

    def error(self, exc: BaseException) -> OutputError:
        return OutputError(self.flag, self.path, exc, self.existed)


class FileRecorder:
    """``--record``: the rerun recorder, opened at the first sample (so that a run stopped or
    refused during setup leaves an existing recording alone)."""

    def __init__(self, out: Output, params: Params) -> None:
        self.out, self.params = out, params
        self.recorder: Any = None

    def log(self, rec: Any) -> None:
        try:
            if self.recorder is None:
                self.recorder = open_recording(self.out.path, self.params)
            self.recorder.log(rec)
        except (OSError, RuntimeError) as exc:  # rerun's failures are RuntimeErrors
            raise self.out.error(exc) from None

    def close(self, reason: str | None, discard: bool = False,
              metrics: dict[str, Any] | None = None) -> None:
        """Close the recording; ``metrics`` (those of ``--metrics``) go in its run summary."""
        if self.recorder is None:
            return
        try:
            if metrics is not None:
                self.recorder.set_metrics(metrics)
            self.recorder.close(reason, discard=discard)
        except (OSError, RuntimeError) as exc:
            raise self.out.error(exc) from None


def run_outputs(args: argparse.Namespace) -> dict[str, Output]:
    """The validated outputs of ``clmpc run`` by flag; nothing is created yet."""
    outs = {}
    for flag, value, suffixes in (("--record", args.record, (".rrd",)),
                                  ("--metrics", args.metrics, (".json",)),
                                  ("--export", args.export, (".npz", ".csv"))):
        path = check_output(value, flag, suffixes)
        if path is not None:
            outs[flag] = Output(flag, path)
    return outs


def write_compare_outputs(outs: dict[str, Output], comparison: Any, main: str,
                           recorder: CompareRecorder | None, interrupted: bool,
                           reason: str | None) -> list[OutputError]:
    """Metrics document, one export per controller, then the end of the recording."""
    failures: list[OutputError] = []
    if "--metrics" in outs:
        try:
            export.write_text_atomic(outs["--metrics"].path,
                                     json.dumps(comparison.document(), indent=2) + "\n")
        except OSError as exc:
            failures.append(outs["--metrics"].error(exc))
    if "--export" in outs:
        out = outs["--export"]
        for run_ in comparison.runs:
            path = out.path if run_.controller == main else \
                compare.compared_export(out.path, run_.controller)
            try:
                export.write_columns(path, run_.result.columns,
                                     complete=not (run_.result.diverged or interrupted),
                                     plant=run_.result.params["plant.model"])
            except OSError as exc:
                failures.append(Output(out.flag, path).error(exc))
    if recorder is not None:
        try:
            recorder.finish(comparison, reason)
        except OutputError as exc:
            failures.append(exc)
    return failures


class CompareRecorder:
    """``--record`` of a comparison: the main run as usual, the compared runs under
    ``/compare/<controller>/``, the table rows as ``/events`` at the end."""

    def __init__(self, out: Output, params: Params) -> None:
        self.out, self.params = out, params
        self.recorder: Any = None

    def log(self, controller: str, rec: Any) -> None:
        try:
            if self.recorder is None:
                self.recorder = open_recording(self.out.path, self.params)
            if controller == self.params["controller"]:
                self.recorder.log(rec)
            else:
                self.recorder.log_compared(controller, rec)
        except (OSError, RuntimeError) as exc:
            raise self.out.error(exc) from None

    def finish(self, comparison: Any, reason: str | None) -> None:
        if self.recorder is None:
            return
        try:
            main = comparison.runs[0].metrics
            self.recorder.set_metrics(main)
            self.recorder.log_comparison_table(comparison.table().splitlines(),
                                               main["duration_s"], main["steps"] - 1)
            self.recorder.close(reason)
        except (OSError, RuntimeError) as exc:
            raise self.out.error(exc) from None

    def close(self, reason: str | None, discard: bool = False) -> None:
        if self.recorder is not None:
            try:
                self.recorder.close(reason, discard=discard)
            except (OSError, RuntimeError) as exc:
                raise self.out.error(exc) from None


def write_outputs(outs: dict[str, Output], m: dict[str, Any], writer: Any,
                   recorder: FileRecorder | None, result: Any,
                   reason: str | None) -> list[OutputError]:
    """Metrics, export, then the end of the recording; every one is tried."""
    failures: list[OutputError] = []
    complete = not (result.diverged or result.interrupted)
    if "--metrics" in outs:
        try:
            export.write_text_atomic(outs["--metrics"].path, json.dumps(m, indent=2) + "\n")
        except OSError as exc:
            failures.append(outs["--metrics"].error(exc))
    if writer is not None:
        try:
            writer.close(complete)
        except OSError as exc:
            failures.append(outs["--export"].error(exc))
    if recorder is not None:
        try:
            recorder.close(reason, metrics=m)
        except OutputError as exc:
            failures.append(exc)
    return failures


