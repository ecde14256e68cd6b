"""Where the runs of ``clmpc sweep`` and the trials of ``clmpc tune`` are computed: local
worker processes (``--workers N``) or a Dask cluster (``--scheduler ADDRESS`` with
``--connect-timeout SECONDS``). The options, their checks and the backend they choose are
written once here for both commands."""

from __future__ import annotations

import argparse
import os
from collections.abc import Callable, Mapping
from typing import Any

from ..core.text import show
from ..sweep.backends import CONNECT_TIMEOUT, DaskBackend, LocalBackend, connection_args
from ..sweep.spec import SweepError

#: Most local worker processes.
MAX_WORKERS = 1024
#: Longest ``--connect-timeout``, s.
MAX_CONNECT_TIMEOUT = 3600.0


def add_workers(parser: argparse.ArgumentParser, what: str) -> None:
    """Add ``--workers``, ``--scheduler`` and ``--connect-timeout``; ``what`` names the work
    ("runs", "trials") in the help."""
    parser.add_argument("--workers", type=int, metavar="N",
                        help=f"local worker processes for the {what} (default: the number "
                             "of cores)")
    parser.add_argument("--scheduler", metavar="ADDRESS",
                        help="run on a Dask cluster, e.g. tcp://127.0.0.1:8786")
    parser.add_argument("--connect-timeout", type=float, metavar="SECONDS",
                        default=CONNECT_TIMEOUT,
                        help=f"with --scheduler: seconds to reach the scheduler and hear it "
                             f"answer, and again for a worker to join "
                             f"(default {show(CONNECT_TIMEOUT)})")


def check_workers(args: argparse.Namespace, what: str) -> None:
    """Refuse out-of-range or conflicting options, before anything is created.

    Raises
    ------
    SweepError
        One line naming the option, what was wrong and what is allowed.
    """
    if args.workers is not None and not 1 <= args.workers <= MAX_WORKERS:
        raise SweepError(f"--workers {args.workers}: allowed 1 … {MAX_WORKERS}")
    if args.workers is not None and args.scheduler:
        raise SweepError(f"--workers and --scheduler exclude each other (on a Dask cluster "
                         f"its workers run the {what})")
    if not 0 < args.connect_timeout <= MAX_CONNECT_TIMEOUT:  # NaN fails too
        raise SweepError(f"--connect-timeout {show(args.connect_timeout)}: allowed more than "
                         f"0 … {show(MAX_CONNECT_TIMEOUT)} s")
    if args.scheduler is not None:
        connection_args(args.scheduler)  # the scheme, certificates for tls://


def default_workers() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def backend_factory(args: argparse.Namespace, warn: Callable[[str], None]
                    ) -> Callable[[Mapping[str, Any]], Any]:
    """The backend the options chose, as a function of the workers' start-up data."""
    workers = args.workers or default_workers()

    def backend(start: Mapping[str, Any]) -> Any:
        if args.scheduler:
            return DaskBackend(args.scheduler, start, timeout=args.connect_timeout, warn=warn)
        return LocalBackend(workers, start)

    return backend
