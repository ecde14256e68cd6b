"""Buffering step records and turning them into rerun chunks, many samples at a time.

Logging one sample to 17 entities with ``rr.log`` costs hundreds of µs; this module keeps
the per-sample work to appending the record to a list and converts a whole batch at flush
(columns are pulled from the records with ``np.fromiter``):

- the per-sample scalars become one Arrow record batch with one list column per entity,
  split into one chunk per entity by ``rerun.chunk.Chunk.from_record_batch`` and sent with
  ``rr.send_chunks`` (one native call for all entities: about 4x cheaper than one
  ``send_columns`` per entity);
- the MPC plans (``rr.LineStrips2D``, one row per solve) likewise, in a second batch;
- events (``rr.TextLog``, a few per run) go through ``send_columns``.

Every row carries explicit ``step`` (sequence) and ``sim_time`` (duration) indexes, so no
thread-local ``set_time`` state is involved and any thread may flush.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from itertools import chain
from operator import attrgetter

import numpy as np
import pyarrow as pa
import rerun as rr
from rerun.chunk import Chunk

from ...analysis.inspector import weight_error
from ...core.records import Event, Prediction, StepRecord, columns, materialize
from .layout import (
    DEFAULT_M,
    DERIVED,
    EVENTS,
    FIELDS,
    PLAN,
    PLAN_GUIDES,
    PLAN_X_PER_S,
    PLAN_Y_SIGN,
    TIMELINE_STEP,
    TIMELINE_TIME,
    series_for,
)
from .learning import LearningLog
from .review import RunReview

_SCALARS = rr.Scalars.descriptor_scalars()
_SCALAR_META = {
    b"rerun:kind": b"data",
    b"rerun:archetype": _SCALARS.archetype.encode(),
    b"rerun:component": _SCALARS.component.encode(),
    b"rerun:component_type": _SCALARS.component_type.encode(),
}


@dataclass(slots=True)
class SampleBuffer:
    """Records and events logged since the last flush.

    The records are kept as they are (they must not be mutated after logging); the
    per-sample cost is one list append.
    """

    records: list[StepRecord] = field(default_factory=list)
    events: list[Event] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.records)

    def take(self) -> SampleBuffer:
        """Move the contents into a new buffer and leave this one empty."""
        out = SampleBuffer(self.records, self.events)
        self.records, self.events = [], []
        return out


@dataclass(frozen=True, slots=True)
class SourceLayout:
    """Where each value sits in the source matrix of a plant with m weights.

    Attributes
    ----------
    names
        The source matrix's columns: the export row (with W and W*), the other record fields
        (``extra``), the derived values.
    index
        Column of each name.
    entity_columns
        Per entity of :func:`~.layout.series_for`, its columns.
    """

    m: int
    names: tuple[str, ...]
    extra: tuple[str, ...]
    index: dict[str, int]
    entity_columns: tuple[np.ndarray, ...]
    w: np.ndarray
    w_true: np.ndarray

    @property
    def n_row(self) -> int:
        """Values of one export row."""
        return len(self.names) - len(self.extra) - len(DERIVED)


@functools.cache
def source_layout(m: int) -> SourceLayout:
    """The :class:`SourceLayout` of a plant with m weights (cached)."""
    cols = columns(m)
    # Record fields the export row (StepRecord.row, which run() computes anyway for the
    # trace) does not hold.
    extra = tuple(f for f in FIELDS if f not in cols)
    names = (*cols, *extra, *DERIVED)
    index = {name: i for i, name in enumerate(names)}
    return SourceLayout(
        m, names, extra, index,
        tuple(np.array([index[n] for n in s.names]) for s in series_for(m)),
        np.array([index[f"W{i}"] for i in range(m)]),
        np.array([index[f"Wtrue{i}"] for i in range(m)]))


_DEFAULT = source_layout(DEFAULT_M)
#: The source matrix's columns for the default plant.
SOURCE: tuple[str, ...] = _DEFAULT.names
_EXTRA = _DEFAULT.extra
_GET_EXTRA = attrgetter(*_EXTRA)
_INDEX_FIELDS = [pa.field(TIMELINE_STEP, pa.int64()),
                 pa.field(TIMELINE_TIME, pa.duration("ns"))]


def layout_of(records: Sequence[StepRecord]) -> SourceLayout:
    """The :class:`SourceLayout` of a batch (its plant's m, from the first record)."""
    return source_layout(len(records[0].W)) if records else _DEFAULT


def source_matrix(records: Sequence[StepRecord], thresholds: Mapping[str, float],
                  learning: LearningLog | None = None) -> np.ndarray:
    """``(n, len(SOURCE))`` float64: every value the scalar entities need, one row a sample.

    The rates come from ``learning`` (which also queues the batch's stack rows); without
    it they are NaN.
    """
    n = len(records)
    lay = layout_of(records)
    ix = lay.index
    rows = np.array([r.row() for r in records], dtype=np.float64).reshape(n, lay.n_row)
    extra = np.fromiter(chain.from_iterable(map(_GET_EXTRA, records)), dtype=np.float64,
                        count=n * len(_EXTRA)).reshape(n, len(_EXTRA))
    base = np.hstack((rows, extra))
    if learning is None:
        rates = np.full((n, 2), np.nan)
    else:
        rates = learning.rates(records, base[:, ix["t"]],
                               weight_error(base[:, lay.w], base[:, lay.w_true]),
                               base[:, ix["p_max"]], base[:, ix["mode"]])
    derived = np.column_stack((-base[:, ix["p_max"]], np.full(n, thresholds["eps_tol"]),
                               np.full(n, thresholds["eps_back"]), rates))
    return np.hstack((base, derived))


@functools.lru_cache(maxsize=32)
def _offsets(n: int, k: int) -> pa.Array:
    return pa.array(np.arange(0, n * k + 1, k, dtype=np.int32))


def _list_column(block: np.ndarray) -> pa.ListArray:
    """An ``(n, k)`` float block as an Arrow ``list<double>`` column, one list per row."""
    n, k = block.shape
    return pa.ListArray.from_arrays(_offsets(n, k),
                                    pa.array(np.ascontiguousarray(block).ravel()))


def _duration_ns(t: np.ndarray) -> np.ndarray:
    return np.rint(np.asarray(t, dtype=np.float64) * 1e9).astype(np.int64)


def _index_arrays(steps: np.ndarray, times: np.ndarray) -> list[pa.Array]:
    return [pa.array(np.asarray(steps).astype(np.int64)),
            pa.array(_duration_ns(times), type=pa.duration("ns"))]


def scalar_chunks(records: Sequence[StepRecord], thresholds: Mapping[str, float],
                  prefix: str = "", learning: LearningLog | None = None,
                  review: RunReview | None = None) -> list[Chunk]:
    """One chunk per entity of :func:`~.layout.series_for` holding every sample of ``records``;
    ``prefix`` (e.g. ``/compare/clmrac``) goes before every entity path; ``learning`` gives
    the rates (and queues the stack rows, see :func:`source_matrix`); ``review`` adds the
    3D rolls (``Transform3D`` columns of its own entities, no prefix) and queues the state
    lanes."""
    src = source_matrix(records, thresholds, learning)
    lay = layout_of(records)
    fields = list(_INDEX_FIELDS)
    arrays = _index_arrays(src[:, lay.index["step"]], src[:, lay.index["t"]])
    for s, cols in zip(series_for(lay.m), lay.entity_columns, strict=True):
        arr = _list_column(src[:, cols])
        path = prefix + s.path
        meta = {**_SCALAR_META, b"rerun:entity_path": path.encode()}
        fields.append(pa.field(f"{path}:{_SCALARS.component}", arr.type, metadata=meta))
        arrays.append(arr)
    if review is not None:
        for fld, col in review.push(records, src, lay.index):
            fields.append(fld)
            arrays.append(col)
    batch = pa.RecordBatch.from_arrays(arrays, schema=pa.schema(fields))
    return Chunk.from_record_batch(batch, index=[TIMELINE_STEP, TIMELINE_TIME])


def _indexes(steps: Sequence[int], times: Sequence[float]) -> list[rr.TimeColumn]:
    return [rr.TimeColumn(TIMELINE_STEP, sequence=np.asarray(steps, dtype=np.int64)),
            rr.TimeColumn(TIMELINE_TIME,
                          duration=_duration_ns(np.asarray(times)).astype("timedelta64[ns]"))]


def send_events(stream: rr.RecordingStream, events: Sequence[Event], prefix: str = "") -> None:
    """Log ``events`` on ``/events`` (below ``prefix``) as ``rr.TextLog``, each at its own
    simulation time."""
    if not events:
        return
    events = sorted(events, key=lambda e: (e.step, e.t))
    stream.send_columns(
        prefix + EVENTS, indexes=_indexes([e.step for e in events], [e.t for e in events]),
        columns=rr.TextLog.columns(text=[e.text for e in events],
                                   level=[e.level for e in events]))


_LINES = rr.LineStrips2D.descriptor_strips()
_POINT = pa.list_(pa.field("item", pa.float32(), nullable=False), 2)
_STRIP = pa.list_(pa.field("item", _POINT, nullable=False))
_STRIPS_META = {
    b"rerun:kind": b"data",
    b"rerun:archetype": _LINES.archetype.encode(),
    b"rerun:component": _LINES.component.encode(),
    b"rerun:component_type": _LINES.component_type.encode(),
}


def _strips_column(points: np.ndarray, strip_lengths: np.ndarray,
                   strips_per_row: int) -> pa.ListArray:
    """Line strips as one Arrow ``LineStrip2D`` column.

    ``points`` (P, 2) are the strips' points one after the other, ``strip_lengths`` the
    points of each strip, and every row holds ``strips_per_row`` consecutive strips.
    """
    n_strips = len(strip_lengths)
    strip_offsets = np.concatenate(([0], np.cumsum(strip_lengths))).astype(np.int32)
    row_offsets = np.arange(0, n_strips + 1, strips_per_row, dtype=np.int32)
    flat = pa.FixedSizeListArray.from_arrays(
        pa.array(np.ascontiguousarray(points, dtype=np.float32).ravel()), type=_POINT)
    inner = pa.ListArray.from_arrays(pa.array(strip_offsets), flat, type=_STRIP)
    return pa.ListArray.from_arrays(pa.array(row_offsets), inner)


def _prediction(rec: StepRecord) -> Prediction:
    if rec.prediction is None:
        raise ValueError(f"record {rec.step} has no MPC plan")
    return rec.prediction


def _plan_group(plans: Sequence[StepRecord]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Plans of equal horizon: strip points (φ, p, ν_avail per solve), lengths, guide points.

    x is the time ahead (scaled), y the signed value; each φ / p strip starts at the state
    measured at the solve; the ν_avail strip has move i at the i-th plan point and holds the
    last move after the control horizon; the guides are r, +p_max, -p_max over the horizon.
    """
    preds = [_prediction(r) for r in plans]
    t = np.array([pr.t for pr in preds], dtype=np.float64)
    m, n = t.shape
    t0 = np.array([r.t for r in plans])
    x = np.concatenate((np.zeros((m, 1)), t - t0[:, None]), axis=1) * PLAN_X_PER_S

    def with_start(start: np.ndarray, values: list[np.ndarray]) -> np.ndarray:
        y = np.concatenate((start[:, None], np.array(values, dtype=np.float64)), axis=1)
        return np.stack((x, y * PLAN_Y_SIGN), axis=-1)

    phi = with_start(np.array([r.phi_meas for r in plans]), [pr.phi for pr in preds])
    p = with_start(np.array([r.p_meas for r in plans]), [pr.p for pr in preds])
    nu = np.array([pr.nu_avail for pr in preds], dtype=np.float64).reshape(m, -1)
    if nu.shape[1] == 0:
        nu = np.zeros((m, 1))
    nu = np.concatenate((nu, np.repeat(nu[:, -1:], max(0, n - nu.shape[1]), axis=1)),
                        axis=1)[:, :n]
    nu_pts = np.stack((x[:, :-1], nu * PLAN_Y_SIGN), axis=-1)
    points = np.concatenate((phi, p, nu_pts), axis=1).reshape(-1, 2)
    lengths = np.tile([n + 1, n + 1, n], m)
    levels = np.array([[r.r, r.p_max, -r.p_max] for r in plans]) * PLAN_Y_SIGN   # (m, 3)
    ends = np.stack((np.zeros(m), x[:, -1]), axis=1)                             # (m, 2)
    guides = np.stack((np.broadcast_to(ends[:, None, :], (m, 3, 2)),
                       np.broadcast_to(levels[:, :, None], (m, 3, 2))), axis=-1)
    return points, lengths, guides.reshape(-1, 2)


def _plan_columns(plans: Sequence[StepRecord]) -> tuple[pa.ListArray, pa.ListArray]:
    """The ``/mpc/prediction`` and guides columns of ``plans`` (grouped by horizon length)."""
    materialize([_prediction(r) for r in plans])  # deferred plans: one product, not one each
    points, lengths, guides = [], [], []
    start = 0
    for k in range(1, len(plans) + 1):
        if k == len(plans) or (len(_prediction(plans[k]).t)
                               != len(_prediction(plans[start]).t)):
            pts, lens, gds = _plan_group(plans[start:k])
            points.append(pts)
            lengths.append(lens)
            guides.append(gds)
            start = k
    guide_lengths = np.full(3 * len(plans), 2)
    return (_strips_column(np.concatenate(points), np.concatenate(lengths), 3),
            _strips_column(np.concatenate(guides), guide_lengths, 3))


def plan_chunks(plans: Sequence[StepRecord], prefix: str = "") -> list[Chunk]:
    """The chunks of ``/mpc/prediction`` and ``/mpc/prediction/guides``, one row a solve.

    The ν_avail strip is the planned input: move i applies from the i-th plan point on and
    is held after the control horizon.
    """
    if not plans:
        return []
    plan_col, guide_col = _plan_columns(plans)
    fields = list(_INDEX_FIELDS)
    arrays = _index_arrays(np.array([r.step for r in plans]), np.array([r.t for r in plans]))
    for path, col in ((prefix + PLAN, plan_col), (prefix + PLAN_GUIDES, guide_col)):
        meta = {**_STRIPS_META, b"rerun:entity_path": path.encode()}
        fields.append(pa.field(f"{path}:{_LINES.component}", col.type, metadata=meta))
        arrays.append(col)
    batch = pa.RecordBatch.from_arrays(arrays, schema=pa.schema(fields))
    return Chunk.from_record_batch(batch, index=[TIMELINE_STEP, TIMELINE_TIME])


def send_batch(streams: Sequence[rr.RecordingStream], buf: SampleBuffer,
               thresholds: Mapping[str, float], learning: LearningLog | None = None,
               prefix: str = "", review: RunReview | None = None) -> None:
    """Send a buffer to every stream (below ``prefix``): scalars, 3D rolls and plans as
    chunks, the stack rows of ``learning``, the lane rows of ``review``, then events."""
    records = buf.records
    chunks = scalar_chunks(records, thresholds, prefix, learning, review) if records else []
    chunks += plan_chunks([r for r in records if r.prediction is not None], prefix)
    for stream in streams:
        if chunks:
            rr.send_chunks(chunks, recording=stream)
    if learning is not None:
        learning.send(streams, prefix)
    if review is not None:
        review.send(streams)
    for stream in streams:
        send_events(stream, buf.events, prefix)
