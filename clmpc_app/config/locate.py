"""Where a named preset, lesson or sweep file is: the one name → file lookup.

A name is looked up among the built-in files shipped in the package (``presets/`` in the
repository, and its ``sweeps/`` folder for sweep files), then among the user presets of
:func:`user_dir`. Anything that looks like a path (it ends in ``.toml``, contains a path
separator, or is an existing file) is taken as the path itself.
"""

from __future__ import annotations

import os
import re
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, Literal

#: A preset name: 1-64 letters, digits, '-' or '_', starting with a letter or digit. Anchored
#: with ``\A`` and ``\Z`` (not ``$``, which also matches before a trailing newline), so
#: ``match`` and ``fullmatch`` agree.
NAME_RE = re.compile(r"\A[A-Za-z0-9][A-Za-z0-9_-]{0,63}\Z")

#: The built-in sweep files' folder, below :func:`builtin_root`.
SWEEPS = "sweeps"


@dataclass(frozen=True, slots=True)
class Located:
    """A file found by :func:`locate`.

    Attributes
    ----------
    path : Path
        The file (not necessarily existing when ``kind`` is ``"path"``).
    source : str
        How messages about its content name it: ``preset 'paper'``, or the path.
    kind : {"path", "builtin", "user"}
        Given as a path, a built-in name, or a saved user preset's name.
    """

    path: Path
    source: str
    kind: Literal["path", "builtin", "user"]


def looks_like_path(name_or_path: str) -> bool:
    """True when ``name_or_path`` is taken as a path rather than a name."""
    return (name_or_path.endswith(".toml") or os.sep in name_or_path
            or Path(name_or_path).is_file())


def locate(name_or_path: str, folder: str = "", user: bool = True) -> Located | None:
    """The file ``name_or_path`` names, or None for a name that is neither built-in nor saved.

    Parameters
    ----------
    name_or_path : str
        A built-in or user preset name (``paper``), or a path to a TOML file.
    folder : str
        Sub-folder of the built-in files to look in (:data:`SWEEPS` for sweep files).
    user : bool
        Also look among the user presets (:func:`user_dir`).
    """
    if looks_like_path(name_or_path):
        return Located(Path(name_or_path), name_or_path, "path")
    if not NAME_RE.fullmatch(name_or_path):
        return None
    builtin = builtin_root() / folder / f"{name_or_path}.toml"
    if builtin.is_file():
        return Located(builtin, f"preset '{name_or_path}'", "builtin")
    saved = user_dir() / f"{name_or_path}.toml"
    if user and saved.is_file():
        return Located(saved, str(saved), "user")
    return None


def builtin_root() -> Path:
    """The folder of the built-in presets (installed package data, or the repository's)."""
    try:
        root = resources.files("clmpc_app.builtin_presets")
        path = Path(str(root))
        if path.is_dir() and any(path.glob("*.toml")):
            return path
    except (ModuleNotFoundError, TypeError):
        pass
    return Path(__file__).resolve().parents[2] / "presets"


def builtin_names() -> list[str]:
    """Names of the built-in presets, sorted with ``paper`` first."""
    names = sorted(p.stem for p in builtin_root().glob("*.toml"))
    return sorted(names, key=lambda n: (n != "paper", n))


def user_dir() -> Path:
    """Folder of user presets: ``$CLMPC_PRESET_DIR`` or ``~/.config/clmpc/presets``."""
    env = os.environ.get("CLMPC_PRESET_DIR")
    if env:
        return Path(env).expanduser()
    base = os.environ.get("XDG_CONFIG_HOME") or os.path.join(os.path.expanduser("~"), ".config")
    return Path(base) / "clmpc" / "presets"


def user_names() -> list[str]:
    """Names of the saved user presets, sorted."""
    d = user_dir()
    return sorted(p.stem for p in d.glob("*.toml")) if d.is_dir() else []


def read_toml(path: str | Path, folder: str, kind: str, error: type[Exception]
              ) -> tuple[dict[str, Any], Path]:
    """Read the TOML file ``path``, or the built-in one of that name in ``folder``.

    Parameters
    ----------
    path
        A file name ending in ``.toml``, or a built-in's name (``presets/FOLDER/NAME.toml``).
    folder
        The built-ins' folder below ``presets/`` (``"sweeps"``, ``"tunes"``).
    kind
        What the file is, for messages ("sweep", "tune").
    error
        The exception raised, with one line naming the file and what is wrong.

    Returns
    -------
    The parsed document and the file it came from.
    """
    found = locate(str(path), folder=folder, user=False)
    p = Path(path) if found is None else found.path
    if p.suffix != ".toml":
        raise error(f"{kind} file '{path}' must end in .toml")
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise error(f"{kind} file '{path}' does not exist") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise error(f"{kind} file '{path}' cannot be read: {exc}") from None
    return parse_toml(text, str(path), error), p


def parse_toml(text: str, source: str, error: type[Exception]) -> dict[str, Any]:
    """``tomllib.loads(text)``; a syntax error raises ``error`` naming ``source``."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{source}: TOML syntax error: {exc}") from None
