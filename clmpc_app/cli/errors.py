"""User errors of the ``clmpc`` command: one ``error:`` line on stderr, exit status 2."""

from __future__ import annotations

import argparse
from typing import NoReturn

from ..core.text import printable, shorten

EXIT_USAGE = 2


class UserError(Exception):
    """A mistake in what the user asked for; printed as one ``error:`` line."""


class Parser(argparse.ArgumentParser):
    """An argument parser whose mistakes are :class:`UserError` s (one line, no usage dump)."""

    def error(self, message: str) -> NoReturn:
        raise UserError(f"{message} (see '{self.prog} --help')")


def shown(text: object, limit: int = 120) -> str:
    """``text`` for a message: a long one keeps its start and end around "…"."""
    return shorten(str(text), limit, middle=True)


#: Longest ``error:`` line printed, in characters (a longer message is cut in the middle).
MAX_ERROR_CHARS = 300


def error_line(message: object, limit: int = MAX_ERROR_CHARS) -> str:
    """``error: MESSAGE`` on one line (line breaks and control characters escaped), at most
    ``limit`` characters: a longer one keeps its start and its end (where the reason and what
    is allowed are) around "…"."""
    raw = f"error: {message}"
    if len(raw) > 4 * limit:                 # a huge message: only its two ends are shown
        raw = raw[:2 * limit] + raw[-2 * limit:]
    return shorten(printable(raw), limit, middle=True)
