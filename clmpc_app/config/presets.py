"""Presets: TOML files <-> :class:`~clmpc_app.core.params.Params`.

A preset is a TOML document with top-level keys (``name``, ``description``, ``controller``)
and the sections of docs/contracts.md; every key is optional and defaults to the paper.
Unknown keys or sections, ill-typed or out-of-range values are :class:`ParamError` s naming
the key. Built-in presets ship in the package (``presets/`` in the repository); user presets
are saved atomically to :func:`user_dir`.
"""

from __future__ import annotations

import errno
import os
import re
import stat
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ..core.params import (
    SECTIONS,
    SPEC_BY_KEY,
    SPECS,
    ParamError,
    Params,
    check_inside_run,
    coerce,
    suggest,
)
from ..core.text import toml
from ..support.atomic import file_kind, write_text_atomic
from .lesson_schema import parse as parse_lesson
from .locate import NAME_RE, builtin_names, locate, user_dir, user_names

#: Deepest nesting of arrays and inline tables in a preset or a value (the deepest valid
#: value, ``plant.changes``, needs 3): checked before the parser runs, far below the depth at
#: which Python's recursion limit would stop it (about 500).
MAX_DEPTH = 16
#: Longest bare token (number, key, word) in a preset or a value, in characters: Python
#: refuses to convert integers of more than 4300 digits, and no valid value needs 30.
MAX_TOKEN = 100
#: Largest preset file accepted (a schedule of 50 000 plant changes takes about 5 MiB), and
#: the longest value text (``--set``, a dashboard field).
MAX_PRESET_BYTES = 16 << 20
MAX_VALUE_CHARS = 100_000

_SPECIAL = re.compile(r"[\[\]{}\"'#\n]")
_LONG_TOKEN = re.compile(rf"[A-Za-z0-9_+.:-]{{{MAX_TOKEN + 1},}}")


def check_limits(text: str, source: str = "preset") -> None:
    """Refuse TOML text nested deeper than :data:`MAX_DEPTH` or with a bare token longer than
    :data:`MAX_TOKEN` characters, before it reaches the parser.

    One pass over ``text`` that skips strings and comments, so brackets or digits inside
    them count for nothing.

    Raises
    ------
    ParamError
        Naming ``source`` and the line.
    """
    depth, line, pos, n = 0, 1, 0, len(text)
    while pos < n:
        m = _SPECIAL.search(text, pos)
        end = n if m is None else m.start()
        long = _LONG_TOKEN.search(text, pos, end)
        if long is not None:
            raise ParamError(f"{source}: line {line}: a number or word of "
                             f"{long.end() - long.start():,} characters is too long (at most "
                             f"{MAX_TOKEN})")
        if m is None:
            break
        c, pos = m.group(), end + 1
        if c == "\n":
            line += 1
        elif c == "#":
            nl = text.find("\n", pos)
            pos = n if nl < 0 else nl
        elif c in "[{":
            depth += 1
            if depth > MAX_DEPTH:
                raise ParamError(f"{source}: line {line}: arrays or tables nested more than "
                                 f"{MAX_DEPTH} deep")
        elif c in "]}":
            depth = max(depth - 1, 0)
        else:
            close = _string_end(text, end, c)
            line += text.count("\n", end, close)
            pos = close


def _string_end(text: str, start: int, quote: str) -> int:
    """Index just past the TOML string opening at ``start`` (or where it breaks off)."""
    n = len(text)
    if text.startswith(quote * 3, start):
        j = start + 3
        while True:
            k = text.find(quote * 3, j)
            if k < 0:
                return n
            if quote == '"' and _escaped(text, k, start):
                j = k + 1
                continue
            e = k + 3
            while e < n and e - k < 5 and text[e] == quote:  # up to two quotes end the content
                e += 1
            return e
    nl = text.find("\n", start)
    stop = n if nl < 0 else nl
    j = start + 1
    while True:
        k = text.find(quote, j, stop)
        if k < 0:
            return stop                     # unterminated: the parser reports it
        if quote == '"' and _escaped(text, k, start):
            j = k + 1
            continue
        return k + 1


def _escaped(text: str, k: int, start: int) -> bool:
    b = k - 1
    while b > start and text[b] == "\\":
        b -= 1
    return (k - 1 - b) % 2 == 1


def parse_toml(text: str, source: str = "preset") -> dict[str, Any]:
    """Parse a TOML document after :func:`check_limits`; every failure is a ParamError."""
    check_limits(text, source)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ParamError(f"{source}: TOML syntax error: {exc}") from None
    except (RecursionError, ValueError) as exc:      # not reachable past check_limits
        raise ParamError(f"{source}: cannot be parsed: {exc}") from None


def parse_value(text: str, key: str | None = None, *, validate: bool = True) -> Any:
    """One value as typed in ``--set KEY=VALUE`` or a dashboard text field.

    ``text`` is a TOML value (``0.05``, ``[1.0, 2.0]``, ``true``, ``"text"``); a bare word
    (letters, digits, ``-``, ``_``) is taken as a string, and so is anything without quotes,
    brackets, ``=`` or ``#`` for a text key (``plant.model=my_plants/p.py:P``). The same
    limits as a preset file apply (:func:`check_limits`). With ``key`` (and ``validate``),
    the value is checked against the parameter spec and returned in canonical form
    (:func:`coerce`).

    Raises
    ------
    ParamError
        One line naming ``key``: syntax, nesting, size, type or range.
    """
    where = key or "value"
    text = text.strip()
    if not text:
        raise ParamError(f"{where}: the value is empty")
    if len(text) > MAX_VALUE_CHARS:
        raise ParamError(f"{where}: the value is {len(text):,} characters long (at most "
                         f"{MAX_VALUE_CHARS:,})")
    check_limits(text, where)
    try:
        doc = tomllib.loads(f"v = {text}")
    except tomllib.TOMLDecodeError:
        spec = SPEC_BY_KEY.get(key) if key is not None else None
        plain = spec is not None and spec.kind == "text" and \
            not any(c in text for c in "\"'[]{}=#\n")
        if plain:         # a text key takes the rest as typed: plant.model=my.py:MyPlant
            value: Any = text
        elif not text.replace("_", "").replace("-", "").isalnum():
            raise ParamError(f"{where}={text}: not a TOML value (numbers like 0.05, lists "
                             "like [1.0, 2.0], true/false, or a bare word)") from None
        else:
            value = text
    except (RecursionError, ValueError) as exc:
        raise ParamError(f"{where}: cannot be parsed: {exc}") from None
    else:
        if list(doc) != ["v"]:
            raise ParamError(f"{where}={text}: expected one value, not several lines")
        value = doc["v"]
    return coerce(key, value) if key is not None and validate else value


def read_preset_file(path: Path, source: str) -> str:
    """The text of a preset file: a regular file of at most :data:`MAX_PRESET_BYTES`, UTF-8."""
    try:
        try:
            mode = os.stat(path).st_mode
        except FileNotFoundError:
            if os.path.islink(path):
                raise ParamError(f"{source} is a symbolic link to '{os.readlink(path)}', "
                                 "which does not exist") from None
            raise ParamError(f"{source} does not exist") from None
        except OSError as exc:
            if exc.errno == errno.ELOOP:
                raise ParamError(f"{source} is a symbolic link that loops") from None
            raise
        if not stat.S_ISREG(mode):
            raise ParamError(f"{source} is {file_kind(mode)}, not a regular file")
        with path.open("rb") as fh:
            data = fh.read(MAX_PRESET_BYTES + 1)
        if len(data) > MAX_PRESET_BYTES:
            raise ParamError(f"{source} is larger than {MAX_PRESET_BYTES >> 20} MiB")
        return data.decode("utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ParamError(f"{source} cannot be read: {exc}") from None


def flatten(doc: Mapping[str, Any]) -> dict[str, Any]:
    """Turn a parsed TOML document into dotted keys, rejecting unknown keys and sections."""
    flat: dict[str, Any] = {}
    for key, value in doc.items():
        if isinstance(value, Mapping):
            if key not in SECTIONS:
                raise ParamError(f"unknown section [{key}]{suggest(key, SECTIONS)}")
            for sub, v in value.items():
                dotted = f"{key}.{sub}"
                if dotted not in SPEC_BY_KEY:
                    names = [s.name for s in SPECS if s.section == key]
                    raise ParamError(f"unknown key '{dotted}'{suggest(sub, names)}".replace(
                        "did you mean '", f"did you mean '{key}."))
                flat[dotted] = v
        else:
            if key in SECTIONS:
                raise ParamError(f"'{key}' must be a section [{key}], got {value!r}")
            if key not in SPEC_BY_KEY or "." in key:
                raise ParamError(f"unknown key '{key}'{suggest(key, SPEC_BY_KEY)}")
            flat[key] = value
    return flat


def plugin_beside(reference: Any, folder: Path | None) -> Any:
    """``plant.model = "my_plant.py:MyPlant"`` read from a preset file in ``folder``: a
    relative file path that exists next to the preset file becomes that file's absolute path;
    otherwise the reference is kept as written (looked up from the folder ``clmpc`` runs in)."""
    if folder is None or not isinstance(reference, str):
        return reference
    where, sep, attr = reference.strip().rpartition(":")
    if not sep or not where.endswith(".py") or Path(where).is_absolute():
        return reference
    beside = folder / where
    return f"{beside.resolve()}:{attr}" if beside.is_file() else reference


def from_toml(text: str, source: str = "preset", folder: Path | None = None) -> Params:
    """Parse and validate a preset document (limits of :func:`check_limits` first).

    ``folder``: where the preset file is; a file plugin's relative path (``plant.model``) is
    looked up there first (:func:`plugin_beside`).
    """
    doc = parse_toml(text, source)
    lesson = doc.pop("lesson", None)  # a lesson's steps: validated by lessons.parse below
    try:
        flat = flatten(doc)
        if "plant.model" in flat:
            flat["plant.model"] = plugin_beside(flat["plant.model"], folder)
        # With kind = "chirp" the default is no segments (docs/contracts.md).
        if flat.get("command.kind") == "chirp" and "command.segments" not in flat:
            flat["command.segments"] = []
        params = Params(flat)
        check_inside_run(params)
    except ParamError as exc:
        raise ParamError(f"{source}: {exc}") from None
    if lesson is not None:
        parse_lesson(lesson, params, source)
    return params


def load(name_or_path: str) -> Params:
    """Load a built-in preset by name, a saved user preset by name, or a TOML file by path
    (:func:`~.locate.locate`)."""
    found = locate(name_or_path)
    if found is None:
        known = builtin_names() + user_names()
        raise ParamError(f"unknown preset '{name_or_path}'{suggest(name_or_path, known)}; "
                         f"built-in presets: {', '.join(builtin_names())}")
    if found.kind == "path":
        if found.path.suffix != ".toml":
            raise ParamError(f"preset file '{name_or_path}' must end in .toml")
        text = read_preset_file(found.path, f"preset file '{name_or_path}'")
        return from_toml(text, str(found.path), found.path.parent)
    return from_toml(read_preset_file(found.path, found.source), found.source,
                     found.path.parent)


def describe(name: str) -> str:
    return load(name)["description"]


def toml_value(value: Any) -> str:
    """``value`` as TOML that reads back exactly (:func:`~clmpc_app.core.text.toml`)."""
    try:
        return toml(value)
    except ValueError as exc:          # a NaN or infinite float
        raise ParamError(str(exc)) from None


def to_toml(params: Params, only_changed: bool = False) -> str:
    """Write ``params`` as a preset document (every key, or only the non-default ones)."""
    values = params.as_dict()
    keep = set(params.changed()) | {"name", "description", "controller"} if only_changed \
        else set(values)
    lines = [f"{s.key} = {toml_value(values[s.key])}" for s in SPECS
             if s.section is None and s.key in keep]
    for section in SECTIONS:
        body = [f"{s.name} = {toml_value(values[s.key])}" for s in SPECS
                if s.section == section and s.key in keep]
        if body:
            lines += ["", f"[{section}]", *body]
    return "\n".join(lines) + "\n"


def save_user(params: Params, name: str, overwrite: bool = False) -> Path:
    """Save ``params`` as user preset ``name`` atomically (write, then rename).

    Names are compared without regard to case (``Paper`` is ``paper``), so that no file
    system and no dropdown ever holds two presets that differ only in case.

    Parameters
    ----------
    overwrite
        Replace a saved user preset of that name; without it an existing one is refused.

    Raises
    ------
    ParamError
        If the name is not a plain identifier (no paths), is the name of a built-in preset,
        or is a saved user preset's and ``overwrite`` is false.
    """
    if not NAME_RE.fullmatch(name):
        raise ParamError(f"preset name {name!r} is not allowed; use 1-64 letters, digits, "
                         "'-' or '_', starting with a letter or digit")
    builtin = {n.lower(): n for n in builtin_names()}.get(name.lower())
    if builtin is not None:
        same = "is" if builtin == name else f"differs only in case from '{builtin}', which is"
        raise ParamError(f"preset name '{name}' {same} a built-in preset; choose another name")
    saved = {n.lower(): n for n in user_names()}.get(name.lower())
    if saved is not None and not (overwrite and saved == name):
        if saved != name:
            raise ParamError(f"preset name '{name}' differs only in case from the saved user "
                             f"preset '{saved}'; use that name to replace it, or another one")
        raise ParamError(f"a user preset '{name}' is saved already; choose another name, or "
                         "save with overwrite to replace it")
    folder = user_dir()
    folder.mkdir(parents=True, exist_ok=True)
    target = (folder / f"{name}.toml").resolve()
    if target.parent != folder.resolve():
        raise ParamError(f"preset name {name!r} escapes the presets folder")
    text = to_toml(params.replace({"name": name}))
    from_toml(text, name)  # what we write must load back
    write_text_atomic(target, text)
    return target
