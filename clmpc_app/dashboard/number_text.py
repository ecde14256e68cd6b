"""Numbers typed as text: the strict reading of the parameter controls' number boxes.

viser 1.1.1's number input is Mantine's: the browser parses what is typed and sends only
what it made of it, so "0.0.1" arrived as 0.01, "1,5" as 15, "1e999" as 1999, "0.2e-1" as
−0.21, and "abc", "nan" or spaces sent nothing at all (the box went empty, no message). The
controls therefore use text boxes, and this module reads them on the server: a decimal or
scientific-notation number (``1e-5``, ``-2.5E+3``, ``.5``, ``5.``; spaces around it and the
typographic minus "−" are accepted), or for a 2-vector two of them separated by a comma
(``0.1, 0.2``; ``[0.1, 0.2]`` and ``(0.1, 0.2)`` too). Anything else is refused with a
message that says what was read and what is expected; the controls then put the value in use
back.
"""

from __future__ import annotations

import math
import re
from typing import Any

from ..core.params import ParamError, ParamSpec
from ..core.text import shorten

#: One number: digits with an optional point (or a point and digits), an optional exponent.
NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?")
#: Longest text read as a number (characters).
MAX_NUMBER_TEXT = 64


def _quoted(text: str) -> str:
    return repr(shorten(text, 40))


def parse_number(text: Any, spec: ParamSpec, kind: str | None = None) -> float | int:
    """The number ``text`` holds, as ``kind`` (default the spec's: "int" or "float"; a
    vector's elements are read as "float").

    A number already (a value set on the server) is taken as it is.

    Raises
    ------
    ParamError
        If ``text`` is not exactly one finite number (an int spec: a whole one); the message
        names the key, what was typed and what is allowed.
    """
    if isinstance(text, bool):
        raise ParamError(f"{spec.key}: expected a number, got {text!r}")
    if isinstance(text, int | float):
        value: float = float(text)
        typed = repr(text)
    else:
        typed = str(text)
        cleaned = typed.strip().replace("\u2212", "-")
        if not cleaned:
            raise ParamError(f"{spec.key}: the box is empty; type {spec.allowed()}")
        if len(cleaned) > MAX_NUMBER_TEXT or not NUMBER.fullmatch(cleaned):
            hint = " (one number, with a point for decimals)" if "," in cleaned else ""
            example = "50" if (kind or spec.kind) == "int" else "0.25 or 1e-5"
            raise ParamError(f"{spec.key}: cannot read {_quoted(typed)} as a number{hint}; "
                             f"type {spec.allowed()}, e.g. {example}")
        value = float(cleaned)
    if not math.isfinite(value):
        raise ParamError(f"{spec.key}: {_quoted(typed)} is not a finite number; allowed: "
                         f"{spec.allowed()}")
    if (kind or spec.kind) == "int":
        if value != round(value):
            raise ParamError(f"{spec.key}: {_quoted(typed)} is not a whole number; allowed: "
                             f"{spec.allowed()}")
        return int(round(value))
    return value


def parse_pair(text: Any, spec: ParamSpec) -> tuple[float, float]:
    """The two numbers of a 2-vector box: ``"a, b"`` (in brackets or parentheses, or not).

    Raises
    ------
    ParamError
        If the text is not two numbers separated by one comma.
    """
    if isinstance(text, list | tuple):
        parts: list[Any] = list(text)
    else:
        typed = str(text).strip()
        bracketed = typed[:1] + typed[-1:] in ("[]", "()")
        inner = typed[1:-1] if bracketed else typed
        parts = inner.split(",")
        if len(parts) != 2 or len(typed) > 2 * MAX_NUMBER_TEXT:
            raise ParamError(f"{spec.key}: cannot read {_quoted(typed)} as two numbers; "
                             f"type them separated by a comma, e.g. 0.1, 0.2 "
                             f"({spec.allowed()})")
    if len(parts) != 2:
        raise ParamError(f"{spec.key}: expected 2 numbers, got {len(parts)}")
    a, b = (float(parse_number(p, spec, "float")) for p in parts)
    return a, b


#: The start of a number that typing may still complete: "", "-", "1.", "1e", "1e-", ".".
_PARTIAL = re.compile(r"[+-]?(?:\d*\.?\d*)(?:[eE][+-]?\d*)?")


def is_partial(text: Any, pair: bool = False) -> bool:
    """True if ``text`` is not a number (two for a ``pair``) yet but typing on could make it
    one: "1e" on the way to "1e-5", "0.1," on the way to "0.1, 0.2"."""
    if not isinstance(text, str):
        return False
    parts = text.replace("\u2212", "-").strip().lstrip("[(").split(",")
    if len(parts) > (2 if pair else 1):
        return False
    parts = [p.strip().rstrip("])") for p in parts]
    if all(NUMBER.fullmatch(p) for p in parts) and len(parts) == (2 if pair else 1):
        return False                # complete: read it (and refuse it if it is no value)
    return all(_PARTIAL.fullmatch(p) for p in parts)


def format_number(value: float | int, kind: str = "float") -> str:
    """The text a number box shows for ``value``: short, and read back exactly."""
    if kind == "int":
        return str(int(value))
    v = float(value)
    short = f"{v:.12g}"
    return short if float(short) == v else repr(v)


def format_pair(value: Any) -> str:
    """The text of a 2-vector box: ``"a, b"``."""
    return ", ".join(format_number(float(x)) for x in value)
