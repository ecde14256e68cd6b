"""What a worker runs: one batch of runs of a sweep, each to a results row.

This module is what local worker processes and Dask workers import; it needs only the core
and the metrics (no pyarrow, matplotlib or Dask). A run that raises becomes a ``failed`` row
with its message; a run that diverges is a ``diverged`` row with its metrics. Nothing a run
does stops the batch.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
import threading
import time
from collections.abc import Mapping, Sequence
from typing import Any

from .. import __version__
from ..analysis import metrics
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


def init_local_worker(client: int) -> None:
    """Initializer of a local worker process (``client``: the client's pid).

    Ctrl-C is the client's to handle; and a worker never outlives its client, even one that
    was SIGKILLed (on Linux the kernel kills it, elsewhere a watchdog thread notices).
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    if sys.platform.startswith("linux"):
        try:
            ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
        except (OSError, AttributeError):
            _watch(client)
    else:
        _watch(client)
    if os.getppid() != client:  # the client died before the line above took effect
        os._exit(1)


#: prctl(2) option: the signal a process gets when its parent dies.
PR_SET_PDEATHSIG = 1


def _watch(client: int, every: float = 1.0) -> None:
    def watch() -> None:
        while True:
            time.sleep(every)
            if os.getppid() != client:
                os._exit(1)

    threading.Thread(target=watch, name="clmpc-client-watch", daemon=True).start()
