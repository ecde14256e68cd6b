"""The websockets server's log: one rate-limited line per failed HTTP request, no traceback.

The websockets library logs every connection whose opening request fails (a bare TCP
connect-and-close, a port scanner, a request line it cannot parse) as "opening handshake
failed" with a full traceback; viser silences that only after its first successful request,
so until then 200 connects wrote about 6 000 lines. :func:`server_logger` gives the server a
logger of its own whose first filter turns each such record into one line of
:class:`FailedRequests` (the first 20, then every 100th) and drops it. Other records (a bug
in a connection handler) go on to the usual handlers.
"""

from __future__ import annotations

import itertools
import logging
import sys
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

#: The record websockets writes for a request that never became a response.
HANDSHAKE_FAILED = "opening handshake failed"
#: Failed requests logged one by one; after that every 100th.
_MAX_LOGGED = 20
_ids = itertools.count(1)


@dataclass
class FailedRequests:
    """Counts the failed opening requests and logs them (rate-limited).

    Attributes
    ----------
    failed
        Requests failed so far.
    """

    log: Callable[[str], None] = field(default=lambda line: print(line, file=sys.stderr))
    failed: int = 0
    _lock: threading.Lock = field(init=False, default_factory=threading.Lock)

    def report(self, peer: Any, exc: BaseException | None) -> None:
        """Count one failed request from ``peer`` (address tuple or None) and log it."""
        with self._lock:
            self.failed += 1
            count = self.failed
        if count <= _MAX_LOGGED or count % 100 == 0:
            where = f" from {peer[0]}:{peer[1]}" if isinstance(peer, tuple) else ""
            why = "" if exc is None else \
                f" ({type(exc).__name__}: {' '.join(str(exc).split())[:120]})"
            self.log(f"clmpc dashboard: dropped a connection{where} that sent no complete "
                     f"HTTP request{why}; {count} so far")


class _OneLine(logging.Filter):
    def __init__(self, failed: FailedRequests) -> None:
        super().__init__()
        self.failed = failed

    def filter(self, record: logging.LogRecord) -> bool:
        if record.msg != HANDSHAKE_FAILED:
            return True
        exc = record.exc_info[1] if record.exc_info else None
        connection = getattr(record, "websocket", None)
        self.failed.report(getattr(connection, "remote_address", None), exc)
        return False


def server_logger(failed: FailedRequests) -> logging.Logger:
    """A logger for one websockets server (``serve(logger=...)``) that reports failed
    requests to ``failed``; it propagates everything else to ``websockets.server``."""
    logger = logging.getLogger(f"websockets.server.clmpc{next(_ids)}")
    logger.filters.insert(0, _OneLine(failed))
    return logger
