"""The ``clmpc`` command: ``run``, ``serve`` and ``presets`` (docs/contracts.md).

User errors print one ``error:`` line on stderr and exit with status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading
import tomllib
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NoReturn

from . import presets
from .core.params import ParamError, Params, get_spec

EXIT_USAGE = 2


class UserError(Exception):
    """A mistake in what the user asked for; printed as one ``error:`` line."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:  # one line, no usage dump
        raise UserError(f"{message} (see '{self.prog} --help')")


def parse_set(item: str) -> tuple[str, Any]:
    """Parse one ``--set KEY=VALUE``; VALUE is TOML, a bare word is a string."""
    if "=" not in item:
        raise UserError(f"--set {item!r}: expected KEY=VALUE, e.g. switch.eps_tol=0.05")
    key, text = (s.strip() for s in item.split("=", 1))
    if not key:
        raise UserError(f"--set {item!r}: the key is empty")
    try:
        get_spec(key)
    except ParamError as exc:
        raise UserError(f"--set {key}: {exc}") from None
    if not text:
        raise UserError(f"--set {key}: the value is empty")
    try:
        value = tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        if text.replace("_", "").replace("-", "").isalnum():
            value = text
        else:
            raise UserError(f"--set {key}={text}: not a TOML value (numbers like 0.05, lists "
                            "like [1.0, 2.0], true/false, or a bare word)") from None
    return key, value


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
    if path is None:
        return None
    p = Path(path)
    if p.suffix.lower() not in suffixes:
        raise UserError(f"{flag} {path}: the file must end in {' or '.join(suffixes)}")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise UserError(f"{flag} {path}: folder '{parent}' does not exist")
    if p.is_dir():
        raise UserError(f"{flag} {path}: is a folder")
    if not os.access(parent, os.W_OK) or (p.exists() and not os.access(p, os.W_OK)):
        raise UserError(f"{flag} {path}: not writable")
    return p


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="clmpc", description="Concurrent Learning Adaptive MPC on wing rock.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    run = sub.add_parser("run", help="run a preset to the end, headless")
    run.add_argument("preset", help="built-in preset name, saved user preset or a .toml file")
    run.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                     help="override a parameter, e.g. --set switch.eps_tol=0.05 (repeatable)")
    run.add_argument("--duration", type=float, metavar="S", help="simulated time, s")
    run.add_argument("--record", metavar="FILE.rrd", help="write a rerun recording")
    run.add_argument("--metrics", metavar="FILE.json", help="write the metrics JSON")
    run.add_argument("--export", metavar="FILE.npz|FILE.csv", help="write one row per sample")
    run.add_argument("--quiet", action="store_true", help="no progress bar and no summary")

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
    serve.add_argument("--paused", action="store_true", help="start paused")

    sub.add_parser("presets", help="list the built-in presets")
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


class _StopOnSignal:
    """SIGINT / SIGTERM during ``clmpc run``: stop cleanly at the next sample boundary.

    The first signal sets a flag that :meth:`check` (called after every record) turns into
    ``KeyboardInterrupt`` between samples, so ``finally:`` closes a consistent recording; a
    second signal interrupts at once. Handlers are installed only on the main thread and
    restored on exit.
    """

    def __init__(self) -> None:
        self.signum: int | None = None
        self._old: dict[int, Any] = {}

    def __enter__(self) -> _StopOnSignal:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)

    def _handle(self, signum: int, _frame: object) -> None:
        if self.signum is not None:
            raise KeyboardInterrupt
        self.signum = signum

    def check(self) -> None:
        if self.signum is not None:
            raise KeyboardInterrupt

    @property
    def reason(self) -> str | None:
        return None if self.signum is None else f"interrupted by {signal.Signals(self.signum).name}"


def cmd_run(args: argparse.Namespace) -> int:
    from . import export, metrics
    from .core.closed_loop import run

    params = apply_overrides(_load(args.preset), args.set, args.duration)
    record = _check_output(args.record, "--record", (".rrd",))
    metrics_path = _check_output(args.metrics, "--metrics", (".json",))
    export_path = _check_output(args.export, "--export", (".npz", ".csv"))

    recorder = None
    if record is not None:
        from .recording import Recorder

        recorder = Recorder.to_file(record, params)
    stop = _StopOnSignal()

    def on_record(rec: Any) -> None:
        if recorder is not None:
            recorder.log(rec)
        stop.check()

    with stop:
        try:
            result = run(params, on_record=on_record, progress=_progress_bar(args.quiet),
                         stop_on_interrupt=True)
        finally:
            if recorder is not None:
                recorder.close(stop.reason)
        m = metrics.compute(result)
        complete = not (result.diverged or result.interrupted)
        if metrics_path is not None:
            export.write_text_atomic(metrics_path, json.dumps(m, indent=2) + "\n")
        if export_path is not None:
            export.write_columns(export_path, result.columns, complete=complete)
    if result.interrupted:
        print(f"\ninterrupted at t = {m['duration_s']:.2f} s ({stop.reason or 'Ctrl-C'}); "
              "outputs written and marked incomplete", file=sys.stderr)
        return 130
    if not args.quiet:
        print(summary(m))
    return 0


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


def cmd_serve(args: argparse.Namespace) -> int:
    _check_port(args.port, "--port")
    _check_port(args.rerun_port, "--rerun-port")
    params = apply_overrides(_load(args.preset), args.set, None)
    record = _check_output(args.record, "--record", (".rrd",))
    from .dashboard import serve

    return serve(params, host=args.host, port=args.port, record=record,
                 rerun_port=args.rerun_port, paused=args.paused)


def cmd_presets(_args: argparse.Namespace) -> int:
    names = presets.builtin_names()
    width = max(len(n) for n in names)
    for name in names:
        p = presets.load(name)
        print(f"{name:<{width}}  {p['controller']:<8}  {p['description']}")
    user = presets.user_names()
    if user:
        print(f"\nuser presets in {presets.user_dir()}: {', '.join(user)}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
        handler = {"run": cmd_run, "serve": cmd_serve, "presets": cmd_presets}[args.command]
        return handler(args)
    except UserError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except ParamError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
