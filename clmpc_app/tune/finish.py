"""The end of a tune: classify the trials, validate the Pareto points, write the outputs.

Validations are kept in ``DIR/validation.json`` (by trial number), so that running the same
command on a finished tune validates only Pareto points it has not validated yet.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ..support.atomic import write_text_atomic
from ..sweep.engine import Backend, StopFlag
from .folder import TuneFolder
from .results import StudyResults, collect
from .spec import Tune
from .study import Studies
from .validate import Validation, as_json, validate

CACHE = "validation.json"


def _cached(folder: Path, tune: Tune) -> dict[int, Validation]:
    try:
        doc = json.loads((folder / CACHE).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    if doc.get("hash") != tune.digest():
        return {}
    return {int(k): Validation(int(k), tuple(v["holdout_values"]),
                               tuple(v["holdout_constraints"]), tuple(v["holdout_failing"]),
                               v["preset_metrics"]) for k, v in doc["trials"].items()}


def finish(tune: Tune, out: Path, backend_factory: Callable[[dict[str, Any]], Backend],
           complete: bool, warn: Callable[[str], None] = print,
           note: Callable[[str], None] | None = None) -> tuple[StudyResults, list[Validation],
                                                               Path]:
    """Write every output of ``out``; validate the Pareto points when ``complete``."""
    folder = TuneFolder.open(out, tune)
    try:
        results = collect(tune, Studies(tune, folder.url).stored)
        cache = _cached(folder.path, tune)
        chosen = results.pareto[:tune.points] if complete else []
        todo = [p for p in chosen if p.number not in cache]
        if todo:
            if note:
                note(f"validating {len(todo)} Pareto points on the held-out set "
                     f"({len(tune.holdout.runs)} runs each, and each preset once)")
            with StopFlag() as stop:
                backend = backend_factory(tune.start.as_dict())
                try:
                    for v in validate(tune, todo, backend, stop, warn):
                        cache[v.number] = v
                finally:
                    backend.close(cancel=stop.requested)
            write_text_atomic(folder.path / CACHE, json.dumps(
                {"hash": tune.digest(), "trials": {str(k): as_json(v) for k, v in
                                                   sorted(cache.items())}}, indent=1) + "\n")
        checks = [cache[p.number] for p in chosen if p.number in cache]
        from .report import write_all

        index = write_all(folder.path, tune, results, checks, complete)
    finally:
        folder.close()
    return results, checks, index
