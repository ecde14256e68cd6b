"""How values are written for people: the one formatter of messages, events, diffs, tables
and summaries, and the one TOML writer of presets and text boxes.

People read numbers in ``%g`` form (``0.03``, ``1e-05``, ``6.2314``) to a chosen number of
significant digits, lists in brackets (``[0.8, 6.2314]``), a missing value as ``—`` and a
long text cut with ``…``. Files and text boxes get :func:`toml`, which writes every float
exactly (``repr``), so that what is written reads back to the same value.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

#: A value that does not exist (no switch yet, an empty column).
MISSING = "—"
#: Where a text was cut.
ELLIPSIS = "…"


def show(value: Any, digits: int | None = 6, quote: bool = False) -> str:
    """``value`` as people read it.

    Parameters
    ----------
    value
        A number, bool, string, None, or a list or tuple of them (nested at any depth).
    digits
        Significant digits of a float (``%g``); None: every digit (``repr``), for a message
        about a value that was refused.
    quote
        Write strings as ``repr`` does (quotes, escapes): for messages about a bad value.
    """
    if value is None:
        return MISSING
    if isinstance(value, bool):
        return str(value)
    if isinstance(value, float):
        return repr(value) if digits is None else f"{value:.{digits}g}"
    if isinstance(value, str):
        return repr(value) if quote else value
    if isinstance(value, Sequence):
        return "[" + ", ".join(show(v, digits, quote) for v in value) + "]"
    return str(value)


def fixed(value: float | None, decimals: int = 2, unit: str = "") -> str:
    """A number with a fixed number of ``decimals`` (table columns), :data:`MISSING` for
    None; ``unit`` follows the number."""
    return MISSING if value is None else f"{value:.{decimals}f}{unit}"


def percent(value: float | None, decimals: int = 1) -> str:
    """A fraction as a percentage, ``0.25`` → ``"25.0 %"``; :data:`MISSING` for None."""
    return MISSING if value is None else f"{100.0 * value:.{decimals}f} %"


def with_minus(text: str) -> str:
    """``text`` with a leading hyphen written as a real minus sign (``−0.8``)."""
    return "−" + text[1:] if text.startswith("-") else text


def shorten(text: str, limit: int, middle: bool = False) -> str:
    """``text`` cut to ``limit`` characters with :data:`ELLIPSIS`: at the end, or in the
    ``middle`` (keeping the start and the end: file paths)."""
    if len(text) <= limit:
        return text
    if middle:
        head = limit * 2 // 3
        return f"{text[:head]}{ELLIPSIS}{text[-(limit - head - 1):]}"
    return text[:limit - 1] + ELLIPSIS


_TOML_ESCAPES = {"\\": "\\\\", '"': '\\"', "\b": "\\b", "\t": "\\t", "\n": "\\n",
                 "\f": "\\f", "\r": "\\r"}


def _control(c: str) -> bool:
    """A character TOML does not allow raw in a basic string."""
    return c < " " or c == "\x7f"


def printable(text: str) -> str:
    """``text`` safe for a terminal: every character that is not printable (escape
    sequences, line breaks, other control characters) written as Python writes it
    (``\\x1b``)."""
    return "".join(c if c.isprintable() else ascii(c)[1:-1] for c in text)


def toml(value: Any) -> str:
    """``value`` as a TOML value that reads back exactly (floats by ``repr``).

    Raises
    ------
    ValueError
        For a NaN or infinite float (TOML has them, presets do not).
    TypeError
        For a type TOML cannot hold.
    """
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isinf(value) or math.isnan(value):
            raise ValueError(f"cannot save non-finite value {value}")
        text = repr(value)
        return text if any(c in text for c in ".en") else text + ".0"
    if isinstance(value, str):
        return '"' + "".join(_TOML_ESCAPES.get(c) or (f"\\u{ord(c):04x}" if _control(c) else c)
                             for c in value) + '"'
    if isinstance(value, tuple | list):
        if value and isinstance(value[0], tuple) and len(value[0]) == 2 and isinstance(
                value[0][1], tuple):  # plant.changes: [{ t = ..., W = [...] }, ...]
            return "[" + ", ".join(f"{{ t = {toml(t)}, W = {toml(w)} }}" for t, w in value) + "]"
        return "[" + ", ".join(toml(v) for v in value) + "]"
    raise TypeError(f"cannot write {type(value).__name__} to TOML")
