"""``clmpc serve``: the live dashboard (viser) on a preset or lesson."""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import Any

from .args import add_set, apply_overrides, check_output, check_port, load_preset
from .errors import UserError
from .run import lesson_runner


def add_parser(sub: Any) -> argparse.ArgumentParser:
    """Add ``serve`` to the ``clmpc`` parser's subparsers."""
    serve = sub.add_parser("serve", help="start the live dashboard (viser)")
    serve.add_argument("preset", nargs="?", default="paper", help="preset to open (paper)")
    add_set(serve, "override a parameter (repeatable)")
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
    serve.add_argument("--tune", metavar="DIR",
                       help="open the Tune folder on the tune in DIR: its front, its Pareto "
                            "points to apply, Resume (docs/tuning.md)")
    serve.add_argument("--allow-origin", action="append", default=[], metavar="ORIGIN",
                       help="also accept browsers on this web origin, e.g. "
                            "https://proxy.example (repeatable; default: same origin only)")
    add_classroom(serve)
    return serve


def add_classroom(serve: argparse.ArgumentParser) -> None:
    """The classroom options of ``serve`` (clmpc_app/dashboard/classroom.py)."""
    group = serve.add_argument_group("classroom (docs/dashboard-security.md, 'Classroom')")
    group.add_argument("--classroom", action="store_true",
                       help="a teacher link that drives and a student link that follows "
                            "(two secrets; --host may then be any address)")
    group.add_argument("--max-private", type=int, metavar="N",
                       help="most private runs students may fork (default: 4 per core "
                            "beyond the first)")
    group.add_argument("--token-file", metavar="FILE",
                       help="keep the two secrets in FILE (created 0600) so that a restart "
                            "keeps the links")


def check_classroom(args: argparse.Namespace) -> None:
    """Bad classroom options: one error line, status 2 (UserError)."""
    if not args.classroom:
        for flag, value in (("--max-private", args.max_private),
                            ("--token-file", args.token_file)):
            if value is not None:
                raise UserError(f"{flag} needs --classroom")
        return
    if args.max_private is not None and not 0 <= args.max_private <= 64:
        raise UserError(f"--max-private must be from 0 to 64, got {args.max_private}")
    for flag, value in (("--record", args.record), ("--rerun-port", args.rerun_port),
                        ("--sweep", args.sweep), ("--tune", args.tune)):
        if value is not None:
            raise UserError(f"{flag} cannot be used with --classroom")


def cmd_serve(args: argparse.Namespace) -> int:
    """Check the arguments, then serve until interrupted. viser is imported only here (it
    takes about half a second), so the other subcommands start without it."""
    check_port(args.port, "--port")
    check_port(args.rerun_port, "--rerun-port")
    check_classroom(args)
    params = apply_overrides(load_preset(args.preset), args.set, None)
    record = check_output(args.record, "--record", (".rrd",))
    os.environ.setdefault("RUST_LOG", "off")   # rerun's failures are reported in our words
    from ..dashboard import serve
    from ..dashboard.sweep_browser import SweepCatalog
    from ..dashboard.tune_view import TuneCatalog

    sweep = SweepCatalog(args.sweep) if args.sweep else None   # a bad DIR: an error line
    tune = TuneCatalog(args.tune) if args.tune else None
    lesson = getattr(lesson_runner(args.preset, params), "lesson", None)   # serve LESSON
    if args.classroom:
        from ..dashboard.classroom import serve_classroom

        return serve_classroom(params, host=args.host, port=args.port,
                               max_private=args.max_private,
                               token_file=Path(args.token_file) if args.token_file else None,
                               paused=args.paused, allow_origins=args.allow_origin,
                               lesson=lesson)
    return serve(params, host=args.host, port=args.port, record=record,
                 rerun_port=args.rerun_port, paused=args.paused,
                 allow_origins=args.allow_origin, sweep=sweep, lesson=lesson,
                 tune=tune)
