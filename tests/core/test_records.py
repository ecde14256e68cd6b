"""The records of a run (``core/records.py``): how a :class:`Trace` packs samples into chunks
and hands them to its sinks, what a streaming trace keeps of the events, and deferred MPC
plans computed in batches per planner."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from clmpc_app.config import presets
from clmpc_app.core import records
from clmpc_app.core.closed_loop import Simulation
from clmpc_app.core.records import COLUMNS, Event, Prediction, Trace, materialize


@pytest.fixture(scope="module")
def samples():
    sim = Simulation(presets.load("paper").replace({"sim.duration": 1.0}))
    return [sim.step() for _ in range(10)]


def test_chunk_rows_must_be_at_least_one_and_one_seals_every_sample(samples):
    with pytest.raises(ValueError, match=r"^chunk_rows must be at least 1$"):
        Trace(chunk_rows=0)
    seen = []
    trace = Trace(keep=False, sinks=[lambda cols, ev: seen.append(len(cols["t"]))],
                  chunk_rows=1)
    for rec in samples[:3]:
        trace.append(rec)
    assert seen == [1, 1, 1] and len(trace) == 3


def test_a_chunk_is_sealed_when_it_holds_chunk_rows_samples_not_before(samples):
    seen = []
    trace = Trace(sinks=[lambda cols, ev: seen.append(cols["t"].tolist())], chunk_rows=3)
    for rec in samples[:2]:
        trace.append(rec)
    assert seen == [] and len(trace) == 2
    trace.append(samples[2])
    assert seen == [[r.t for r in samples[:3]]]
    for rec in samples[3:7]:
        trace.append(rec)
    trace.flush()                                   # the partial chunk goes on flush
    assert [len(c) for c in seen] == [3, 3, 1]
    assert trace.columns()["t"].tolist() == [r.t for r in samples[:7]]
    assert set(trace.columns()) == set(COLUMNS)


def test_the_columns_are_read_only_and_a_streaming_trace_has_none(samples):
    kept = Trace()
    for rec in samples:
        kept.append(rec)
    cols = kept.columns()
    with pytest.raises(ValueError, match="read-only"):
        cols["phi"][0] = 1.0
    streaming = Trace(keep=False)
    streaming.append(samples[0])
    with pytest.raises(ValueError, match=r"^this trace streamed its columns to its sinks "
                                         r"\(keep=False\)$"):
        streaming.columns()


@pytest.mark.patches_core
def test_a_streaming_trace_keeps_the_first_events_and_counts_the_rest(samples, monkeypatch):
    monkeypatch.setattr(records, "MAX_STREAM_EVENTS", 5)
    events_seen = []
    trace = Trace(keep=False, sinks=[lambda cols, ev: events_seen.extend(ev)], chunk_rows=2)
    for i, rec in enumerate(samples[:8]):      # 2 events per sample: 16 in all
        evs = tuple(Event(rec.t, rec.step, "plant_change", f"e{i}.{j}") for j in range(2))
        trace.append(dataclasses.replace(rec, events=evs))
    trace.flush()
    assert [e.text for e in trace.events] == ["e0.0", "e0.1", "e1.0", "e1.1", "e2.0"]
    assert trace.events_dropped == 11               # summed over the chunks, not the last
    assert len(events_seen) == 16                   # the sinks see every one
    full = Trace(keep=True, chunk_rows=2)
    for rec in samples[:8]:
        full.append(dataclasses.replace(rec, events=(Event(rec.t, rec.step, "switch", "x"),)))
    full.flush()
    assert len(full.events) == 8 and full.events_dropped == 0


class ScaledPlanner:
    """A planner whose plans are its inputs times ``scale`` (a Planner of the Protocol)."""

    def __init__(self, scale: float) -> None:
        self.scale = scale
        self.calls = 0

    def plans(self, t, x, nu_plan):
        self.calls += 1
        m = len(t)
        return (t[:, None] + np.arange(3) * self.scale, x[:, :1] * self.scale + np.zeros((m, 3)),
                x[:, 1:] * self.scale + np.zeros((m, 3)), nu_plan * self.scale)


def test_deferred_plans_are_computed_in_one_batch_per_planner():
    a, b = ScaledPlanner(1.0), ScaledPlanner(10.0)
    plans = [Prediction.deferred(a, 1.0, (0.1, 0.2), np.array([1.0, 2.0, 3.0])),
             Prediction.deferred(b, 2.0, (0.3, 0.4), np.array([4.0, 5.0, 6.0])),
             Prediction.deferred(a, 3.0, (0.5, 0.6), np.array([7.0, 8.0, 9.0]))]
    materialize(plans)
    assert (a.calls, b.calls) == (1, 1)
    assert plans[0].t.tolist() == [1.0, 2.0, 3.0] and plans[2].phi.tolist() == [0.5] * 3
    assert plans[1].t.tolist() == [2.0, 12.0, 22.0]
    assert plans[1].p.tolist() == pytest.approx([4.0] * 3)
    assert plans[1].nu_avail.tolist() == [40.0, 50.0, 60.0]
    materialize(plans)                               # computed once
    assert (a.calls, b.calls) == (1, 1)


def test_a_plan_read_before_a_batch_is_computed_alone_and_an_eager_one_never():
    a = ScaledPlanner(2.0)
    lone = Prediction.deferred(a, 1.0, (0.1, 0.2), np.array([1.0, 1.0, 1.0]), slack=0.5)
    assert lone.nu_avail.tolist() == [2.0, 2.0, 2.0] and a.calls == 1
    assert lone.slack == 0.5 and np.isnan(lone.solve_us)
    eager = Prediction(np.array([0.0]), np.array([1.0]), np.array([2.0]), np.array([3.0]))
    materialize([eager, lone])
    assert a.calls == 1 and eager.p.tolist() == [2.0]
