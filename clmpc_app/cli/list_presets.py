"""``clmpc presets``: the built-in presets with their controllers and descriptions, and the
saved user presets."""

from __future__ import annotations

import argparse
from typing import Any

from ..config import lessons, presets
from ..config.locate import builtin_names, user_dir, user_names
from ..core.text import printable


def add_parser(sub: Any) -> argparse.ArgumentParser:
    """Add ``presets`` to the ``clmpc`` parser's subparsers."""
    return sub.add_parser("presets", help="list the built-in presets")


def cmd_presets(_args: argparse.Namespace) -> int:
    """Print one line per built-in preset, then the user presets' folder and names."""
    names = builtin_names()
    width = max(len(n) for n in names)
    for name in names:
        p = presets.load(name)
        lesson = lessons.load(name)
        about = p["description"] if lesson is None else f"lesson: {lesson.title}"
        print(printable(f"{name:<{width}}  {p['controller']:<8}  {about}"))
    user = user_names()
    if user:
        print("\n" + printable(f"user presets in {user_dir()}: {', '.join(user)}"))
    return 0
