"""sha256 of the records of every built-in preset: each export column and the events.

``python tools/record_digests.py > digests.json`` on two checkouts (or two builds, with
``PYTHONPATH`` pointing at a compiled one) and ``diff`` the files: a refactoring that leaves
behaviour alone leaves every digest as it was. Lessons play their steps (the headless lesson
run); ``qp_us`` (solve times) is left out.
"""

from __future__ import annotations

import hashlib
import json
import sys
from typing import Any

import numpy as np

try:                                    # the layout since the layered packages
    from clmpc_app.config import lessons, presets
except ImportError:                     # before
    from clmpc_app import lessons, presets  # type: ignore[no-redef, attr-defined]
import clmpc_app.core.closed_loop as closed_loop


def digests() -> dict[str, dict[str, str]]:
    """Preset name -> {column or "events": sha256 hex}."""
    out: dict[str, dict[str, str]] = {}
    for name in presets.builtin_names():
        lesson = lessons.load(name)
        results = [closed_loop.run(presets.load(name))] if lesson is None else \
            lessons.run(lesson).segments
        row: dict[str, Any] = {}
        for result in results:                      # a lesson's runs, one after the other
            cols = result.columns
            for k in sorted(cols):
                if k != "qp_us":
                    row.setdefault(k, hashlib.sha256()).update(
                        np.ascontiguousarray(cols[k], dtype=np.float64).tobytes())
            events = "\n".join(f"{e.t!r} {e.kind} {e.text}" for e in result.trace.events)
            row.setdefault("events", hashlib.sha256()).update(events.encode())
        out[name] = {k: h.hexdigest() for k, h in row.items()}
    return out


if __name__ == "__main__":
    json.dump({"core": closed_loop.__file__, "runs": digests()}, sys.stdout, indent=1)
    sys.stdout.write("\n")
