"""What the closed loop (``core/closed_loop.py``) writes into its records: the one full-rank
event, the stack views (in degrees, exactly when the stack changed), the scheduled plant
changes, the divergence event, the live retunes of the stack and the controller, and what
``run`` reports (progress, QP times, the sample budget)."""

from __future__ import annotations

import math

import pytest

from clmpc_app.config import presets
from clmpc_app.core.closed_loop import SampleBudgetError, Simulation, run

DEG = 180.0 / math.pi


@pytest.fixture(scope="module")
def paper_records():
    """15 s of the paper preset: the records, and the stack as it was after each step."""
    sim = Simulation(presets.load("paper").replace({"sim.duration": 15.0}))
    recs, stacks = [], [(sim.stack.version, 0, (), ())]
    while not sim.done:
        recs.append(sim.step())
        st = sim.stack
        stacks.append((st.version, st.count, tuple(st.z[1, :st.count] * DEG),
                       tuple(st.z[2, :st.count] * DEG)))
    return recs, stacks


def test_full_rank_is_announced_once(paper_records):
    recs, _ = paper_records
    full = [(r.step, e) for r in recs for e in r.events if e.kind == "full_rank"]
    assert len(full) == 1
    step, event = full[0]
    assert event.step == step and recs[step].rank == recs[-1].rank
    assert recs[step - 1].rank < recs[step].rank or step == 0


def test_a_stack_view_comes_exactly_when_the_stack_changed_in_degrees(paper_records):
    """The stack learns before its record is made, so record k shows the stack after step k;
    the first record shows the (empty) stack too."""
    recs, stacks = paper_records
    for k, rec in enumerate(recs):
        (before, *_), (after, count, phi, p) = stacks[k], stacks[k + 1]
        assert (rec.stack is not None) == (k == 0 or after != before), k
        if rec.stack is not None:
            assert rec.stack.phi == pytest.approx(phi) and rec.stack.p == pytest.approx(p)
            assert 0 <= rec.stack.newest < count if count else rec.stack.newest == -1
    assert sum(r.stack is not None for r in recs) >= 10
    assert max(abs(x) for r in recs if r.stack for x in r.stack.phi) > 1.0   # degrees


def test_a_purge_gives_a_view_with_no_points_and_no_newest():
    params = presets.load("plant_change")
    sim = Simulation(params)
    purged = None
    while not sim.done and purged is None:
        rec = sim.step()
        if rec.stack is not None and not rec.stack.phi and rec.step > 0:
            purged = rec
    assert purged is not None, "the plant change preset purges its stack"
    assert purged.stack.newest == -1 and purged.stack.replaced is False
    assert purged.stack.lambda_min == 0.0


def test_a_scheduled_plant_change_is_an_event_of_its_sample():
    params = presets.load("plant_change")
    (t_change, w_new), *_ = params["plant.changes"]
    sim = Simulation(params.replace({"sim.duration": t_change + 1.0}))
    found = []
    while not sim.done:
        rec = sim.step()
        found += [(rec, e) for e in rec.events if e.kind == "plant_change"]
    assert len(found) == 1
    rec, event = found[0]
    assert event.step == rec.step and event.t == rec.t == pytest.approx(t_change)
    assert event.text.startswith("plant change: W* -> [") and event.text.endswith("(scheduled)")
    assert rec.W_true == pytest.approx(tuple(w_new))


def test_a_divergence_is_an_error_event_one_sample_later():
    params = presets.load("paper").replace({"controller": "baseline", "sim.duration": 30.0})
    result = run(params)
    assert result.diverged
    (event,) = [e for e in result.trace.events if e.kind == "divergence"]
    assert event.level == "ERROR" and event.text.startswith("divergence: ")
    last_t = result.columns["t"][-1]
    assert event.t == pytest.approx(last_t + params["sim.dt"])
    calls = []
    run(params, progress=lambda k, n: calls.append((k, n)))
    n_kept = result.columns["t"].size
    assert calls[-1] == (n_kept, round(30.0 / params["sim.dt"]) + 1)   # where it stopped


def test_live_retunes_reach_the_history_stack_and_the_controller():
    sim = Simulation(presets.load("paper"))
    sim.step()
    events = sim.set_params({"adaptive.rank_tol": 0.3, "adaptive.novelty_tol": 0.2,
                             "mpc.q_phi": 7.0}, source="test")
    assert (sim.stack.rank_tol, sim.stack.novelty_tol) == (0.3, 0.2)
    assert sim.params["mpc.q_phi"] == 7.0
    assert [e.text for e in events] == ["adaptive.rank_tol: 0.1 -> 0.3 (test)",
                                       "adaptive.novelty_tol: 0.08 -> 0.2 (test)",
                                       "mpc.q_phi: " + events[2].text.split(": ", 1)[1]]
    assert events[2].text.endswith("-> 7 (test)")
    before = sim.control.settings
    sim.set_params({"limits.p_max": 40.0})
    assert sim.control.settings != before and sim.control.settings.p_max == pytest.approx(
        40.0 / DEG)


def test_run_reports_progress_qp_times_and_the_budget():
    params = presets.load("paper").replace({"sim.duration": 30.0})      # switches at 22.8 s
    calls = []
    result = run(params, progress=lambda k, n: calls.append((k, n)))
    n = result.columns["t"].size
    assert calls[-1] == (n, n) and all(b == n for _, b in calls)
    assert calls[0][0] == 1 and len(calls) >= 50           # about every 1 %
    assert result.qp_us and all(us > 0 for us in result.qp_us)
    with pytest.raises(SampleBudgetError) as info:
        run(params, max_samples=100)
    assert (info.value.samples, info.value.budget) == (n, 100)
