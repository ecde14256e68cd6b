"""The history-stack inspector in a recording: ``/learning/stack`` and ``/learning/rate``.

One :class:`LearningLog` per recorded run (the main run, each compared run) holds what the
batches need from one flush to the next: the :class:`~clmpc_app.analysis.inspector.RateTracker`
(predicted and observed rates, every sample, as two more scalar entities of the batch), the
last stack view (to find the point a replacement removed) and the last p_max. The stack
entities are logged only on the samples where the stack changed (a few per second at most),
with ``send_columns``, one call per entity and batch.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import rerun as rr

from ...analysis.inspector import RateTracker
from ...core.adaptive_law import STACK_CONTROLLERS
from ...core.records import StackView, StepRecord
from .layout import (
    STACK,
    STACK_BOUNDS,
    STACK_BOUNDS_HALF_WIDTH,
    STACK_CLASSES,
    STACK_NEWEST,
    STACK_NEWEST_REPLACING,
    STACK_REPLACED,
    STACK_STORED,
    STACK_Y_SIGN,
    TIMELINE_STEP,
    TIMELINE_TIME,
)

_COLOR = np.array([c[2] for c in STACK_CLASSES], dtype=np.uint8)
_RADIUS = np.array([-c[3] for c in STACK_CLASSES], dtype=np.float32)   # < 0: UI points


@dataclass(frozen=True, slots=True)
class _Row:
    """One row of a stack entity: ``points`` (k, 2) in view coordinates (y = −p)."""

    step: int
    t: float
    points: np.ndarray
    classes: np.ndarray | None = None


_SIGNS = np.array([1.0, STACK_Y_SIGN])


def _points(phi: Sequence[float], p: Sequence[float]) -> np.ndarray:
    """Stored states (φ deg, p deg/s) as (k, 2) view coordinates."""
    return np.array((phi, p), dtype=np.float64).reshape(2, -1).T * _SIGNS


def _bounds(p_max: float) -> np.ndarray:
    """The two ±p_max lines as a (2, 2, 2) array of strips (view coordinates)."""
    x = STACK_BOUNDS_HALF_WIDTH
    return np.array([[[-x, STACK_Y_SIGN * p_max], [x, STACK_Y_SIGN * p_max]],
                     [[-x, -STACK_Y_SIGN * p_max], [x, -STACK_Y_SIGN * p_max]]])


class LearningLog:
    """Per-run state of the learning entities of one recorded run.

    Parameters
    ----------
    params
        The run's parameters (Γ values, ``sim.dt``, ``adaptive.stack_average``).
    controller
        The run's controller (default ``params["controller"]``); mrac and baseline have no
        history stack and log no stack entities (their rates are still logged: predicted 0).
    """

    def __init__(self, params: Mapping[str, Any], controller: str | None = None) -> None:
        self.tracker = RateTracker(params)
        self.has_stack = (controller or params["controller"]) in STACK_CONTROLLERS
        self._view: StackView | None = None        # the last view logged
        self._removed: np.ndarray | None = None    # the point shown as last replaced
        self._p_max = np.nan
        self._pending: dict[str, list[_Row]] = {STACK: [], STACK_REPLACED: [], STACK_BOUNDS: []}

    def set_params(self, params: Mapping[str, Any]) -> None:
        """A live parameter change (Γ, ``adaptive.stack_average``)."""
        self.tracker.set_params(params)

    def rates(self, records: Sequence[StepRecord], t: np.ndarray, w_err: np.ndarray,
              p_max: np.ndarray, mode: np.ndarray) -> np.ndarray:
        """``(n, 2)``: predicted and observed rate (1/s) of each record; queues the stack rows
        of the batch (sent by :meth:`send`).

        Parameters
        ----------
        records
            The batch, in order.
        t, w_err, p_max, mode
            Their times (s), ‖W − W*‖, p_max (deg/s) and modes.
        """
        predicted, observed = self.tracker.push_many(records, t, w_err, mode)
        if self.has_stack:
            self._queue_stack(records)
            self._queue_bounds(records, p_max)
        return np.column_stack((predicted, observed))

    @staticmethod
    def _stack_row(view: StackView, step: int, t: float) -> _Row:
        points = _points(view.phi, view.p)
        classes = np.full(len(points), STACK_STORED, dtype=np.uint16)
        if 0 <= view.newest < len(points):
            classes[view.newest] = STACK_NEWEST_REPLACING if view.replaced else STACK_NEWEST
        return _Row(step, t, points, classes)

    def _queue_stack(self, records: Sequence[StepRecord]) -> None:
        stack, replaced = self._pending[STACK], self._pending[STACK_REPLACED]
        for rec in records:
            view = rec.stack
            if view is None:
                continue
            stack.append(self._stack_row(view, rec.step, rec.t))
            prev = self._view
            if (view.replaced and prev is not None and len(prev.phi) == len(view.phi)
                    and 0 <= view.newest < len(prev.phi)):
                self._removed = _points(prev.phi[view.newest:view.newest + 1],
                                        prev.p[view.newest:view.newest + 1])
                replaced.append(_Row(rec.step, rec.t, self._removed))
            elif not view.phi and self._removed is not None:   # a purge
                self._removed = None
                replaced.append(_Row(rec.step, rec.t, np.zeros((0, 2))))
            self._view = view

    def _queue_bounds(self, records: Sequence[StepRecord], p_max: np.ndarray) -> None:
        before = np.concatenate(([self._p_max], p_max[:-1]))
        for i in np.flatnonzero(p_max != before).tolist():
            rec = records[i]
            self._pending[STACK_BOUNDS].append(_Row(rec.step, rec.t, _bounds(float(p_max[i]))))
        if len(p_max):
            self._p_max = float(p_max[-1])

    def send_snapshot(self, stream: rr.RecordingStream, step: int, t: float) -> None:
        """Send the current stack, last replaced point and bounds to ``stream`` at sample
        ``step`` (``t`` s): a file started mid-run opens with them."""
        if not self.has_stack:
            return
        rows: dict[str, list[_Row]] = {}
        if self._view is not None:
            rows[STACK] = [self._stack_row(self._view, step, t)]
        if self._removed is not None:
            rows[STACK_REPLACED] = [_Row(step, t, self._removed)]
        if np.isfinite(self._p_max):
            rows[STACK_BOUNDS] = [_Row(step, t, _bounds(self._p_max))]
        _send(rows, [stream])

    def send(self, streams: Sequence[rr.RecordingStream], prefix: str = "") -> None:
        """Send the queued stack rows to every stream (below ``prefix``) and forget them."""
        pending = self._pending
        self._pending = {entity: [] for entity in pending}
        _send(pending, streams, prefix)


def _send(rows: Mapping[str, list[_Row]], streams: Sequence[rr.RecordingStream],
          prefix: str = "") -> None:
    for entity, group in rows.items():
        if not group:
            continue
        indexes = [
            rr.TimeColumn(TIMELINE_STEP, sequence=np.array([r.step for r in group],
                                                            dtype=np.int64)),
            rr.TimeColumn(TIMELINE_TIME, duration=np.rint(
                np.array([r.t for r in group]) * 1e9).astype("timedelta64[ns]")),
        ]
        columns = _columns(entity, group)
        for stream in streams:
            stream.send_columns(prefix + entity, indexes=indexes, columns=columns)


def _columns(entity: str, rows: list[_Row]) -> Any:
    """The ``send_columns`` columns of ``rows`` of ``entity``, one row each."""
    lengths = [len(r.points) for r in rows]
    if entity == STACK_BOUNDS:
        strips = [strip for r in rows for strip in r.points]
        return rr.LineStrips2D.columns(strips=strips).partition(lengths)
    points = np.concatenate([r.points for r in rows])
    if entity == STACK_REPLACED:
        return rr.Points2D.columns(positions=points).partition(lengths)
    classes = np.concatenate([r.classes for r in rows if r.classes is not None])
    return rr.Points2D.columns(positions=points, class_ids=classes, colors=_COLOR[classes],
                               radii=_RADIUS[classes]).partition(lengths)
