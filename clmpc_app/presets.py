"""Presets: TOML files <-> :class:`~clmpc_app.core.params.Params`.

A preset is a TOML document with top-level keys (``name``, ``description``, ``controller``)
and the sections of docs/contracts.md; every key is optional and defaults to the paper.
Unknown keys or sections, ill-typed or out-of-range values are :class:`ParamError` s naming
the key. Built-in presets ship in the package (``presets/`` in the repository); user presets
are saved atomically to :func:`user_dir`.
"""

from __future__ import annotations

import math
import os
import re
import tomllib
from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import Any

from .atomic import write_text_atomic
from .core.params import (
    SECTIONS,
    SPEC_BY_KEY,
    SPECS,
    ParamError,
    Params,
    _suggest,
    check_inside_run,
)

NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_-]{0,63}$")


def _builtin_root() -> Path:
    try:
        root = resources.files("clmpc_app.builtin_presets")
        path = Path(str(root))
        if path.is_dir() and any(path.glob("*.toml")):
            return path
    except (ModuleNotFoundError, TypeError):
        pass
    return Path(__file__).resolve().parent.parent / "presets"


def builtin_names() -> list[str]:
    """Names of the built-in presets, sorted with ``paper`` first."""
    names = sorted(p.stem for p in _builtin_root().glob("*.toml"))
    return sorted(names, key=lambda n: (n != "paper", n))


def user_dir() -> Path:
    """Folder of user presets: ``$CLMPC_PRESET_DIR`` or ``~/.config/clmpc/presets``."""
    env = os.environ.get("CLMPC_PRESET_DIR")
    if env:
        return Path(env).expanduser()
    base = os.environ.get("XDG_CONFIG_HOME") or os.path.join(os.path.expanduser("~"), ".config")
    return Path(base) / "clmpc" / "presets"


def user_names() -> list[str]:
    d = user_dir()
    return sorted(p.stem for p in d.glob("*.toml")) if d.is_dir() else []


def flatten(doc: Mapping[str, Any]) -> dict[str, Any]:
    """Turn a parsed TOML document into dotted keys, rejecting unknown keys and sections."""
    flat: dict[str, Any] = {}
    for key, value in doc.items():
        if isinstance(value, Mapping):
            if key not in SECTIONS:
                raise ParamError(f"unknown section [{key}]{_suggest(key, SECTIONS)}")
            for sub, v in value.items():
                dotted = f"{key}.{sub}"
                if dotted not in SPEC_BY_KEY:
                    names = [s.name for s in SPECS if s.section == key]
                    raise ParamError(f"unknown key '{dotted}'{_suggest(sub, names)}".replace(
                        "did you mean '", f"did you mean '{key}."))
                flat[dotted] = v
        else:
            if key in SECTIONS:
                raise ParamError(f"'{key}' must be a section [{key}], got {value!r}")
            if key not in SPEC_BY_KEY or "." in key:
                raise ParamError(f"unknown key '{key}'{_suggest(key, SPEC_BY_KEY)}")
            flat[key] = value
    return flat


def from_toml(text: str, source: str = "preset") -> Params:
    """Parse and validate a preset document."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ParamError(f"{source}: TOML syntax error: {exc}") from None
    lesson = doc.pop("lesson", None)  # a lesson's steps: validated by lessons.parse below
    flat = flatten(doc)
    # With kind = "chirp" the default is no segments (docs/contracts.md).
    if flat.get("command.kind") == "chirp" and "command.segments" not in flat:
        flat["command.segments"] = []
    try:
        params = Params(flat)
        check_inside_run(params)
    except ParamError as exc:
        raise ParamError(f"{source}: {exc}") from None
    if lesson is not None:
        from .lessons import parse

        parse(lesson, params, source)
    return params


def load(name_or_path: str) -> Params:
    """Load a built-in preset by name, a saved user preset by name, or a TOML file by path."""
    candidate = Path(name_or_path)
    if name_or_path.endswith(".toml") or os.sep in name_or_path or candidate.is_file():
        if candidate.suffix != ".toml":
            raise ParamError(f"preset file '{name_or_path}' must end in .toml")
        try:
            text = candidate.read_text(encoding="utf-8")
        except FileNotFoundError:
            raise ParamError(f"preset file '{name_or_path}' does not exist") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise ParamError(f"preset file '{name_or_path}' cannot be read: {exc}") from None
        return from_toml(text, str(candidate))
    builtin = _builtin_root() / f"{name_or_path}.toml"
    if NAME_RE.match(name_or_path) and builtin.is_file():
        return from_toml(builtin.read_text(encoding="utf-8"), f"preset '{name_or_path}'")
    user = user_dir() / f"{name_or_path}.toml"
    if NAME_RE.match(name_or_path) and user.is_file():
        return from_toml(user.read_text(encoding="utf-8"), str(user))
    known = builtin_names() + user_names()
    raise ParamError(f"unknown preset '{name_or_path}'{_suggest(name_or_path, known)}; "
                     f"built-in presets: {', '.join(builtin_names())}")


def describe(name: str) -> str:
    return load(name)["description"]


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isinf(value) or math.isnan(value):
            raise ParamError(f"cannot save non-finite value {value}")
        text = repr(value)
        return text if any(c in text for c in ".en") else text + ".0"
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'
    if isinstance(value, tuple | list):
        if value and isinstance(value[0], tuple) and len(value[0]) == 2 and isinstance(
                value[0][1], tuple):  # plant.changes
            return "[" + ", ".join(f"{{ t = {_toml_value(t)}, W = {_toml_value(w)} }}"
                                   for t, w in value) + "]"
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {type(value).__name__} to TOML")


def to_toml(params: Params, only_changed: bool = False) -> str:
    """Write ``params`` as a preset document (every key, or only the non-default ones)."""
    values = params.as_dict()
    keep = set(params.changed()) | {"name", "description", "controller"} if only_changed \
        else set(values)
    lines = [f"{s.key} = {_toml_value(values[s.key])}" for s in SPECS
             if s.section is None and s.key in keep]
    for section in SECTIONS:
        body = [f"{s.name} = {_toml_value(values[s.key])}" for s in SPECS
                if s.section == section and s.key in keep]
        if body:
            lines += ["", f"[{section}]", *body]
    return "\n".join(lines) + "\n"


def save_user(params: Params, name: str) -> Path:
    """Save ``params`` as user preset ``name`` atomically (write, then rename).

    Raises
    ------
    ParamError
        If the name is not a plain identifier (no paths) or is the name of a built-in preset.
    """
    if not NAME_RE.match(name):
        raise ParamError(f"preset name {name!r} is not allowed; use 1-64 letters, digits, "
                         "'-' or '_', starting with a letter or digit")
    if name in builtin_names():
        raise ParamError(f"preset name '{name}' is a built-in preset; choose another name")
    folder = user_dir()
    folder.mkdir(parents=True, exist_ok=True)
    target = (folder / f"{name}.toml").resolve()
    if target.parent != folder.resolve():
        raise ParamError(f"preset name {name!r} escapes the presets folder")
    text = to_toml(params.replace({"name": name}))
    from_toml(text, name)  # what we write must load back
    write_text_atomic(target, text)
    return target
