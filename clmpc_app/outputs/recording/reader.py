"""Reading a clmpc ``.rrd`` back into numpy with rerun's own reader (``rerun.chunk``).

For tests, notebooks and cross-checks against ``--export``: :func:`load_recording` reads
every chunk of the file's recording (also a file without footer, e.g. one cut short) and
:class:`LoadedRecording` returns the series of an entity sorted by step.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
from rerun.chunk import RrdReader

from .layout import (
    PLAN,
    PLAN_SERIES,
    PLAN_X_PER_S,
    PLAN_Y_SIGN,
    STACK,
    STACK_NEWEST,
    STACK_NEWEST_REPLACING,
    STACK_Y_SIGN,
    TIMELINE_STEP,
    TIMELINE_TIME,
)


@dataclass(frozen=True, slots=True)
class ScalarSeries:
    """One multi-scalar entity: ``values[i, j]`` is series ``names[j]`` at ``step[i]``."""

    step: np.ndarray
    t: np.ndarray
    values: np.ndarray
    names: tuple[str, ...]

    def column(self, name: str) -> np.ndarray:
        """The values of series ``name``."""
        return self.values[:, self.names.index(name)]


@dataclass(frozen=True, slots=True)
class LoggedEvent:
    """A ``/events`` row."""

    t: float
    step: int
    level: str
    text: str


@dataclass(frozen=True, slots=True)
class LoggedState:
    """A row of a state lane (``/state/...``): the state entered at ``t`` / ``step``."""

    t: float
    step: int
    state: str | None


@dataclass(frozen=True, slots=True)
class LoggedPlan:
    """One MPC plan: ``t_ahead`` (s, from the solve) and the strips' values in user units."""

    t: float
    step: int
    t_ahead: np.ndarray
    values: dict[str, np.ndarray]


@dataclass(frozen=True, slots=True)
class LoggedStack:
    """One ``/learning/stack`` row (or ``/learning/stack/replaced``, without classes): the
    points in user units, φ deg and p deg/s, and their class ids
    (:data:`~.layout.STACK_CLASSES`)."""

    t: float
    step: int
    phi: np.ndarray
    p: np.ndarray
    classes: np.ndarray

    @property
    def newest(self) -> int:
        """Index of the point marked newest, −1 if none."""
        hits = np.flatnonzero(np.isin(self.classes, (STACK_NEWEST, STACK_NEWEST_REPLACING)))
        return int(hits[0]) if len(hits) else -1

    @property
    def replaced(self) -> bool:
        """The newest point replaced an older one."""
        return bool(np.any(self.classes == STACK_NEWEST_REPLACING))


@dataclass(slots=True)
class LoadedRecording:
    """All temporal rows and static components of a recording, by entity path."""

    path: Path
    rows: dict[str, list[dict[str, Any]]] = field(default_factory=lambda: defaultdict(list))
    static: dict[str, dict[str, Any]] = field(default_factory=lambda: defaultdict(dict))
    timelines: dict[str, set[str]] = field(default_factory=lambda: defaultdict(set))
    blueprints: int = 0
    #: Static rows logged per entity and component (a mesh logged once: 1).
    static_rows: dict[str, dict[str, int]] = field(
        default_factory=lambda: defaultdict(lambda: defaultdict(int)))

    @property
    def entities(self) -> set[str]:
        """Entity paths with temporal data."""
        return set(self.rows)

    @property
    def scalar_entities(self) -> set[str]:
        """The entities whose temporal rows are ``rr.Scalars`` (what :meth:`scalars` reads)."""
        return {e for e, rows in self.rows.items() if rows and "Scalars:scalars" in rows[0]}

    def _sorted(self, entity: str) -> list[dict[str, Any]]:
        if entity not in self.rows:
            raise KeyError(f"no temporal data on {entity} in {self.path}")
        return sorted(self.rows[entity], key=lambda r: (r[TIMELINE_STEP], r[TIMELINE_TIME]))

    def scalars(self, entity: str) -> ScalarSeries:
        """The ``rr.Scalars`` rows of ``entity`` sorted by step."""
        rows = self._sorted(entity)
        values = np.array([r["Scalars:scalars"] for r in rows], dtype=np.float64)
        names = tuple(self.static.get(entity, {}).get("SeriesLines:names") or ())
        return ScalarSeries(_steps(rows), _times(rows), values, names)

    def events(self) -> list[LoggedEvent]:
        """The ``/events`` rows sorted by step."""
        out = []
        for r in self._sorted("/events"):
            for text, level in zip(r["TextLog:text"], r.get("TextLog:level") or [],
                                   strict=False):
                out.append(LoggedEvent(_seconds(r[TIMELINE_TIME]), int(r[TIMELINE_STEP]),
                                       level, text))
        return out

    def plans(self, entity: str = PLAN,
              names: tuple[str, ...] = PLAN_SERIES) -> list[LoggedPlan]:
        """The MPC plans (``rr.LineStrips2D``) with the y sign and x scale undone."""
        out = []
        for r in self._sorted(entity):
            strips = [np.asarray(s, dtype=np.float64) for s in r["LineStrips2D:strips"]]
            values = {n: s[:, 1] * PLAN_Y_SIGN for n, s in zip(names, strips, strict=False)}
            out.append(LoggedPlan(_seconds(r[TIMELINE_TIME]), int(r[TIMELINE_STEP]),
                                  strips[0][:, 0] / PLAN_X_PER_S, values))
        return out

    def transforms(self, entity: str) -> tuple[np.ndarray, np.ndarray]:
        """The ``Transform3D`` quaternion rows of ``entity`` sorted by step: steps and an
        ``(n, 4)`` array in (x, y, z, w) order."""
        rows = [r for r in self._sorted(entity) if r.get("Transform3D:quaternion")]
        quats = np.array([r["Transform3D:quaternion"][0] for r in rows], dtype=np.float64)
        return _steps(rows), quats.reshape(-1, 4)

    def states(self, entity: str) -> list[LoggedState]:
        """The ``rr.StateChange`` rows of a state lane sorted by step."""
        return [LoggedState(_seconds(r[TIMELINE_TIME]), int(r[TIMELINE_STEP]),
                            (r.get("StateChange:state") or [None])[0])
                for r in self._sorted(entity)]

    def stack_frames(self, entity: str = STACK) -> list[LoggedStack]:
        """The ``rr.Points2D`` rows of a stack entity sorted by step, y sign undone (none for a
        controller without a history stack)."""
        if entity not in self.rows:
            return []
        out = []
        for r in self._sorted(entity):
            pts = np.asarray(r.get("Points2D:positions") or [], dtype=np.float64).reshape(-1, 2)
            classes = np.asarray(r.get("Points2D:class_ids") or [], dtype=np.int64)
            out.append(LoggedStack(_seconds(r[TIMELINE_TIME]), int(r[TIMELINE_STEP]),
                                   pts[:, 0], pts[:, 1] * STACK_Y_SIGN, classes))
        return out


def _seconds(value: Any) -> float:
    return float(value.total_seconds()) if hasattr(value, "total_seconds") else float(value)


def _steps(rows: list[dict[str, Any]]) -> np.ndarray:
    return np.array([r[TIMELINE_STEP] for r in rows], dtype=np.int64)


def _times(rows: list[dict[str, Any]]) -> np.ndarray:
    return np.array([_seconds(r[TIMELINE_TIME]) for r in rows], dtype=np.float64)


def _rows(batch: pa.RecordBatch) -> list[dict[str, Any]]:
    names = [n for n in batch.schema.names if n != "rerun.controls.RowId"]
    cols = {n: batch.column(n).to_pylist() for n in names}
    return [{n: cols[n][i] for n in names} for i in range(batch.num_rows)]


@dataclass(frozen=True, slots=True)
class BlueprintView:
    """One view of a recording's blueprint."""

    name: str
    kind: str
    origin: str
    contents: tuple[str, ...]
    #: Entity -> the series names the view shows instead of the stored ones (its
    #: ``SeriesLines:names`` override).
    series_names: Mapping[str, tuple[str, ...]] = field(default_factory=dict)


def _latest(batch: pa.RecordBatch, column: str, many: bool = False) -> Any:
    """The last row's value of ``column`` (a list if ``many``, else its single item)."""
    if column not in batch.schema.names:
        return None
    value = batch.column(column).to_pylist()[-1]
    if many or not isinstance(value, list):
        return value
    return value[0] if value else None


def load_blueprint_views(path: str | Path) -> list[BlueprintView]:
    """The views of the (first) blueprint stored in ``path``: name, class, origin, contents."""
    reader = RrdReader(Path(path))
    stores = reader.blueprints()
    if not stores:
        return []
    views: dict[str, dict[str, Any]] = defaultdict(dict)
    for chunk in reader.stream(store=stores[0]):
        entity = chunk.entity_path
        if not entity.startswith("/view/"):
            continue
        batch = chunk.to_record_batch()
        view = views[entity.split("/")[2]]
        _, _, tail = entity.partition("/ViewContents/overrides")
        if tail and "/visualizers/" in tail:
            given = batch.column("SeriesLines:names").to_pylist() \
                if "SeriesLines:names" in batch.schema.names else []
            names = next((n for n in reversed(given) if n is not None), None)
            if names is not None:
                target = tail.split("/visualizers/")[0]
                view.setdefault("series_names", {})[target] = tuple(names)
            continue
        for key, column in (("name", "ViewBlueprint:display_name"),
                            ("kind", "ViewBlueprint:class_identifier"),
                            ("origin", "ViewBlueprint:space_origin"),
                            ("contents", "ViewContents:query")):
            value = _latest(batch, column, many=key == "contents")
            if value is not None:
                view[key] = value
    return [BlueprintView(v.get("name", ""), v.get("kind", ""), v.get("origin", "/"),
                          tuple(v.get("contents") or ()), v.get("series_names", {}))
            for v in views.values()]


def load_recording(path: str | Path) -> LoadedRecording:
    """Read the (first) recording of ``path``, also if the file has no footer.

    Raises
    ------
    RuntimeError
        If rerun cannot read the file at all.
    """
    path = Path(path)
    reader = RrdReader(path)
    out = LoadedRecording(path)
    out.blueprints = len(reader.blueprints())
    for chunk in reader.stream():
        rows = _rows(chunk.to_record_batch())
        entity = chunk.entity_path
        if chunk.is_static:
            for r in rows:
                present = {k: v for k, v in r.items() if v is not None}
                out.static[entity].update(present)
                for k in present:
                    out.static_rows[entity][k] += 1
            continue
        out.timelines[entity].update(chunk.timeline_names)
        out.rows[entity].extend(rows)
    return out
