"""``clmpc sweep SWEEP.toml ...``, ``clmpc sweep summary DIR`` and ``--from-sweep DIR:RUN``.

Registered by :func:`add_parser` in the ``clmpc`` command (:mod:`.command`). Importing this
module is cheap: pyarrow, matplotlib and Dask load only when a sweep runs.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from ..core.params import Params
from ..sweep import spec, summary
from ..sweep.engine import run_sweep
from ..sweep.expand import params_of, run_spec
from ..sweep.spec import SweepError
from ..sweep.store import MANIFEST, RESULTS, read_manifest, sweep_of
from .args import add_quiet
from .workers import add_workers, backend_factory, check_workers


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``sweep`` subcommand to the ``clmpc`` parser's subparsers."""
    p = subparsers.add_parser(
        "sweep", help="run a grid / Monte Carlo sweep (resumable); 'sweep summary DIR' "
                      "summarises one",
        description="Run every run of SWEEP.toml into DIR (resumable: the same command "
                    "continues an interrupted sweep), or 'clmpc sweep summary DIR'.")
    p.add_argument("file", metavar="SWEEP.toml|summary",
                   help="a sweep file (or the name of a built-in one), or 'summary'")
    p.add_argument("dir", nargs="?", metavar="DIR", help="with 'summary': the sweep folder")
    p.add_argument("--out", metavar="DIR", help="sweep folder (default: sweeps/NAME)")
    add_workers(p, "runs")
    p.add_argument("--batch-size", type=int, metavar="N",
                   help="runs per task (default: about eight tasks per worker, at most 20)")
    add_quiet(p, "no progress bar and no summary text")
    return p


def _stderr(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def main(args: argparse.Namespace) -> int:
    """Run the ``sweep`` subcommand; user errors raise :class:`SweepError`."""
    if args.file == "summary":
        if args.dir is None:
            raise SweepError("sweep summary: give the sweep folder, e.g. "
                             "'clmpc sweep summary sweeps/NAME'")
        return summary_main(Path(args.dir), args.quiet)
    if args.dir is not None:
        raise SweepError(f"sweep: unexpected argument {args.dir!r} (one sweep file; the "
                         "folder is --out DIR)")
    return sweep_main(args)


def _check_options(args: argparse.Namespace) -> None:
    check_workers(args, "sweep")
    if args.batch_size is not None and not 1 <= args.batch_size <= 1000:
        raise SweepError(f"--batch-size {args.batch_size}: allowed 1 … 1000")


def sweep_main(args: argparse.Namespace) -> int:
    _check_options(args)
    sweep = spec.load(args.file)
    out = Path(args.out) if args.out else Path("sweeps") / sweep.name
    backend = backend_factory(args, warn=lambda m: _stderr(f"warning: {m}"))

    outcome = run_sweep(sweep, out, backend,
                        progress_stream=None if args.quiet else sys.stderr,
                        warn=lambda m: _stderr(f"warning: {m}"), size=args.batch_size,
                        note=None if args.quiet else _stderr)
    if outcome.interrupted:
        done = outcome.already_done + outcome.ran
        if not (out / MANIFEST).exists():  # a new folder, removed again: nothing ran
            _stderr(f"interrupted by {outcome.interrupted} before any run finished; nothing "
                    "was written")
            return 130
        _stderr(f"interrupted by {outcome.interrupted}: {done} of {outcome.total} runs are in "
                f"{out}; run the same command again to resume")
        return 130
    return summary_main(out, args.quiet, ran=outcome.ran)


def summary_main(folder: Path, quiet: bool, ran: int | None = None) -> int:
    result, index = summary.write(folder, reuse=ran == 0)
    if not quiet:
        print(summary.text(result))
        head = f"{ran} runs this time; " if ran is not None else ""
        where = folder / RESULTS if result["complete"] else folder / "parts"
        print(f"\n{head}rows: {where}; summary: {index}")
    return 0


def params_from_sweep(ref: str) -> Params:
    """The parameters of run RUN of the sweep in DIR, from ``"DIR:RUN"``."""
    folder, sep, run = ref.rpartition(":")
    if not sep or not folder or not run.strip().isdigit():
        raise SweepError(f"--from-sweep {ref!r}: expected DIR:RUN, e.g. sweeps/eps_tol_gamma:3")
    manifest = read_manifest(Path(folder))
    sweep = sweep_of(manifest, folder)
    return params_of(sweep, run_spec(sweep, int(run)))
