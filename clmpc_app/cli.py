"""The ``clmpc`` command: ``run``, ``serve`` and ``presets`` (docs/contracts.md).

User errors print one ``error:`` line on stderr and exit with status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import json
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NoReturn

from . import presets
from .atomic import resolve
from .core.params import ParamError, Params, get_spec
from .signals import SignalCatcher

EXIT_USAGE = 2


class UserError(Exception):
    """A mistake in what the user asked for; printed as one ``error:`` line."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:  # one line, no usage dump
        raise UserError(f"{message} (see '{self.prog} --help')")


#: Longest ``--set`` key looked up (the longest real one has 26 characters).
MAX_KEY_CHARS = 100


def parse_set(item: str) -> tuple[str, Any]:
    """Parse one ``--set KEY=VALUE``; VALUE is TOML, a bare word is a string."""
    if "=" not in item:
        raise UserError(f"--set {item!r}: expected KEY=VALUE, e.g. switch.eps_tol=0.05")
    key, text = (s.strip() for s in item.split("=", 1))
    if not key:
        raise UserError(f"--set {item!r}: the key is empty")
    if len(key) > MAX_KEY_CHARS:
        raise UserError(f"--set: a key of {len(key):,} characters is no parameter (keys are "
                        "dotted names like switch.eps_tol)")
    try:
        get_spec(key)
        # Validated later, with the other values (cross-field rules), by Params.replace.
        return key, presets.parse_value(text, key, validate=False)
    except ParamError as exc:
        raise UserError(f"--set {exc}") from None


def apply_overrides(params: Params, sets: Sequence[str], duration: float | None) -> Params:
    updates = dict(parse_set(s) for s in sets)
    if duration is not None:
        updates["sim.duration"] = duration
    if not updates:
        return params
    try:
        return params.replace(updates)
    except ParamError as exc:
        raise UserError(str(exc)) from None


def _check_output(path: str | None, flag: str, suffixes: tuple[str, ...]) -> Path | None:
    """Validate an output path up front; a symbolic link is followed (its target is replaced)."""
    if path is None:
        return None
    p = Path(path)
    if p.suffix.lower() not in suffixes:
        raise UserError(f"{flag} {path}: the file must end in {' or '.join(suffixes)}")
    try:
        _check_writable(p, flag)
    except OSError as exc:     # e.g. ENAMETOOLONG
        raise UserError(f"{flag} {shown(path)}: {exc.strerror or exc}") from None
    return p


def shown(text: object, limit: int = 120) -> str:
    """``text`` for a message: a long one keeps its start and end around "…"."""
    s = str(text)
    return s if len(s) <= limit else f"{s[:limit * 2 // 3]}…{s[-(limit // 3):]}"


def _check_writable(p: Path, flag: str) -> None:
    target = resolve(p)
    via = f" (a link to '{shown(target)}')" if p.is_symlink() else ""
    parent = target.parent
    if not parent.is_dir():
        raise UserError(f"{flag} {shown(p)}{via}: folder '{shown(parent)}' does not exist")
    if target.is_dir():
        raise UserError(f"{flag} {shown(p)}{via}: is a folder")
    if not os.access(parent, os.W_OK):
        raise UserError(f"{flag} {shown(p)}{via}: folder '{shown(parent)}' is not writable "
                        f"({_why_unwritable(parent)})")
    if target.exists() and not os.access(target, os.W_OK):
        raise UserError(f"{flag} {shown(p)}{via}: the file is not writable (no permission)")


def _why_unwritable(folder: Path) -> str:
    try:
        if os.statvfs(folder).f_flag & os.ST_RDONLY:
            return "read-only file system"
    except OSError:
        pass
    return "no permission"


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="clmpc", description="Concurrent Learning Adaptive MPC on wing rock.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    run = sub.add_parser("run", help="run a preset to the end, headless")
    run.add_argument("preset", nargs="?",
                     help="built-in preset name, saved user preset or a .toml file")
    run.add_argument("--from-sweep", metavar="DIR:RUN",
                     help="instead of PRESET: the parameters of run RUN of the sweep in DIR")
    run.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                     help="override a parameter, e.g. --set switch.eps_tol=0.05 (repeatable)")
    run.add_argument("--duration", type=float, metavar="S", help="simulated time, s")
    run.add_argument("--record", metavar="FILE.rrd", help="write a rerun recording")
    run.add_argument("--metrics", metavar="FILE.json", help="write the metrics JSON")
    run.add_argument("--export", metavar="FILE.npz|FILE.csv", help="write one row per sample")
    run.add_argument("--quiet", action="store_true", help="no progress bar and no summary")
    run.add_argument("--compare", metavar="CTRL[,CTRL...]",
                     help="also run these controllers on the same plant, command, initial "
                          "state and noise, and print a comparison table")

    serve = sub.add_parser("serve", help="start the live dashboard (viser)")
    serve.add_argument("preset", nargs="?", default="paper", help="preset to open (paper)")
    serve.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                       help="override a parameter (repeatable)")
    serve.add_argument("--host", default="127.0.0.1",
                       help="address to bind (127.0.0.1; anything else exposes the dashboard)")
    serve.add_argument("--port", type=int, default=8080, help="HTTP port (8080)")
    serve.add_argument("--record", metavar="FILE.rrd", help="record the session to a file")
    serve.add_argument("--rerun-port", type=int, metavar="N",
                       help="serve a live rerun gRPC stream on 127.0.0.1:N")
    serve.add_argument("--paused", action="store_true",
                       help="start paused (default: play at 1× when the first browser connects)")
    serve.add_argument("--sweep", metavar="DIR",
                       help="list the runs of the sweep in DIR and replay one (docs/sweeps.md)")
    serve.add_argument("--allow-origin", action="append", default=[], metavar="ORIGIN",
                       help="also accept browsers on this web origin, e.g. "
                            "https://proxy.example (repeatable; default: same origin only)")

    sub.add_parser("presets", help="list the built-in presets")
    from .sweep.cli import add_parser as add_sweep_parser

    add_sweep_parser(sub)
    from .figures import add_parser as add_figures_parser

    add_figures_parser(sub)
    return parser


def _check_port(port: int | None, flag: str) -> None:
    if port is not None and not 1 <= port <= 65535:
        raise UserError(f"{flag} {port}: a port must be in 1 … 65535")


def _progress_bar(quiet: bool):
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


class _StopOnSignal(SignalCatcher):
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


#: Samples one ``clmpc run`` may have unless ``CLMPC_MAX_SAMPLES`` says otherwise: a
#: streaming headless run holds about 64 bytes per sample (the simulation's time and command
#: tables), so about 0.7 GB at this budget (docs/reliability.md).
DEFAULT_MAX_SAMPLES = 10_000_000
BUDGET_ENV = "CLMPC_MAX_SAMPLES"


def sample_budget() -> int:
    """The sample budget: ``$CLMPC_MAX_SAMPLES`` or :data:`DEFAULT_MAX_SAMPLES`."""
    text = os.environ.get(BUDGET_ENV, "").strip()
    if not text:
        return DEFAULT_MAX_SAMPLES
    try:
        value = int(text.replace("_", "")) if len(text) <= 20 else -1
    except ValueError:
        value = -1
    if value < 1:
        raise UserError(f"{BUDGET_ENV}={text}: expected a whole number of samples >= 1, "
                        f"e.g. {BUDGET_ENV}=50000000")
    return value


def check_sample_budget(params: Params, runs: int = 1) -> int:
    """Refuse up front a command whose ``runs`` runs of ``params`` exceed the sample budget.

    Returns the budget. The count is sim.duration / sim.dt + 1 per run.
    """
    from .core.closed_loop import sample_count

    n, budget = sample_count(params), sample_budget()
    if n * runs > budget:
        each = f" in each of {runs} runs" if runs > 1 else ""
        raise UserError(
            f"sim.duration = {params['sim.duration']:g} s at sim.dt = {params['sim.dt']:g} s is "
            f"{n:,} samples{each}, over the sample budget of {budget:,} ({BUDGET_ENV}); raise "
            f"sim.dt, shorten the run (--duration) or set {BUDGET_ENV} higher")
    return budget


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


class _Output:
    """One output of ``clmpc run``; :meth:`guard` turns its failures into :class:`OutputError`."""

    def __init__(self, flag: str, path: Path) -> None:
        self.flag, self.path = flag, path
        self.existed = path.exists()

    def error(self, exc: BaseException) -> OutputError:
        return OutputError(self.flag, self.path, exc, self.existed)


class _FileRecorder:
    """``--record``: the rerun recorder, opened at the first sample (so that a run stopped or
    refused during setup leaves an existing recording alone)."""

    def __init__(self, out: _Output, params: Params) -> None:
        self.out, self.params = out, params
        self.recorder: Any = None

    def log(self, rec: Any) -> None:
        try:
            if self.recorder is None:
                from .recording import Recorder

                self.recorder = Recorder.to_file(self.out.path, self.params)
            self.recorder.log(rec)
        except (OSError, RuntimeError) as exc:  # rerun's failures are RuntimeErrors
            raise self.out.error(exc) from None

    def close(self, reason: str | None, discard: bool = False) -> None:
        if self.recorder is None:
            return
        try:
            self.recorder.close(reason, discard=discard)
        except (OSError, RuntimeError) as exc:
            raise self.out.error(exc) from None


def _outputs(args: argparse.Namespace) -> dict[str, _Output]:
    """The validated outputs of ``clmpc run`` by flag; nothing is created yet."""
    outs = {}
    for flag, value, suffixes in (("--record", args.record, (".rrd",)),
                                  ("--metrics", args.metrics, (".json",)),
                                  ("--export", args.export, (".npz", ".csv"))):
        path = _check_output(value, flag, suffixes)
        if path is not None:
            outs[flag] = _Output(flag, path)
    return outs


def cmd_run(args: argparse.Namespace) -> int:
    stop = _StopOnSignal()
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


def _run_compare(args: argparse.Namespace, stop: _StopOnSignal) -> int:
    """``clmpc run PRESET --compare CTRL,...``: the preset's controller and each listed one.

    Every run keeps its columns (the comparison needs them after the split), so the sample
    budget covers all runs together.
    """
    from . import compare

    params = apply_overrides(_run_base(args), args.set, args.duration)
    try:
        others = compare.parse_controllers(args.compare, params["controller"])
    except ParamError as exc:
        raise UserError(str(exc)) from None
    check_sample_budget(params, runs=1 + len(others))
    outs = _outputs(args)
    if "--record" in outs:
        os.environ.setdefault("RUST_LOG", "off")
    recorder = _CompareRecorder(outs["--record"], params) if "--record" in outs else None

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
    failures = _write_compare_outputs(outs, comparison, params["controller"], recorder,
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


def _write_compare_outputs(outs: dict[str, _Output], comparison: Any, main: str,
                           recorder: _CompareRecorder | None, interrupted: bool,
                           reason: str | None) -> list[OutputError]:
    """Metrics document, one export per controller, then the end of the recording."""
    from . import compare, export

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
                                     complete=not (run_.result.diverged or interrupted))
            except OSError as exc:
                failures.append(_Output(out.flag, path).error(exc))
    if recorder is not None:
        try:
            recorder.finish(comparison, reason)
        except OutputError as exc:
            failures.append(exc)
    return failures


class _CompareRecorder:
    """``--record`` of a comparison: the main run as usual, the compared runs under
    ``/compare/<controller>/``, the table rows as ``/events`` at the end."""

    def __init__(self, out: _Output, params: Params) -> None:
        self.out, self.params = out, params
        self.recorder: Any = None

    def log(self, controller: str, rec: Any) -> None:
        try:
            if self.recorder is None:
                from .recording import Recorder

                self.recorder = Recorder.to_file(self.out.path, self.params)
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


def _run_headless(args: argparse.Namespace, stop: _StopOnSignal) -> int:
    """``clmpc run``: stream the samples to the online metrics, the export and the recording.

    Nothing is held per sample but the simulation's own tables; outputs are put in place
    only at the end (the recording by its recorder), metrics and export before the recording
    is closed. A failed output is an :class:`OutputError` (exit 2), the others still written.
    """
    from . import export, metrics
    from .core.closed_loop import run
    from .core.records import Trace

    params = apply_overrides(_run_base(args), args.set, args.duration)
    lesson = _lesson(args.preset, params)   # a preset with a [lesson] table plays its steps
    budget = check_sample_budget(params)
    outs = _outputs(args)
    if "--record" in outs:
        os.environ.setdefault("RUST_LOG", "off")   # failures are reported here, in one line
    online = metrics.Online(params if lesson is None else lesson.lesson.steps[-1].params)
    writer = export.ColumnWriter(outs["--export"].path) if "--export" in outs else None

    def write_chunk(cols: dict[str, Any], _events: Any) -> None:
        assert writer is not None
        try:
            writer.write(cols)
        except OSError as exc:
            raise outs["--export"].error(exc) from None

    recorder = _FileRecorder(outs["--record"], params) if "--record" in outs else None

    def on_record(rec: Any) -> None:
        stop.running()
        if recorder is not None:
            recorder.log(rec)
        stop.check()

    sinks = [online.add] if writer is None else [online.add, write_chunk]
    _hook_lesson(lesson, recorder)
    try:
        result = (run if lesson is None else lesson)(
                     params, on_record=on_record, progress=_progress_bar(args.quiet),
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
    failures = _write_outputs(outs, m, writer, recorder, result, stop.reason)
    if failures:
        more = f" (also failed: {', '.join(f.flag for f in failures[1:])})" if failures[1:] \
            else ""
        raise UserError(f"{failures[0]}{more}")
    if result.interrupted:
        print(f"\ninterrupted at t = {m['duration_s']:.2f} s ({stop.reason or 'Ctrl-C'}); "
              "outputs written and marked incomplete", file=sys.stderr)
        return 130
    if not args.quiet:
        print(summary(m) if lesson is None else _lessons().summary(lesson, summary(m)))
    return 0


def _lessons() -> Any:
    from . import lessons

    return lessons


def _lesson(name: str | None, params: Params) -> Any:
    """A headless runner for ``name`` if it is a lesson (on the overridden ``params``)."""
    if name is None:
        return None
    try:
        lesson = _lessons().load(name)
        return None if lesson is None else _lessons().HeadlessRunner(lesson.with_params(params))
    except ParamError as exc:
        raise UserError(str(exc)) from None


def _hook_lesson(lesson: Any, recorder: _FileRecorder | None) -> None:
    """Each new run of a lesson (a reset) continues the recording as a new run."""
    if lesson is not None and recorder is not None:
        lesson.on_new_run = lambda p: recorder.recorder and recorder.recorder.new_run(p)


def _write_outputs(outs: dict[str, _Output], m: dict[str, Any], writer: Any,
                   recorder: _FileRecorder | None, result: Any,
                   reason: str | None) -> list[OutputError]:
    """Metrics, export, then the end of the recording; every one is tried."""
    from . import export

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
            recorder.close(reason)
        except OutputError as exc:
            failures.append(exc)
    return failures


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


def _load(name: str) -> Params:
    try:
        return presets.load(name)
    except ParamError as exc:
        raise UserError(str(exc)) from None


def _run_base(args: argparse.Namespace) -> Params:
    """``clmpc run``'s parameters before --set: PRESET, or --from-sweep DIR:RUN."""
    if (args.preset is None) == (args.from_sweep is None):
        raise UserError("run: give a PRESET or --from-sweep DIR:RUN (one of them)")
    if args.from_sweep is None:
        return _load(args.preset)
    from .sweep.cli import params_from_sweep

    return params_from_sweep(args.from_sweep)


def cmd_serve(args: argparse.Namespace) -> int:
    _check_port(args.port, "--port")
    _check_port(args.rerun_port, "--rerun-port")
    params = apply_overrides(_load(args.preset), args.set, None)
    record = _check_output(args.record, "--record", (".rrd",))
    from .dashboard import serve
    from .dashboard.sweep_browser import SweepCatalog

    sweep = SweepCatalog(args.sweep) if args.sweep else None   # a bad DIR: an error line
    lesson = getattr(_lesson(args.preset, params), "lesson", None)   # clmpc serve LESSON
    return serve(params, host=args.host, port=args.port, record=record,
                 rerun_port=args.rerun_port, paused=args.paused,
                 allow_origins=args.allow_origin, sweep=sweep, lesson=lesson)


def cmd_presets(_args: argparse.Namespace) -> int:
    names = presets.builtin_names()
    width = max(len(n) for n in names)
    from . import lessons

    for name in names:
        p = presets.load(name)
        lesson = lessons.load(name)
        about = p["description"] if lesson is None else f"lesson: {lesson.title}"
        print(f"{name:<{width}}  {p['controller']:<8}  {about}")
    user = presets.user_names()
    if user:
        print(f"\nuser presets in {presets.user_dir()}: {', '.join(user)}")
    return 0


#: Longest ``error:`` line printed, in characters (a longer message is cut and ends in "…").
MAX_ERROR_CHARS = 300


def error_line(message: object, limit: int = MAX_ERROR_CHARS) -> str:
    """``error: MESSAGE`` on one line (line breaks and control characters escaped), cut to
    ``limit`` characters with a final "…"."""
    raw = f"error: {message}"
    text = "".join(ch if ch.isprintable() else ascii(ch)[1:-1] for ch in raw[:limit + 1])
    return text if len(text) <= limit and len(raw) <= limit else text[:limit - 1] + "…"


def _cmd_figures(args: argparse.Namespace) -> int:
    from .figures import main as figures_main

    return figures_main(args)


def _cmd_sweep(args: argparse.Namespace) -> int:
    from .sweep.cli import main as sweep_main

    return sweep_main(args)


def main(argv: Sequence[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
        handler = {"run": cmd_run, "serve": cmd_serve, "presets": cmd_presets,
                   "sweep": _cmd_sweep, "figures": _cmd_figures}[args.command]
        return handler(args)
    except (UserError, ParamError) as exc:
        print(error_line(exc), file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
