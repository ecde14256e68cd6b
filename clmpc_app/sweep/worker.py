"""What a worker runs: one batch of runs of a sweep, each to a results row.

This module is what local worker processes and Dask workers import; it needs only the core
and the metrics (no pyarrow, matplotlib or Dask). A run that raises becomes a ``failed`` row
with its message; a run that diverges is a ``diverged`` row with its metrics. Nothing a run
does stops the batch.
"""

from __future__ import annotations

import signal
from collections.abc import Mapping, Sequence
from typing import Any

from .. import __version__, metrics
from ..core.closed_loop import run as run_closed_loop
from ..core.params import Params

#: One run sent to a worker: its index and the values of the swept keys.
Item = tuple[int, Mapping[str, Any]]


def run_one(run: int, start: Params, values: Mapping[str, Any]) -> dict[str, Any]:
    """Run ``start`` with ``values`` applied; the row ``{run, status, error, **metrics}``."""
    try:
        result = run_closed_loop(start.replace(values))
        row = metrics.compute(result)
        status = "diverged" if result.diverged else "ok"
    except Exception as exc:  # a failed run is a row, never the end of the sweep
        return {"run": run, "status": "failed", "error": f"{type(exc).__name__}: {exc}"}
    return {"run": run, "status": status, "error": None, **row}


def run_batch(start: Mapping[str, Any], items: Sequence[Item]) -> list[dict[str, Any]]:
    """Run several runs of one sweep in a row (``start``: the base with ``[set]``, as a dict).

    One task per batch keeps the scheduling overhead per run small.
    """
    params = Params(start)
    return [run_one(run, params, values) for run, values in items]


def probe() -> dict[str, str]:
    """Versions a worker would run with (checked by the client before a Dask sweep)."""
    import numpy
    import osqp

    return {"clmpc": __version__, "numpy": numpy.__version__,
            "osqp": getattr(osqp, "__version__", "?")}


def init_local_worker() -> None:
    """Initializer of a local worker process: Ctrl-C is the client's to handle."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
