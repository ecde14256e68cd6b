"""``clmpc plants``: the plants ``plant.model`` can name: the shipped ones and every installed
``clmpc.plants`` entry point, with the basis and the source (docs/plants.md)."""

from __future__ import annotations

import argparse
from typing import Any

from ..core.plant_loader import ENTRY_POINT_GROUP, available
from ..core.text import printable


def add_parser(sub: Any) -> argparse.ArgumentParser:
    """Add ``plants`` to the ``clmpc`` parser's subparsers."""
    return sub.add_parser("plants", help="list the plants plant.model can name",
                          description="The shipped plants and the installed "
                                      f"'{ENTRY_POINT_GROUP}' entry points; a file plugin "
                                      "is named as plant.model = \"path/to/file.py:Class\".")


def cmd_plants(_args: argparse.Namespace) -> int:
    """Print one block per plant: name, origin, basis, W* and source; a plugin that fails
    to load is listed with its error line."""
    found = available()
    width = max(len(a.name) for a in found)
    for a in found:
        if a.model is None:
            print(printable(f"{a.name:<{width}}  {a.origin}  NOT LOADABLE: {a.error}"))
            continue
        m = a.model
        print(printable(f"{a.name:<{width}}  {a.origin}  m = {m.m}  {m.title}"))
        print(printable(f"{'':<{width}}  basis [{', '.join(m.terms)}]"))
        if m.source:
            print(printable(f"{'':<{width}}  source: {m.source}"))
    print()
    print(printable(f"your own: plant.model = \"path/to/my_plant.py:MyPlant\" or an entry "
                    f"point in the group '{ENTRY_POINT_GROUP}' (docs/plants.md)"))
    return 0
