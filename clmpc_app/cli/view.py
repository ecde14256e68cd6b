"""``clmpc view FILE.rrd``: open a recording in the rerun viewer installed with rerun-sdk.

The native viewer where a display exists; else (or with ``--web``) rerun's web viewer bound
to 127.0.0.1, whose address is printed; it runs until Ctrl-C / SIGTERM. A missing,
unreadable or non-rrd file is one ``error:`` line and exit status 2.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

from ..support.signals import SignalCatcher
from .errors import UserError


class _Stop(SignalCatcher):
    """SIGINT / SIGTERM: stop the viewer (the loop below polls :attr:`signum`)."""


def add_parser(sub: Any) -> argparse.ArgumentParser:
    """Add ``view`` to the ``clmpc`` parser's subparsers."""
    p = sub.add_parser("view", help="open a recording in the rerun viewer")
    p.add_argument("file", metavar="FILE.rrd", help="a recording (clmpc run --record)")
    p.add_argument("--web", action="store_true",
                   help="the web viewer on 127.0.0.1 even where a display exists")
    return p


def cmd_view(args: argparse.Namespace) -> int:
    """Open ``args.file``; the viewer's exit status (0 after Ctrl-C in the web viewer)."""
    # rerun-sdk's package is imported here, so that the other subcommands never load it
    from ..outputs.recording import viewer

    try:
        path = viewer.check_rrd(Path(args.file))
        native = not args.web and viewer.has_display()
        if native:
            return subprocess.call(viewer.native_command(path))
        web, grpc = viewer.free_port(), viewer.free_port()
        command = viewer.web_command(path, web, grpc)
    except viewer.ViewerError as exc:
        raise UserError(str(exc)) from None
    env = {**os.environ, "RUST_LOG": os.environ.get("RUST_LOG", "warn")}
    with _Stop() as stop:
        proc = subprocess.Popen(command, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                env=env)
        try:
            if not viewer.wait_listening(web, 30.0, alive=lambda: proc.poll() is None):
                raise UserError(f"the rerun web viewer did not start (exit status "
                                f"{proc.poll()})")
            print(f"rerun web viewer: {viewer.viewer_url(web, grpc)}", flush=True)
            print("(bound to 127.0.0.1 only; Ctrl-C stops it)", file=sys.stderr, flush=True)
            while proc.poll() is None and stop.signum is None:
                with contextlib.suppress(subprocess.TimeoutExpired):
                    proc.wait(timeout=0.2)
        finally:
            if proc.poll() is None:
                proc.terminate()
                try:
                    proc.wait(timeout=5)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
    return 0
