"""The ``clmpc`` command (docs/contracts.md): the parser and the dispatch to the subcommands'
modules (:mod:`.run`, :mod:`.serve`, :mod:`.list_presets`, :mod:`.list_plants`, :mod:`.figures`,
:mod:`.sweep`, :mod:`.tune`, :mod:`.view`).

User errors print one ``error:`` line on stderr and exit with status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable, Sequence

from ..core.params import ParamError
from ..core.plant_model import PlantError
from . import figures, list_plants, list_presets, run, serve, sweep, tune, view
from .errors import EXIT_USAGE, Parser, UserError, error_line

#: Subcommand → the function that carries it out (exit status).
COMMANDS: dict[str, Callable[[argparse.Namespace], int]] = {
    "run": run.cmd_run, "serve": serve.cmd_serve, "presets": list_presets.cmd_presets,
    "plants": list_plants.cmd_plants,
    "sweep": sweep.main, "figures": figures.main, "tune": tune.main, "view": view.cmd_view,
}


def build_parser() -> argparse.ArgumentParser:
    """The ``clmpc`` parser with every subcommand."""
    parser = Parser(prog="clmpc", description="Concurrent Learning Adaptive MPC on wing rock.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=Parser)
    for module in (run, serve, list_presets, list_plants, sweep, tune, figures, view):
        module.add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``clmpc`` with ``argv`` (default: the process's arguments); the exit status."""
    try:
        args = build_parser().parse_args(argv)
        return COMMANDS[args.command](args)
    except (UserError, ParamError, PlantError) as exc:
        print(error_line(exc), file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # the reader of our output left (``clmpc presets | head``): not an error of ours;
        # point stdout at /dev/null so that the interpreter's last flush stays quiet
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
