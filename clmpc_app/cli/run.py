"""``clmpc run``: a preset (or a lesson, or a sweep's run) headless to the end, with its
outputs; ``--compare`` runs other controllers beside it."""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
from typing import Any

from ..analysis import compare, metrics
from ..config import lessons
from ..core.closed_loop import run
from ..core.params import ParamError, Params
from ..core.records import Trace, columns
from ..outputs import export
from ..support.signals import SignalCatcher
from .args import (
    add_compare,
    add_duration,
    add_quiet,
    add_set,
    apply_overrides,
    check_sample_budget,
    load_preset,
)
from .errors import UserError
from .outputs import (
    CompareRecorder,
    FileRecorder,
    OutputError,
    run_outputs,
    write_compare_outputs,
    write_outputs,
)
from .sweep import params_from_sweep


def add_parser(sub: Any) -> argparse.ArgumentParser:
    """Add ``run`` to the ``clmpc`` parser's subparsers."""
    run_ = sub.add_parser("run", help="run a preset to the end, headless")
    run_.add_argument("preset", nargs="?",
                      help="built-in preset name, saved user preset or a .toml file")
    run_.add_argument("--from-sweep", metavar="DIR:RUN",
                      help="instead of PRESET: the parameters of run RUN of the sweep in DIR")
    add_set(run_)
    add_duration(run_)
    run_.add_argument("--record", metavar="FILE.rrd", help="write a rerun recording")
    run_.add_argument("--metrics", metavar="FILE.json", help="write the metrics JSON")
    run_.add_argument("--export", metavar="FILE.npz|FILE.csv", help="write one row per sample")
    add_quiet(run_, "no progress bar and no summary")
    add_compare(run_, "also run these controllers on the same plant, command, initial state "
                      "and noise, and print a comparison table")
    return run_


def progress_bar(quiet: bool):
    if quiet or not sys.stderr or not sys.stderr.isatty():
        return None
    last = [-1]

    def show(k: int, n: int) -> None:
        frac = k / n if n else 1.0
        if k == last[0]:
            return
        last[0] = k
        filled = int(frac * 30)
        sys.stderr.write(f"\r[{'#' * filled}{'.' * (30 - filled)}] {frac:5.1%}")
        if k >= n:
            sys.stderr.write("\n")
        sys.stderr.flush()

    return show


class StopOnSignal(SignalCatcher):
    """SIGINT / SIGTERM during ``clmpc run``, by phase (docs/reliability.md):

    - *setup* (until the first sample): stop at once (``KeyboardInterrupt``); nothing has
      been written yet;
    - *running*: stop at the next sample boundary: :meth:`check` (called after every record)
      turns the flag into ``KeyboardInterrupt``, which ``run()`` turns into an interrupted
      result; more signals change nothing;
    - *shutdown* (:meth:`shutdown`, writing the outputs): noted, never raised, so a second
      signal cannot skip writing the metrics, the export or the end of the recording.

    Handlers are installed only on the main thread and restored on exit.
    """

    def __init__(self) -> None:
        super().__init__()
        self.phase = "setup"
        self.started = False        # the first sample was emitted

    def handle(self, signum: int, first: bool) -> None:
        if self.phase == "setup":
            raise KeyboardInterrupt

    def running(self) -> None:
        if not self.started:
            self.started = True
            self.phase = "running"

    def shutdown(self) -> None:
        self.phase = "shutdown"

    def check(self) -> None:
        if self.signum is not None and self.phase == "running":
            raise KeyboardInterrupt

    @property
    def reason(self) -> str | None:
        return None if self.signum is None else f"interrupted by {self.signal_name}"


def cmd_run(args: argparse.Namespace) -> int:
    stop = StopOnSignal()
    with stop:
        try:
            if args.compare is not None:
                return _run_compare(args, stop)
            return _run_headless(args, stop)
        except KeyboardInterrupt:
            if stop.started:
                raise
            print(f"{stop.reason or 'interrupted'} during setup; nothing written",
                  file=sys.stderr)
            return 130


def _run_compare(args: argparse.Namespace, stop: StopOnSignal) -> int:
    """``clmpc run PRESET --compare CTRL,...``: the preset's controller and each listed one.

    Every run keeps its columns (the comparison needs them after the split), so the sample
    budget covers all runs together.
    """
    params = apply_overrides(run_base(args), args.set, args.duration)
    try:
        others = compare.parse_controllers(args.compare, params["controller"])
    except ParamError as exc:
        raise UserError(str(exc)) from None
    check_sample_budget(params, runs=1 + len(others))
    outs = run_outputs(args)
    if "--record" in outs:
        os.environ.setdefault("RUST_LOG", "off")
    recorder = CompareRecorder(outs["--record"], params) if "--record" in outs else None

    def on_record(controller: str, rec: Any) -> None:
        stop.running()
        if recorder is not None:
            recorder.log(controller, rec)
        stop.check()

    try:
        comparison = compare.run_comparison(params, others, on_record, stop_on_interrupt=True)
    except BaseException:
        stop.shutdown()
        if recorder is not None:
            with contextlib.suppress(OutputError):
                recorder.close("run failed", discard=True)
        raise
    stop.shutdown()
    interrupted = any(r.result.interrupted for r in comparison.runs)
    failures = write_compare_outputs(outs, comparison, params["controller"], recorder,
                                      interrupted, stop.reason)
    if failures:
        raise UserError(str(failures[0]))
    if interrupted:
        print(f"\ninterrupted ({stop.reason or 'Ctrl-C'}); outputs written and marked "
              "incomplete", file=sys.stderr)
        return 130
    if not args.quiet:
        print(comparison.table())
    return 0


def _run_headless(args: argparse.Namespace, stop: StopOnSignal) -> int:
    """``clmpc run``: stream the samples to the online metrics, the export and the recording.

    Nothing is held per sample but the simulation's own tables; outputs are put in place
    only at the end (the recording by its recorder), metrics and export before the recording
    is closed. A failed output is an :class:`OutputError` (exit 2), the others still written.
    """
    params = apply_overrides(run_base(args), args.set, args.duration)
    lesson = lesson_runner(args.preset, params)   # a preset with a [lesson] table plays its steps
    budget = check_sample_budget(params)
    outs = run_outputs(args)
    if "--record" in outs:
        os.environ.setdefault("RUST_LOG", "off")   # failures are reported here, in one line
    online = metrics.Online(params if lesson is None else lesson.lesson.steps[-1].params)
    writer = (export.ColumnWriter(outs["--export"].path, columns(params.plant.m),
                                  params["plant.model"])
              if "--export" in outs else None)

    def write_chunk(cols: dict[str, Any], _events: Any) -> None:
        assert writer is not None
        try:
            writer.write(cols)
        except OSError as exc:
            raise outs["--export"].error(exc) from None

    recorder = FileRecorder(outs["--record"], params) if "--record" in outs else None

    def on_record(rec: Any) -> None:
        stop.running()
        if recorder is not None:
            recorder.log(rec)
        stop.check()

    sinks = [online.add] if writer is None else [online.add, write_chunk]
    _hooklesson_runner(lesson, recorder)
    try:
        result = (run if lesson is None else lesson)(
                     params, on_record=on_record, progress=progress_bar(args.quiet),
                     stop_on_interrupt=True, trace=Trace(keep=False, sinks=sinks),
                     max_samples=budget)
    except BaseException as exc:
        stop.shutdown()
        if writer is not None:
            writer.discard()
        if recorder is not None:
            with contextlib.suppress(OutputError):
                recorder.close(f"run failed: {type(exc).__name__}", discard=True)
        raise
    stop.shutdown()
    m = online.finish(result)
    failures = write_outputs(outs, m, writer, recorder, result, stop.reason)
    if failures:
        more = f" (also failed: {', '.join(f.flag for f in failures[1:])})" if failures[1:] \
            else ""
        raise UserError(f"{failures[0]}{more}")
    if result.interrupted:
        print(f"\ninterrupted at t = {m['duration_s']:.2f} s ({stop.reason or 'Ctrl-C'}); "
              "outputs written and marked incomplete", file=sys.stderr)
        return 130
    if not args.quiet:
        print(summary(m) if lesson is None else lessons.summary(lesson, summary(m)))
    return 0


def lesson_runner(name: str | None, params: Params) -> Any:
    """A headless runner for ``name`` if it is a lesson (on the overridden ``params``)."""
    if name is None:
        return None
    try:
        lesson = lessons.load(name)
        return None if lesson is None else lessons.HeadlessRunner(lesson.with_params(params))
    except ParamError as exc:
        raise UserError(str(exc)) from None


def _hooklesson_runner(lesson: Any, recorder: FileRecorder | None) -> None:
    """Each new run of a lesson (a reset) continues the recording as a new run."""
    if lesson is not None and recorder is not None:
        lesson.on_new_run = lambda p: recorder.recorder and recorder.recorder.new_run(p)


def summary(m: dict[str, Any]) -> str:
    """A few human lines about a run's metrics."""
    def f(x: Any, spec: str = ".2f", unit: str = "") -> str:
        return "—" if x is None else f"{x:{spec}}{unit}"

    lines = [f"{m['preset']} ({m['controller']}): {m['duration_s']:.2f} s simulated, "
             f"{m['steps']} samples in {m['wall_s']:.3f} s "
             f"({f(m['realtime_factor'], '.0f')}x real time)"]
    if m["diverged"]:
        lines.append(f"DIVERGED at t = {m['duration_s']:.2f} s: the run was stopped")
    lines.append(f"full rank at {f(m['t_full_rank'], '.2f', ' s')}; switches to MPC at "
                 f"{_times(m['switch_times'])}; back to adaptive at "
                 f"{_times(m['switch_back_times'])}")
    if m["switch_times"]:
        lines.append(f"tracking RMS(phi - r): {f(m['rms_cmd_pre'])} deg before the switch, "
                     f"{f(m['rms_cmd_post'])} deg after; |W - W*| {f(m['w_err_at_switch'], '.3f')}"
                     f" at the switch, {f(m['w_err_final'], '.3f')} at the end")
    else:
        lines.append(f"tracking RMS(phi - r): {f(m['rms_cmd'])} deg; |W - W*| at the end "
                     f"{f(m['w_err_final'], '.3f')}")
    lines.append(f"max |p| {f(m['max_abs_p'], '.1f')} deg/s (excess {f(m['p_excess_max'])}; in "
                 f"MPC {f(m['p_excess_max_mpc'])}); delta excess in MPC "
                 f"{f(m['delta_excess_max_mpc'])} deg/s^2")
    lines.append(f"QP: {m['qp_solves']} solves, {m['qp_failures']} failures, median "
                 f"{f(m['qp_us_p50'], '.0f', ' us')}, p99 {f(m['qp_us_p99'], '.0f', ' us')}")
    return "\n".join(lines)


def _times(ts: list[float]) -> str:
    return ", ".join(f"{t:.2f} s" for t in ts) if ts else "never"


def run_base(args: argparse.Namespace) -> Params:
    """``clmpc run``'s parameters before --set: PRESET, or --from-sweep DIR:RUN."""
    if (args.preset is None) == (args.from_sweep is None):
        raise UserError("run: give a PRESET or --from-sweep DIR:RUN (one of them)")
    if args.from_sweep is None:
        return load_preset(args.preset)
    return params_from_sweep(args.from_sweep)


