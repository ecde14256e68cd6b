"""Compared controllers in the runner (real Simulation, real thread): set_compared, lockstep,
live values per controller, Reset, divergence and faults of a compared run."""

from __future__ import annotations

import dataclasses
import math
import threading
from typing import Any

import helpers
import pytest

from clmpc_app.analysis import compare
from clmpc_app.config import presets
from clmpc_app.core.closed_loop import Simulation, run
from clmpc_app.core.params import ParamError, Params
from clmpc_app.core.records import Event, StepRecord
from clmpc_app.runner import SPEED_FASTEST, ComparedRecord, Runner

wait_for = helpers.wait_for

#: Fields that are timings (or computed on demand) and may differ between equal runs.
_TIMING = {"qp_us", "_row"}


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    if isinstance(a, tuple) and isinstance(b, tuple):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return a == b


def assert_same_records(got: list[StepRecord], want: list[StepRecord], what: str) -> None:
    """Field by field (timings aside; an MPC plan is compared by whether there is one)."""
    assert len(got) == len(want), what
    for rg, rw in zip(got, want, strict=True):
        for f in dataclasses.fields(StepRecord):
            if f.name in _TIMING:
                continue
            x, y = getattr(rg, f.name), getattr(rw, f.name)
            if f.name == "prediction":
                assert (x is None) == (y is None), (what, rg.step, f.name)
            else:
                assert _same(x, y), (what, rg.step, f.name, x, y)


@pytest.fixture
def noisy() -> Params:
    """The paper preset with sensor noise (so "same noise sequence" is tested too), 8 s: the
    history stack reaches full rank on the way."""
    return presets.load("paper").replace({"sim.duration": 8.0, "plant.noise": (0.02, 0.1)})


class Collector:
    """Every compared record, per (generation, controller), and the order of everything."""

    def __init__(self, runner: Runner) -> None:
        self.main: list[StepRecord] = []
        self.compared: dict[tuple[int, str], list[StepRecord]] = {}
        self.order: list[tuple[str, int]] = []
        self.notices: list[Event] = []
        self._lock = threading.Lock()
        runner.records.subscribe(self._main)
        runner.compared_records.subscribe(self._compared)
        runner.notices.subscribe(self.notices.append)

    def _main(self, rec: StepRecord) -> None:
        with self._lock:
            self.main.append(rec)
            self.order.append(("main", rec.step))

    def _compared(self, msg: ComparedRecord) -> None:
        with self._lock:
            self.compared.setdefault((msg.generation, msg.controller), []).append(msg.record)
            self.order.append((msg.controller, msg.record.step))


def steps(runner: Runner, n: int) -> None:
    runner.step(n)
    assert runner.wait_applied(30.0)


def plain(params: Params, controller: str, n: int, sim: Simulation | None = None
          ) -> tuple[Simulation, list[StepRecord]]:
    """A plain ``Simulation(compare.variant(params, controller))`` stepped ``n`` times (or
    until it is done: the baseline diverges)."""
    sim = sim or Simulation(compare.variant(params, controller))
    return sim, [sim.step() for _ in range(n) if not sim.done]


# --------------------------------------------------------------------------- the invariant


def test_compared_records_equal_plain_simulations_also_after_a_live_change_and_reset(
        make_runner, noisy) -> None:
    others = ("clmrac", "mrac", "baseline")
    runner = make_runner(noisy, compared=others)
    got = Collector(runner)
    steps(runner, 150)
    # at sample 150 in both: a plant change (every run), a learning rate (not the baseline),
    # an MPC weight (the main run only)
    change = {"plant.W": (0.8, 6.0, 2.0, -0.6, 0.01, 0.02), "adaptive.gamma_w": 2.0,
              "mpc.q_phi": 3.0}
    runner.set_params(change, "test")
    steps(runner, 250)
    assert runner.error is None and runner.snapshot().step == 400
    for ctrl in others:
        sim, want = plain(noisy, ctrl, 150)
        sim.set_params(compare.live_updates(change, ctrl), "test")
        want += plain(noisy, ctrl, 250, sim)[1]
        assert_same_records(got.compared[(0, ctrl)], want, ctrl)
        assert sim.params["mpc.q_phi"] == 1.0     # meant nothing for it: never handed over
    kinds = {c: {e.kind for r in got.compared[(0, c)] for e in r.events} for c in others}
    assert "param_change" in kinds["mrac"] and "plant_change" in kinds["baseline"]
    # the main run is the plain main simulation too
    sim, want = plain(noisy, "clmpc", 150)
    sim.set_params(change, "test")
    assert_same_records(got.main, want + plain(noisy, "clmpc", 250, sim)[1], "clmpc")

    # Reset: every run rebuilt from the accepted values, rebuild-only ones included
    runner.set_params({"sim.x0": (12.0, 0.0)}, "test")
    runner.reset()
    steps(runner, 120)
    accepted = runner.params
    assert accepted["sim.x0"] == (12.0, 0.0) and accepted["adaptive.gamma_w"] == 2.0
    for ctrl in others:
        assert_same_records(got.compared[(1, ctrl)], plain(accepted, ctrl, 120)[1], ctrl)
        assert got.compared[(1, ctrl)][0].phi == pytest.approx(12.0)
    main_after = got.main[400:]
    assert [e.kind for e in main_after[0].events] == ["info"]          # the reset note
    main_after[0].events = ()
    assert_same_records(main_after, plain(accepted, "clmpc", 120)[1], "clmpc after reset")


def test_every_compared_sample_follows_the_main_one_in_the_same_step(make_runner,
                                                                     noisy) -> None:
    runner = make_runner(noisy, compared=("mrac", "clmrac"), playing=True,
                         speed=SPEED_FASTEST)
    got = Collector(runner)
    assert wait_for(lambda: len(got.main) > 300, 30.0)
    runner.pause()
    assert runner.wait_applied()
    order = got.order[:3 * 300]
    assert order == [(c, k) for k in range(300) for c in ("main", "mrac", "clmrac")]
    snap = runner.snapshot()
    assert snap.compared == ("mrac", "clmrac")
    assert [(s.controller, s.state, s.t) for s in snap.compared_runs] == [
        ("mrac", "running", snap.t), ("clmrac", "running", snap.t)]


# --------------------------------------------------------------------------- set_compared


@pytest.mark.parametrize(("value", "why"), [
    (("clmrac", "pid"), "unknown controller 'pid'"),
    (("mrac", "mrac"), "listed twice"),
    (("clmpc",), "preset's own controller"),
    ("mrac,", "comma-separated"),
])
def test_set_compared_refuses_a_bad_list_and_changes_nothing(make_runner, noisy, value,
                                                             why) -> None:
    runner = make_runner(noisy, compared=("baseline",))
    steps(runner, 10)
    with pytest.raises(ParamError, match=why) as err:
        runner.set_compared(value)
    assert str(err.value).startswith("compare: ")
    assert runner.wait_applied()
    snap = runner.snapshot()
    assert runner.compared == snap.compared == ("baseline",)
    assert snap.generation == 0 and snap.step == 10


def test_set_compared_restarts_at_zero_keeping_the_play_state(make_runner, noisy) -> None:
    runner = make_runner(noisy, playing=True, speed=2.0)
    got = Collector(runner)
    assert wait_for(lambda: runner.snapshot().t > 0.2)
    assert runner.set_compared(["clmrac", "mrac"]) == ("clmrac", "mrac")
    assert runner.compared == ("clmrac", "mrac")
    assert runner.wait_applied()
    snap = runner.snapshot()
    assert snap.generation == 1 and snap.playing and snap.compared == ("clmrac", "mrac")
    assert wait_for(lambda: len(got.compared.get((1, "mrac"), [])) > 5)
    first = next(r for r in got.main if r.step == 0 and r.events)
    assert [e.text for e in first.events] == ["compare clmrac, mrac: restarted at t = 0"]
    assert got.compared[(1, "clmrac")][0].step == 0
    # the same list again: nothing happens; an empty one turns the comparison off
    assert runner.set_compared(("clmrac", "mrac")) == ("clmrac", "mrac")
    assert runner.wait_applied() and runner.snapshot().generation == 1
    assert runner.set_compared([]) == ()
    assert runner.wait_applied()
    snap = runner.snapshot()
    assert snap.generation == 2 and snap.compared == () and snap.compared_runs == ()
    n = sum(len(v) for v in got.compared.values())
    assert wait_for(lambda: runner.snapshot().t > 0.3)
    assert sum(len(v) for v in got.compared.values()) == n
    assert any(e.text == "compare off: restarted at t = 0" for r in got.main for e in r.events)


def test_set_compared_validates_against_the_accepted_controller(make_runner, noisy) -> None:
    runner = make_runner(noisy, compared=("mrac",))
    runner.set_param("controller", "clmrac")                     # rebuild-only: on Reset
    with pytest.raises(ParamError, match="own controller"):
        runner.set_compared(("clmrac",))
    assert runner.set_compared(("clmpc", "mrac")) == ("clmpc", "mrac")
    assert runner.wait_applied()
    snap = runner.snapshot()
    assert snap.controller == "clmrac" and snap.compared == ("clmpc", "mrac")


def test_a_loaded_preset_drops_its_own_controller_from_the_comparison(make_runner,
                                                                      noisy) -> None:
    runner = make_runner(noisy, compared=("mrac", "baseline"))
    got = Collector(runner)
    runner.load(noisy.replace({"controller": "mrac"}), reason="preset 'x' loaded")
    steps(runner, 3)
    assert runner.compared == runner.snapshot().compared == ("baseline",)
    assert set(got.compared) == {(1, "baseline")}
    text = got.main[0].events[0].text
    assert text.startswith("preset 'x' loaded: restarted at t = 0")
    assert "mrac is no longer compared" in text


def test_ignored_by_names_the_running_controllers_a_key_means_nothing_for(make_runner,
                                                                          noisy) -> None:
    runner = make_runner(noisy, compared=("clmrac", "mrac", "baseline"))
    assert runner.ignored_by("mpc.q_phi") == ("clmrac", "mrac", "baseline")
    assert runner.ignored_by("switch.eps_tol") == ("clmrac", "mrac", "baseline")
    assert runner.ignored_by("adaptive.gamma_wb") == ("mrac", "baseline")
    assert runner.ignored_by("adaptive.gamma_w") == ("baseline",)
    assert runner.ignored_by("plant.W") == ()
    with pytest.raises(ParamError):
        runner.ignored_by("mpc.nonsense")
    runner.set_compared(())
    assert runner.wait_applied() and runner.ignored_by("mpc.q_phi") == ()


# --------------------------------------------------------------------------- failures


def test_a_diverging_compared_run_stops_alone_and_the_main_run_goes_on(make_runner) -> None:
    # The baseline keeps W(0) = 0 and cannot hold the paper's 30° command: it diverges
    # early, as its own single run does.
    params = presets.load("paper").replace({"sim.duration": 12.0})
    single = run(compare.variant(params, "baseline"))
    assert single.diverged
    t_div = float(single.columns["t"][-1])
    runner = make_runner(params, compared=("baseline", "mrac"), playing=True,
                         speed=SPEED_FASTEST)
    got = Collector(runner)
    assert wait_for(lambda: runner.snapshot().finished, 30.0)
    snap = runner.snapshot()
    assert runner.error is None and not snap.diverged and snap.step == snap.n_samples
    base = got.compared[(0, "baseline")]
    assert len(base) == len(single.columns["t"]) < len(got.main)
    assert any(e.kind == "divergence" for e in base[-1].events)
    assert len(got.compared[(0, "mrac")]) == len(got.main)
    [notice] = [e for e in got.notices if e.kind == "divergence"]
    assert notice.text.startswith(f"compared run baseline diverged at t = {t_div:.2f} s")
    assert notice.level == "WARN"
    states = {s.controller: s for s in snap.compared_runs}
    assert states["baseline"].state == "diverged" and states["mrac"].state == "finished"
    assert states["baseline"].message == notice.text


class FailingMrac(Simulation):
    """mrac's simulation raises at its 30th sample (a fault in the core); others are fine."""

    def step(self) -> StepRecord:
        if self.params["controller"] == "mrac" and self.k == 30:
            raise FloatingPointError("boom")
        return super().step()


@pytest.mark.patches_core  # a Python subclass of the (maybe compiled) Simulation
def test_an_exception_in_a_compared_run_drops_it_and_nothing_else(make_runner, noisy) -> None:
    runner = make_runner(noisy, compared=("mrac", "clmrac"), simulation=FailingMrac)
    got = Collector(runner)
    steps(runner, 60)
    snap = runner.snapshot()
    assert runner.error is None and snap.step == 60 and runner.alive
    assert len(got.compared[(0, "mrac")]) == 30 and len(got.compared[(0, "clmrac")]) == 60
    states = {s.controller: s for s in snap.compared_runs}
    assert states["mrac"].state == "failed" and states["mrac"].t == pytest.approx(0.30)
    assert "compared run mrac failed at t = 0.30 s" in states["mrac"].message
    assert "boom" in states["mrac"].message
    [notice] = [e for e in got.notices if e.level == "ERROR"]
    assert notice.text == states["mrac"].message
    # still compared (the UI keeps its checkbox); a live change skips the dropped run
    runner.set_param("adaptive.gamma_w", 3.0)
    steps(runner, 1)
    assert snap.compared == ("mrac", "clmrac") and runner.error is None
    runner.reset()                        # every compared run is built again
    steps(runner, 10)
    assert len(got.compared[(1, "mrac")]) == 10
    assert {s.state for s in runner.snapshot().compared_runs} == {"running"}


class UnbuildableMrac(Simulation):
    def __init__(self, params: Params) -> None:
        if params["controller"] == "mrac":
            raise RuntimeError("no mrac today")
        super().__init__(params)


@pytest.mark.patches_core
def test_a_compared_run_that_cannot_be_built_is_dropped_with_a_notice(make_runner,
                                                                      noisy) -> None:
    runner = make_runner(noisy, simulation=UnbuildableMrac)
    got = Collector(runner)
    runner.set_compared(("mrac", "baseline"))
    steps(runner, 5)
    assert runner.error is None and runner.snapshot().step == 5
    assert set(got.compared) == {(1, "baseline")}
    assert any("compared run mrac cannot be built" in e.text and "no mrac today" in e.text
               for e in got.notices)
    [mrac] = [s for s in runner.snapshot().compared_runs if s.controller == "mrac"]
    assert mrac.state == "failed"


def test_a_failing_compared_records_subscriber_is_handled_like_any_other(make_runner,
                                                                         noisy) -> None:
    runner = make_runner(noisy, compared=("mrac",))

    def broken(msg: ComparedRecord) -> None:
        raise RuntimeError("plot bug")

    runner.compared_records.subscribe(broken)
    runner.step()
    assert runner.wait_applied()
    assert "compared_records subscriber" in (runner.error or "")
    assert len(runner.compared_records) == 1   # reported, and still subscribed
