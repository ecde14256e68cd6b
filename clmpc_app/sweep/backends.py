"""Where the batches run: local worker processes, or a Dask cluster through ``distributed``.

Both backends have the same three calls: :meth:`submit` a :class:`Batch`, :meth:`wait` for
some to finish (each comes back with its rows, a :class:`WorkerLost`, or the exception that
ended the task) and :meth:`close`. Retrying what a dead worker lost is the engine's job
(:mod:`.engine`), the same for both.

- :class:`LocalBackend`: a :class:`concurrent.futures.ProcessPoolExecutor` whose processes
  are forked from the client, which has already imported the core, so a (re)started worker is
  ready in milliseconds. A worker that dies breaks the whole pool: every batch in flight comes
  back as :class:`WorkerLost` and the next :meth:`submit` starts a fresh pool.
- :class:`DaskBackend`: a ``distributed.Client`` connected to a scheduler. Dask itself moves a
  dead worker's tasks elsewhere; a task that killed workers too often comes back as
  ``KilledWorker``, reported here as an attributed :class:`WorkerLost`.

Before a ``Client`` is made, :func:`check_address` refuses what cannot be a scheduler's
address (an unknown scheme, ``inproc://``, ``tls://`` without certificates) and
:func:`probe_scheduler` asks the address who it is, with a hard deadline: ``distributed``'s
own handshake waits without one, so an HTTP server (or anything else that accepts the
connection and never answers) would hold the client for ever.
"""

from __future__ import annotations

import asyncio
import concurrent.futures as cf
import multiprocessing
import os
import queue
import sys
import uuid
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Any

from .. import __version__
from ..core.text import shorten, show
from . import worker
from .spec import SweepError

Rows = list[dict[str, Any]]
BatchFn = Callable[[Mapping[str, Any], Sequence[worker.Item]], Rows]


@dataclass(slots=True)
class Batch:
    """Runs sent to a worker as one task.

    Attributes
    ----------
    attempts
        How many times a dead worker lost this batch.
    alone
        Run with nothing else in flight, so that a dead worker can only be this batch's doing.
    """

    items: list[worker.Item]
    attempts: int = 0
    alone: bool = False

    @property
    def runs(self) -> list[int]:
        return [run for run, _ in self.items]

    def singles(self) -> list[Batch]:
        return [Batch([item], self.attempts) for item in self.items]


class WorkerLost(Exception):
    """The worker running a batch died (killed, out of memory, crashed).

    ``attributed`` is True when the backend knows the batch was the cause (Dask's
    ``KilledWorker``: the scheduler already retried it on other workers).
    """

    def __init__(self, message: str, attributed: bool = False) -> None:
        super().__init__(message)
        self.attributed = attributed


Outcome = tuple[Batch, Rows | BaseException]


class LocalBackend:
    """Batches on ``workers`` local processes."""

    def __init__(self, workers: int, start: Mapping[str, Any],
                 fn: BatchFn = worker.run_batch) -> None:
        self.workers = workers
        self._start = dict(start)
        self._fn = fn
        self._pool: cf.ProcessPoolExecutor | None = None
        self._futures: dict[cf.Future, Batch] = {}
        self._ctx = _context()

    @property
    def capacity(self) -> int:
        """Batches to keep in flight: one running and one queued per worker."""
        return 2 * self.workers

    def describe(self) -> str:
        return f"{self.workers} local worker process{'es' if self.workers != 1 else ''}"

    def submit(self, batch: Batch) -> None:
        if self._pool is None:
            self._pool = cf.ProcessPoolExecutor(self.workers, mp_context=self._ctx,
                                                initializer=worker.init_local_worker,
                                                initargs=(os.getpid(),))
        try:
            fut = self._pool.submit(self._fn, self._start, batch.items)
        except BrokenProcessPool as exc:  # a worker died since the last wait(): so did this
            fut = cf.Future()
            fut.set_exception(exc)
        self._futures[fut] = batch

    def wait(self, timeout: float) -> list[Outcome]:
        if not self._futures:
            return []
        done, _ = cf.wait(self._futures, timeout=timeout, return_when=cf.FIRST_COMPLETED)
        out: list[Outcome] = []
        broken = False
        for fut in done:
            outcome = self._outcome(fut)
            broken |= isinstance(outcome[1], WorkerLost)
            out.append(outcome)
        if broken:  # the pool is gone: whatever else it held is lost too
            for fut in list(self._futures):
                out.append(self._outcome(fut) if fut.done() else self._lost(fut))
            self._discard_pool()
        return out

    def _outcome(self, fut: cf.Future) -> Outcome:
        exc = fut.exception()
        if isinstance(exc, BrokenProcessPool):
            return self._lost(fut)
        batch = self._futures.pop(fut)
        return batch, exc if exc is not None else fut.result()

    def _lost(self, fut: cf.Future) -> Outcome:
        batch = self._futures.pop(fut)
        return batch, WorkerLost("a worker process died")

    def _discard_pool(self) -> None:
        if self._pool is not None:
            _terminate(self._pool)
            self._pool.shutdown(wait=True, cancel_futures=True)
        self._pool = None

    def close(self, cancel: bool = False) -> None:
        """Shut the pool down; ``cancel``: drop what is queued and stop the workers now."""
        if self._pool is None:
            return
        if cancel:
            self._discard_pool()
        else:
            self._pool.shutdown(wait=True)
            self._pool = None
        self._futures.clear()


def _context() -> multiprocessing.context.BaseContext:
    """``fork`` on Linux: a worker starts in milliseconds with the core already imported, and
    no ``__main__`` is re-imported (scripts need no ``if __name__ == "__main__"`` guard).
    Elsewhere ``spawn`` (fork is unsafe on macOS)."""
    if sys.platform.startswith("linux"):
        return multiprocessing.get_context("fork")
    return multiprocessing.get_context("spawn")


def _terminate(pool: cf.ProcessPoolExecutor) -> None:
    """Stop a pool's processes now (Python 3.11 has no public call for it)."""
    procs = list((getattr(pool, "_processes", None) or {}).values())
    for p in procs:
        if p.is_alive():
            p.terminate()
    for p in procs:
        p.join(timeout=5)


#: The schemes a Dask scheduler in another process listens on (``distributed.comm``).
SCHEMES = ("tcp", "tls", "ws", "wss")
#: Seconds to reach the scheduler and hear it answer as one (``--connect-timeout``).
CONNECT_TIMEOUT = 10.0


def _where(address: str) -> str:
    return f"--scheduler {shorten(address, 100, middle=True)}"


def check_address(address: str) -> str:
    """The scheme of a scheduler address, lower case.

    Raises
    ------
    SweepError
        If ``address`` cannot be a Dask scheduler's: no ``SCHEME://``, a scheme that is not
        one of :data:`SCHEMES` (``http://``, ``inproc://``, ``ucx://`` ...), no host.
    """
    scheme, sep, rest = address.partition("://")
    where = _where(address)
    if not sep:
        raise SweepError(f"{where}: expected an address like tcp://HOST:8786")
    scheme = scheme.lower()
    if scheme == "inproc":
        raise SweepError(f"{where}: an inproc:// scheduler lives inside one Python process "
                         "and cannot be reached from clmpc; use its tcp:// address")
    if scheme not in SCHEMES:
        raise SweepError(f"{where}: unknown scheme {shorten(scheme, 20)!r}; a Dask scheduler "
                         f"listens on {', '.join(s + '://' for s in SCHEMES)} "
                         "(e.g. tcp://HOST:8786)")
    if not rest or rest.startswith((":", "/")):
        raise SweepError(f"{where}: no host; expected e.g. {scheme}://HOST:8786")
    return scheme


def connection_args(address: str) -> dict[str, Any]:
    """What ``distributed`` connects with (its ``Security`` from the Dask configuration).

    Raises
    ------
    SweepError
        ``tls://`` without the client's certificates, or certificates that cannot be loaded.
    """
    scheme = check_address(address)
    from distributed.security import Security

    try:
        args = Security().get_connection_args("client")
    except Exception as exc:  # missing or unreadable files, a bad key: OSError, SSLError
        raise SweepError(f"{_where(address)}: cannot load the TLS certificates of the Dask "
                         f"configuration ({type(exc).__name__}: {shorten(str(exc), 120)})"
                         ) from None
    if scheme == "tls" and args.get("ssl_context") is None:
        raise SweepError(f"{_where(address)}: tls:// needs the client's certificates; set "
                         "distributed.comm.tls.ca-file, .client.cert and .client.key in the "
                         "Dask configuration (e.g. DASK_DISTRIBUTED__COMM__TLS__CA_FILE, "
                         "..._CLIENT__CERT, ..._CLIENT__KEY)")
    return dict(args)


async def _identity(address: str, args: Mapping[str, Any], timeout: float) -> Any:
    from distributed.comm import connect

    comm = await connect(address, timeout=timeout, **args)
    try:
        await comm.write({"op": "identity", "reply": True})
        return await comm.read()
    finally:
        comm.abort()


def probe_scheduler(address: str, timeout: float = CONNECT_TIMEOUT) -> dict[str, Any]:
    """Ask ``address`` who it is, within ``timeout`` seconds in all (a private event loop on
    this thread, so that SIGINT / SIGTERM handlers that raise interrupt it at once).

    Raises
    ------
    SweepError
        Nothing answers, the answer is not a Dask scheduler's, or none came in time.
    """
    args = connection_args(address)
    where = _where(address)
    loop = asyncio.new_event_loop()
    try:
        # distributed retries a refused connection until its own timeout: end that first,
        # so that its reason (refused, unknown host) is the one reported
        reply = loop.run_until_complete(
            asyncio.wait_for(_identity(address, args, 0.8 * timeout), timeout))
    except TimeoutError:
        raise SweepError(f"{where}: no Dask scheduler answered within {show(timeout)} s "
                         "(--connect-timeout); is it a Dask scheduler's address?") from None
    except Exception as exc:  # refused, reset, unknown host, a TLS failure, garbage
        raise SweepError(f"{where}: cannot connect to a Dask scheduler "
                         f"({type(exc).__name__}: {shorten(str(exc), 140)})") from None
    finally:
        for task in asyncio.all_tasks(loop):
            task.cancel()
        loop.run_until_complete(asyncio.sleep(0))
        loop.close()  # the resolver's threads are not waited for
    if not isinstance(reply, dict) or reply.get("type") != "Scheduler":
        raise SweepError(f"{where}: answered, but is not a Dask scheduler")
    return reply


class DaskBackend:
    """Batches on a Dask cluster, through ``distributed.Client(address)``.

    ``timeout``: seconds to connect (:func:`probe_scheduler`), and again for a worker to
    join and answer.
    """

    def __init__(self, address: str, start: Mapping[str, Any],
                 fn: BatchFn = worker.run_batch, timeout: float = CONNECT_TIMEOUT,
                 warn: Callable[[str], None] | None = None) -> None:
        try:
            import distributed
        except ImportError as exc:  # pragma: no cover - a dependency of clmpc
            raise SweepError(f"--scheduler needs dask[distributed]: {exc}") from None
        self.address = address
        probe_scheduler(address, timeout)
        try:
            self.client = distributed.Client(address, timeout=timeout, set_as_default=False)
        except (OSError, TimeoutError, ValueError, TypeError) as exc:
            raise SweepError(f"{_where(address)}: cannot connect to a Dask scheduler "
                             f"({type(exc).__name__}: {shorten(str(exc), 140)})") from None
        self._start = dict(start)
        self._fn = fn
        self._futures: dict[Any, Batch] = {}
        self._done: queue.Queue[Any] = queue.Queue()  # futures, as Dask finishes them
        self._token = uuid.uuid4().hex[:8]
        try:
            self._check_workers(timeout, warn)
        except BaseException:
            self.client.close()
            raise

    def _check_workers(self, timeout: float, warn: Callable[[str], None] | None) -> None:
        try:
            self.client.wait_for_workers(1, timeout=timeout)
        except (TimeoutError, OSError):
            raise SweepError(f"--scheduler {self.address}: no Dask worker joined within "
                             f"{show(timeout)} s (start one with 'dask worker {self.address}')"
                             ) from None
        try:
            versions = self.client.submit(worker.probe, pure=False).result(timeout=timeout)
        except Exception as exc:
            raise SweepError(f"--scheduler {self.address}: the Dask workers cannot run clmpc "
                             f"({type(exc).__name__}: {exc}); install clmpc on every worker"
                             ) from None
        if versions["clmpc"] != __version__:
            raise SweepError(f"--scheduler {self.address}: the workers run clmpc "
                             f"{versions['clmpc']}, this client {__version__}; install the "
                             "same version everywhere")
        mine = worker.probe()
        odd = [f"{k} {versions[k]} (here {mine[k]})" for k in ("numpy", "osqp")
               if versions[k] != mine[k]]
        if odd and warn is not None:
            warn(f"the Dask workers run {', '.join(odd)}: results may differ from a local run")

    @property
    def capacity(self) -> int:
        threads = sum(self.client.nthreads().values())
        return 2 * max(threads, 1)

    def describe(self) -> str:
        n = len(self.client.nthreads())
        return f"Dask scheduler {self.address} ({n} worker{'s' if n != 1 else ''})"

    def submit(self, batch: Batch) -> None:
        key = f"clmpc-sweep-{batch.items[0][0]}-{self._token}-{uuid.uuid4().hex[:6]}"
        fut = self.client.submit(self._fn, self._start, batch.items, pure=False, key=key)
        self._futures[fut] = batch
        fut.add_done_callback(self._done.put)

    def wait(self, timeout: float) -> list[Outcome]:
        if not self._futures:
            return []
        try:
            done = [self._done.get(timeout=timeout)]
        except queue.Empty:
            return []
        while True:
            try:
                done.append(self._done.get_nowait())
            except queue.Empty:
                break
        return [self._outcome(fut) for fut in done if fut in self._futures]

    def _outcome(self, fut: Any) -> Outcome:
        batch = self._futures.pop(fut)
        if fut.status == "finished":
            return batch, fut.result()
        if fut.status == "cancelled":
            return batch, RuntimeError("the Dask task was cancelled")
        exc = fut.exception()
        if type(exc).__name__ == "KilledWorker":
            return batch, WorkerLost(f"Dask gave up on the task: {exc}", attributed=True)
        return batch, exc

    def close(self, cancel: bool = False) -> None:
        if cancel and self._futures:
            self.client.cancel(list(self._futures))
        self._futures.clear()
        self.client.close()
