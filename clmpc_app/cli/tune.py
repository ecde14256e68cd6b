"""``clmpc tune TUNE.toml [--out DIR] [--workers N | --scheduler ADDRESS] [--trials N]``.

Registered by :func:`add_parser` in the ``clmpc`` command (:mod:`.command`). Importing this
module is cheap: Optuna, pyarrow, matplotlib and Dask load only when a tune runs.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from ..core.text import show
from ..sweep.spec import SweepError
from .args import add_quiet
from .workers import add_workers, backend_factory, check_workers

MAX_TRIALS = 100_000


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``tune`` subcommand to the ``clmpc`` parser's subparsers."""
    p = subparsers.add_parser(
        "tune", help="tune a preset for several objectives under constraints (Optuna; "
                     "resumable)",
        description="Tune the keys of TUNE.toml for its objectives under its constraints "
                    "over its robustness set, into DIR (the Optuna study DIR/study.db; the "
                    "same command resumes an interrupted tune).")
    p.add_argument("file", metavar="TUNE.toml", help="a tune file (or a built-in one's name)")
    p.add_argument("--out", metavar="DIR", help="tune folder (default: tunes/NAME)")
    add_workers(p, "trials")
    p.add_argument("--trials", type=int, metavar="N",
                   help="trials to complete in all (default: the file's trials)")
    add_quiet(p, "no progress bar and no summary text")
    return p


def _stderr(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def _check(args: argparse.Namespace) -> None:
    check_workers(args, "trials")
    if args.trials is not None and not 1 <= args.trials <= MAX_TRIALS:
        raise SweepError(f"--trials {args.trials}: allowed 1 … {MAX_TRIALS}")


def main(args: argparse.Namespace) -> int:
    """Run the ``tune`` subcommand; user errors raise :class:`SweepError` (exit 2)."""
    _check(args)
    from ..tune import spec
    from ..tune.engine import run_tune
    from ..tune.finish import finish

    tune = spec.load(args.file)
    out = Path(args.out) if args.out else Path("tunes") / tune.name
    warn = lambda m: _stderr(f"warning: {m}")  # noqa: E731
    note = None if args.quiet else _stderr
    backend = backend_factory(args, warn)

    outcome = run_tune(tune, out, backend, trials=args.trials,
                       progress_stream=None if args.quiet else sys.stderr, warn=warn,
                       note=note)
    if outcome.interrupted:
        _stderr(f"interrupted by {outcome.interrupted}: {outcome.already_done + outcome.ran} "
                f"of {outcome.total} trials are in {out}/study.db; run the same command "
                "again to resume")
        return 130
    results, checks, index = finish(tune, out, backend, True, warn, note)
    if not args.quiet:
        print(summary_text(tune, results, checks, outcome))
        print(f"\nstudy: {out}/study.db (optuna-dashboard sqlite:///{out.resolve()}/study.db)"
              f"; table: {index}")
    return 0


def summary_text(tune: Any, results: Any, checks: Any, outcome: Any) -> str:
    """The printed summary: counts, hypervolume, overhead and the Pareto points."""
    feas = sum(t.feasible for t in results.trials)
    lines = [f"{len(results.trials)} trials ({outcome.ran} this time), {feas} feasible, "
             f"{len(results.pareto)} Pareto; hypervolume "
             f"{show(results.hypervolume[-1] if results.hypervolume else 0.0)}"]
    if outcome.ran:
        lines.append(f"Optuna's time per trial {show(1e3 * outcome.optuna_s / outcome.ran, 3)}"
                     f" ms, simulation per trial {show(outcome.sim_s / outcome.ran, 3)} s")
    by = {v.number: v for v in checks}
    names = [o.name for o in tune.objectives]
    for i, t in enumerate(results.pareto):
        v = by.get(t.number)
        held = "" if v is None else (" · held-out " + ", ".join(
            f"{n} {show(x, 4)}" for n, x in zip(names, v.values, strict=True))
            + ("" if v.holds else " · FAILS " + "; ".join(v.failing)))
        vals = ", ".join(f"{n} {show(x, 4)}" for n, x in zip(names, t.values, strict=True))
        params = ", ".join(f"{k} {show(x, 4)}" for k, x in t.params.items())
        lines.append(f"  {i:02d} trial {t.number}: {params} · {vals}{held}")
    return "\n".join(lines)
