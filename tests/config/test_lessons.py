"""Lessons: every built-in lesson loads, its checkpoints are reached in order in a headless
run, and every number its text quotes is checked against that run.

A number in a lesson's markdown must be one of: a quote listed in :data:`QUOTES` (checked
against the headless run, with the range the wording allows), a reference to the paper
(eq. 10, Fig. 3, sec. 5, Theorem 1, [10], (17)), or a parameter value of the lesson (ε_tol =
0.03, p_max = 80, the 30° steps). :func:`test_every_number_in_a_lesson_is_accounted_for`
fails on any other number, so a number cannot be added to a lesson without a check.

When a change in the core shifts a number (say the derivative estimator moves the switch),
the failing test's id names the lesson, the step and the quoted words, and its message gives
the value the run now produces.
"""

from __future__ import annotations

import math
import re
import subprocess
import sys
from collections.abc import Callable
from dataclasses import dataclass
from functools import cache

import numpy as np
import pytest

from clmpc_app.config import lessons, presets
from clmpc_app.config.lessons import LessonRun
from clmpc_app.config.locate import builtin_root
from clmpc_app.core.params import ParamError, Params

N_BASIS = 6   # the paper basis of the lesson presets

LESSONS = lessons.builtin_lessons()


@cache
def played(name: str) -> LessonRun:
    lesson = lessons.load(name)
    assert lesson is not None
    return lessons.run(lesson)


# ---------------------------------------------------------------------- measurements
def cols(run: LessonRun, step: int) -> dict[str, np.ndarray]:
    """Columns of the run (segment) that ``step`` played in."""
    return run.segments[run.checkpoints[step - 1].segment].columns


def t_at(run: LessonRun, step: int) -> float:
    t = run.checkpoints[step - 1].t
    assert t is not None
    return t


def w_err(run: LessonRun, step: int) -> float:
    """‖W − W*‖ at the checkpoint of ``step``."""
    c = run.columns_at(step)
    return math.sqrt(sum((c[f"W{i}"] - c[f"Wtrue{i}"]) ** 2 for i in range(6)))


def at(run: LessonRun, step: int, column: str) -> float:
    return run.columns_at(step)[column]


def span(run: LessonRun, step: int, a: float, b: float) -> dict[str, np.ndarray]:
    """Columns of ``step``'s run for a ≤ t < b, cut at the step's checkpoint."""
    c = cols(run, step)
    t = c["t"]
    end = run.checkpoints[step - 1].index
    mask = (t >= a - 1e-9) & (t < b - 1e-9) & (np.arange(len(t)) <= end)
    return {k: v[mask] for k, v in c.items()}


def rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x * x)))


def rms_rm(run: LessonRun, step: int, a: float, b: float) -> float:
    """RMS(φ − φ_rm) on [a, b), deg."""
    c = span(run, step, a, b)
    return rms(c["phi"] - c["phi_rm"])


def within_2deg(run: LessonRun, step: int, a: float, b: float) -> float:
    c = span(run, step, a, b)
    return float(np.mean(np.abs(c["phi"] - c["r"]) <= 2.0))


def max_abs(run: LessonRun, step: int, column: str, a: float, b: float) -> float:
    return float(np.abs(span(run, step, a, b)[column]).max())


def switches(run: LessonRun, step: int) -> int:
    """Switches to MPC in ``step``'s run up to its checkpoint."""
    c = cols(run, step)[("mode")][: run.checkpoints[step - 1].index + 1]
    return int(np.count_nonzero(np.diff(c) > 0.5) + (c[0] > 0.5))


# ---------------------------------------------------------------------- the quotes
def _norm(text: str) -> str:
    """Whitespace collapsed: a quote may wrap across lines in the TOML."""
    return " ".join(text.split())


@dataclass(frozen=True)
class Quote:
    """A number (or claim) a lesson's text makes, and the run's value it stands for.

    ``text`` must occur verbatim in the step's markdown; the run's value must lie in
    [lo, hi] (the range the wording allows: "about 27 s" is 25.5 … 29).
    """

    lesson: str
    step: int
    text: str
    what: str
    value: Callable[[LessonRun], float]
    lo: float
    hi: float

    @property
    def id(self) -> str:
        return f"{self.lesson}:step{self.step}:{self.text}"


L1, L2, L3 = "lesson_1_excitation", "lesson_2_history_stack", "lesson_3_switch"
L4, L5, L6 = "lesson_4_constraints", "lesson_5_plant_change", "lesson_6_noise"

QUOTES: tuple[Quote, ...] = (
    # 1: MRAC against CL-MRAC
    Quote(L1, 1, "‖W − W*‖ ≈ **5.0**", "MRAC weight error at 10 s", lambda r: w_err(r, 1),
          4.5, 5.5),
    Quote(L1, 2, "‖W − W*‖ ≈ **3.6**", "MRAC weight error at 40 s", lambda r: w_err(r, 2),
          3.2, 4.0),
    Quote(L1, 2, "about **5.5°**", "MRAC RMS(φ − φ_rm) on the 35–40 s step",
          lambda r: rms_rm(r, 2, 35, 40), 4.5, 6.5),
    Quote(L1, 3, "after about **6 s**", "CL-MRAC full rank", lambda r: t_at(r, 3), 5.0, 7.0),
    Quote(L1, 4, "‖W − W*‖ ≈ **3.9**", "CL-MRAC weight error at 10 s", lambda r: w_err(r, 4),
          3.4, 4.4),
    Quote(L1, 4, "already below the **5.0**", "CL-MRAC minus MRAC weight error at 10 s",
          lambda r: w_err(r, 4) - w_err(r, 1), -5.0, -0.5),
    Quote(L1, 5, "‖W − W*‖ ≈ **0.5**", "CL-MRAC weight error at 40 s", lambda r: w_err(r, 5),
          0.35, 0.65),
    Quote(L1, 5, "about a seventh of MRAC's", "CL-MRAC / MRAC weight error at 40 s",
          lambda r: w_err(r, 5) / w_err(r, 2), 0.1, 0.18),
    Quote(L1, 5, "about **0.3°**", "CL-MRAC RMS(φ − φ_rm) on the 35–40 s step",
          lambda r: rms_rm(r, 5, 35, 40), 0.2, 0.45),
    Quote(L1, 5, "(MRAC: about **5.5°**)", "MRAC RMS(φ − φ_rm) on the 35–40 s step",
          lambda r: rms_rm(r, 2, 35, 40), 4.5, 6.5),
    # 2: the history stack
    Quote(L2, 1, "after about **7 s**", "full rank", lambda r: t_at(r, 1), 6.0, 8.0),
    Quote(L2, 1, "below **0.02**", "σ_min at full rank", lambda r: at(r, 1, "sigma_min"),
          0.0, 0.02),
    Quote(L2, 2, "σ_min(Z) ≈ **0.18**", "σ_min at 20 s", lambda r: at(r, 2, "sigma_min"),
          0.15, 0.21),
    Quote(L2, 2, "‖W − W*‖ ≈ **1.3**", "weight error at 20 s", lambda r: w_err(r, 2), 1.1, 1.5),
    Quote(L2, 3, "σ_min(Z) ≈ **0.22**", "σ_min at 40 s", lambda r: at(r, 3, "sigma_min"),
          0.18, 0.26),
    Quote(L2, 3, "‖W − W*‖ ≈ **0.5**", "weight error at 40 s", lambda r: w_err(r, 3),
          0.35, 0.65),
    Quote(L2, 4, "only about **0.08**", "σ_min at 20 s with 6 points",
          lambda r: at(r, 4, "sigma_min"), 0.06, 0.1),
    Quote(L2, 4, "less than half of the 10-point stack's", "σ_min at 20 s, 6 / 10 points",
          lambda r: at(r, 4, "sigma_min") / at(r, 2, "sigma_min"), 0.0, 0.5),
    Quote(L2, 4, "‖W − W*‖ ≈ **1.6**", "weight error at 20 s with 6 points",
          lambda r: w_err(r, 4), 1.4, 1.8),
    Quote(L2, 4, "instead of **1.3**", "weight error at 20 s with 10 points",
          lambda r: w_err(r, 2), 1.1, 1.5),
    Quote(L2, 4, "at the same moment", "full rank with 6 points minus with 10 points",
          lambda r: float(cols(r, 4)["t"][np.argmax(cols(r, 4)["rank"] >= N_BASIS)])
          - t_at(r, 1), 0.0, 0.0),
    Quote(L2, 5, "‖W − W*‖ ≈ **0.09**", "weight error at 20 s, stored term summed",
          lambda r: w_err(r, 5), 0.05, 0.13),
    Quote(L2, 5, "more than ten times smaller", "weight error at 20 s, averaged / summed",
          lambda r: w_err(r, 2) / w_err(r, 5), 10.0, 1000.0),
    # 3: the switch
    Quote(L3, 1, "**no switch** in the first 40 s", "switches with ε_tol = 0.001",
          lambda r: switches(r, 1), 0, 0),
    Quote(L3, 2, "about **23 s**", "switch with ε_tol = 0.03", lambda r: t_at(r, 2), 21.0, 25.0),
    Quote(L3, 2, "‖W − W*‖ ≈ **1.1**", "weight error at the switch", lambda r: w_err(r, 2),
          0.9, 1.3),
    Quote(L3, 3, "about **11 s**", "switch with ε_tol = 0.4", lambda r: t_at(r, 3), 10.0, 12.0),
    Quote(L3, 3, "‖W − W*‖ ≈ **3.5**", "weight error at the early switch",
          lambda r: w_err(r, 3), 3.2, 3.8),
    Quote(L3, 3, "about three times the error at the paper's switch",
          "weight error at the early / the paper's switch",
          lambda r: w_err(r, 3) / w_err(r, 2), 2.5, 3.7),
    Quote(L3, 4, "‖W − W*‖ ≈ **0.4**", "weight error at 30 s, learning in MPC",
          lambda r: w_err(r, 4), 0.25, 0.55),
    Quote(L3, 4, "(**no switch back**)", "switches back by 30 s, learning in MPC",
          lambda r: float(np.count_nonzero(np.diff(cols(r, 4)["mode"][
              : r.checkpoints[3].index + 1]) < -0.5)), 0, 0),
    Quote(L3, 5, "about **13 s**", "switch back without learning in MPC",
          lambda r: t_at(r, 5), 12.0, 14.0),
    Quote(L3, 5, "climbs past ε_back = 0.5 rad/s²", "residual at the switch back",
          lambda r: at(r, 5, "residual"), 0.5, 100.0),
    Quote(L3, 5, "as soon as the dwell time allows", "switch back minus the switch, s",
          lambda r: t_at(r, 5) - float(cols(r, 5)["t"][np.argmax(cols(r, 5)["mode"] > 0.5)]),
          2.0, 2.05),
    Quote(L3, 6, "switched to MPC **three times**", "switches to MPC by 30 s, no learning",
          lambda r: switches(r, 6), 3, 3),
    Quote(L3, 6, "back **twice**", "switches back by 30 s, no learning",
          lambda r: float(np.count_nonzero(np.diff(cols(r, 6)["mode"][
              : r.checkpoints[5].index + 1]) < -0.5)), 2, 2),
    Quote(L3, 6, "‖W − W*‖ ≈ **2.5**", "weight error at 30 s, no learning in MPC",
          lambda r: w_err(r, 6), 2.2, 2.8),
    # 4: constraints
    Quote(L4, 1, "below about **50 deg/s**", "max |p| before the switch",
          lambda r: max_abs(r, 1, "p", 0, 60), 45.0, 52.0),
    Quote(L4, 2, "over 1.5 s", "MPC horizon N_p·Δt_MPC, s",
          lambda r: r.lesson.params["mpc.horizon"] * r.lesson.params["mpc.dt"], 1.5, 1.5),
    Quote(L4, 2, "about **79 deg/s**", "max |p| on the 35–40 s step in MPC",
          lambda r: max_abs(r, 2, "p", 35, 40), 77.0, 80.0),
    Quote(L4, 2, "the δ limit of 600 deg/s²", "max |δ| on the 35–40 s step",
          lambda r: max_abs(r, 2, "delta", 35, 40), 599.0, 600.0 + 1e-9),
    Quote(L4, 2, "about **85 %**", "time within 2° of r on the 35–40 s step",
          lambda r: 100 * within_2deg(r, 2, 35, 40), 78.0, 92.0),
    Quote(L4, 3, "at most about **50 deg/s**", "max |p| after 50 s with p_max = 50",
          lambda r: max_abs(r, 3, "p", 50, 61), 45.0, 51.0),
    Quote(L4, 4, "only about **51 deg/s**", "CL-MRAC max |p| on the 35–40 s step",
          lambda r: max_abs(r, 4, "p", 35, 40), 46.0, 56.0),
    Quote(L4, 4, "about **50 %**", "CL-MRAC time within 2° of r on the 35–40 s step",
          lambda r: 100 * within_2deg(r, 4, 35, 40), 42.0, 58.0),
    Quote(L4, 4, "about **100 deg/s**", "CL-MRAC max |p| after 50 s",
          lambda r: max_abs(r, 4, "p", 50, 61), 90.0, 110.0),
    # 5: plant change
    Quote(L5, 1, "about **23 s**", "first switch", lambda r: t_at(r, 1), 21.0, 25.0),
    Quote(L5, 1, "‖W − W*‖ ≈ **1.1**", "weight error at the first switch",
          lambda r: w_err(r, 1), 0.95, 1.25),
    Quote(L5, 3, "within about **0.3 s**", "switch back after the change",
          lambda r: t_at(r, 3) - t_at(r, 2), 0.0, 0.6),
    Quote(L5, 3, "at most **1**", "rank after the purge", lambda r: at(r, 3, "rank"), 0, 1),
    Quote(L5, 4, "about **47 s**", "full rank again", lambda r: t_at(r, 4), 45.5, 50.0),
    Quote(L5, 5, "about **68 s**", "second switch", lambda r: t_at(r, 5), 64.0, 72.0),
    Quote(L5, 5, "long before the switch", "second switch minus full rank again, s",
          lambda r: t_at(r, 5) - t_at(r, 4), 10.0, 40.0),
    Quote(L5, 6, "‖W − W*‖ ≈ **0.2**", "final weight error (new W*)", lambda r: w_err(r, 6),
          0.1, 0.3),
    # 6: noise
    Quote(L6, 1, "about **23 s**", "switch without noise", lambda r: t_at(r, 1), 21.0, 25.0),
    Quote(L6, 2, "about **27 s**", "switch with noise, Kalman", lambda r: t_at(r, 2),
          25.0, 29.5),
    Quote(L6, 2, "only a few seconds later", "switch with noise minus without, s",
          lambda r: t_at(r, 2) - t_at(r, 1), 0.0, 8.0),
    Quote(L6, 3, "about **38 s**", "switch with noise, Savitzky–Golay h = 10",
          lambda r: t_at(r, 3), 35.0, 41.0),
    Quote(L6, 4, "**no switch at all**", "switches with h = 3", lambda r: switches(r, 4), 0, 0),
    Quote(L6, 4, "ends near **0.4**", "final weight error with h = 3", lambda r: w_err(r, 4),
          0.3, 0.55),
    Quote(L6, 5, "about **36 s**", "switch with 0.1°, 0.5 deg/s noise, Kalman",
          lambda r: t_at(r, 5), 33.0, 39.0),
    Quote(L6, 6, "‖W − W*‖ ≈ **0.3**", "final weight error, 0.1°, 0.5 deg/s noise",
          lambda r: w_err(r, 6), 0.2, 0.42),
    Quote(L6, 6, "about **80 deg/s**, just inside the bound", "max |p| of the noisy flight",
          lambda r: max_abs(r, 6, "p", 0, 61), 77.0, 80.0),
)


@pytest.mark.slow
@pytest.mark.parametrize("quote", QUOTES, ids=[q.id for q in QUOTES])
def test_quoted_number_matches_the_headless_run(quote: Quote):
    lesson = played(quote.lesson).lesson
    text = _norm(lesson.steps[quote.step - 1].text)
    assert _norm(quote.text) in text, (
        f"{quote.lesson} step {quote.step}: the text no longer contains {quote.text!r}; "
        "update QUOTES with the new wording")
    value = quote.value(played(quote.lesson))
    assert quote.lo <= value <= quote.hi, (
        f"{quote.lesson} step {quote.step} says {quote.text!r} ({quote.what}), but the "
        f"headless run gives {value:.4g} (the wording allows {quote.lo:g} … {quote.hi:g})")


# ---------------------------------------------------------------------- every number counted
_REF = re.compile(
    r"(?:eqs?\.|Figs?\.|sec\.|Theorem|Lemma|Remark|Corollary|ref\.)\s*\[?\d+(?:\.\d+)?"
    r"(?:\s*(?:[–,-]|and)\s*\d+)*\]?|\(\d+\)|\[\d+\]", re.IGNORECASE)
_NUM = re.compile(r"(?<![\w.])\d+(?:\.\d+)?")


def _param_numbers(params: Params) -> set[float]:
    out: set[float] = set()

    def walk(v: object) -> None:
        if isinstance(v, bool):
            return
        if isinstance(v, int | float):
            out.add(float(v))
            out.add(abs(float(v)))
        elif isinstance(v, tuple | list):
            for x in v:
                walk(x)

    for value in params.values():
        walk(value)
    return out


def unexplained_numbers(name: str) -> list[tuple[int, str]]:
    lesson = lessons.load(name)
    assert lesson is not None
    allowed = {float(N_BASIS)}
    for step in lesson.steps:
        allowed |= _param_numbers(step.params)
        if step.until is not None and step.until.t is not None:
            allowed.add(step.until.t)
    quoted = {(q.step, q.text) for q in QUOTES if q.lesson == name}
    bad = []
    for step in lesson.steps:
        text = _norm(step.text)
        for s, q in quoted:
            if s == step.number:
                text = text.replace(_norm(q), " ")
        text = _REF.sub(" ", text)
        for m in _NUM.finditer(text):
            if not any(math.isclose(float(m.group()), a, abs_tol=1e-12) for a in allowed):
                bad.append((step.number, m.group()))
    return bad


@pytest.mark.parametrize("name", LESSONS)
def test_every_number_in_a_lesson_is_accounted_for(name):
    assert unexplained_numbers(name) == [], (
        f"{name}: numbers in the text that are no parameter value, no paper reference and "
        "no quote in QUOTES (add a Quote that checks each against the run)")


def test_the_number_check_catches_an_unchecked_number(monkeypatch):
    lesson = lessons.load(L3)
    step = lesson.steps[1]
    changed = type(step)(step.number, step.text + "\nThe switch takes 4.37 s.", step.set,
                         step.reset, step.until, step.params, step.rebuild)
    steps = (lesson.steps[0], changed, *lesson.steps[2:])
    fake = type(lesson)(lesson.name, lesson.title, lesson.summary, lesson.params, steps)
    monkeypatch.setattr(lessons, "load", lambda _name: fake)
    assert unexplained_numbers(L3) == [(2, "4.37")]


# ---------------------------------------------------------------------- structure and order
def test_there_are_six_lessons_in_the_paper_order():
    assert LESSONS == [L1, L2, L3, L4, L5, L6]
    for name in presets.builtin_names():
        text = (builtin_root() / f"{name}.toml").read_text()
        assert ("[lesson]" in text) == name.startswith("lesson_"), name


@pytest.mark.parametrize("name", LESSONS)
def test_lesson_loads_and_its_set_values_are_valid(name):
    lesson = lessons.load(name)
    assert lesson is not None and lesson.name == name
    assert presets.load(name)["name"] == name
    assert lesson.title and len(lesson.summary) > 40 and len(lesson.steps) >= 4
    for step in lesson.steps:
        for key, value in step.set.items():
            assert step.params[key] == value
        assert "**Question:**" in step.text, f"{name} step {step.number} asks no question"


@pytest.mark.parametrize("name", LESSONS)
def test_checkpoints_are_reached_in_the_order_given(name):
    run = played(name)
    assert not run.interrupted and not any(s.diverged for s in run.segments)
    assert [c.step for c in run.checkpoints] == list(range(1, len(run.lesson.steps) + 1))
    missed = [f"step {c.step} ({c.until})" for c in run.checkpoints if not c.reached]
    assert not missed, f"{name}: checkpoints not reached before the run ended: {missed}"
    order = [(c.segment, c.index) for c in run.checkpoints]
    assert order == sorted(order) and len(set(order)) == len(order), order
    for c, step in zip(run.checkpoints, run.lesson.steps, strict=True):
        if step.until is not None and step.until.kind in lessons.UNTIL_EVENTS[1:]:
            assert any(e.kind == step.until.kind for e in c.record.events)
        if step.until is not None and step.until.kind == "full_rank":
            assert c.record.rank == N_BASIS
        if step.until is None:
            assert c.index == len(run.segments[c.segment].columns["t"]) - 1
    assert run.complete


def test_live_set_applies_at_the_checkpoint_and_is_recorded():
    run = played(L4)
    cp2, cp3 = run.checkpoints[1], run.checkpoints[2]
    events = [e for e in run.segments[0].trace.events if e.kind == "param_change"]
    assert [e.text for e in events] == ["limits.p_max: 80 -> 50 (lesson step 3)"]
    assert events[0].step == cp2.record.step + 1
    assert cp3.record.p_max == 50.0 and cp2.record.p_max == 80.0


def test_reset_starts_a_new_run_at_t0_with_the_values_so_far():
    run = played(L6)
    assert len(run.segments) == 5
    assert [s.params["adaptive.derivative"] for s in run.segments] == [
        "kalman", "kalman", "smoother", "smoother", "kalman"]
    assert [s.params["plant.noise"] for s in run.segments] == [
        (0.0, 0.0), (0.05, 0.2), (0.05, 0.2), (0.05, 0.2), (0.1, 0.5)]
    assert [s.params["adaptive.smoother_half_width"] for s in run.segments] == [10, 10, 10, 3, 10]
    assert all(s.columns["t"][0] == 0.0 for s in run.segments)


def test_steps_start_with_a_note_on_the_timeline():
    run = played(L5)
    notes = [e.text for e in run.segments[0].trace.events if e.text.startswith("lesson step")]
    assert len(notes) == 6 and notes[2].startswith("lesson step 3 of 6: The switch back")


# ---------------------------------------------------------------------- bad lesson files
GOOD_STEP = '[[lesson.steps]]\ntext = "look"\nuntil = "t >= 5"\n'
HEAD = 'name = "lesson_x"\n[lesson]\ntitle = "T"\nsummary = "S"\n'


@pytest.mark.parametrize("body, match", [
    ("[lesson]\ntitle = 'T'\nsummary = 'S'\n", "at least one"),
    ("[lesson]\nsummary = 'S'\n" + GOOD_STEP, "lesson.title"),
    ("[lesson]\ntitle = 'T'\nsummary = 'S'\ncolour = 1\n" + GOOD_STEP,
     "unknown key 'lesson.colour'"),
    (HEAD + '[[lesson.steps]]\ntext = "x"\nuntil = "full_rnak"\n', "did you mean 'full_rank'"),
    (HEAD + '[[lesson.steps]]\ntext = "x"\nuntil = "t > 5"\n', "not allowed"),
    (HEAD + '[[lesson.steps]]\ntext = "x"\nuntil = "t >= 500"\n', "after the end of the run"),
    (HEAD + '[[lesson.steps]]\ntext = "x"\nset = { "switch.eps_tl" = 0.1 }\n',
     "did you mean 'switch.eps_tol'"),
    (HEAD + '[[lesson.steps]]\ntext = "x"\nset = { "switch.eps_tol" = -1.0 }\n',
     "out of range"),
    (HEAD + '[[lesson.steps]]\ntext = "x"\nset = { "switch.eps_tol" = 0.9 }\n', "eps_back"),
    (HEAD + '[[lesson.steps]]\ntext = "x"\nreset = "yes"\n', "reset: expected true or false"),
    (HEAD + '[[lesson.steps]]\ntext = ""\n', "non-empty string"),
    (HEAD + '[[lesson.steps]]\ntext = "x"\nwait = 3\n', "unknown key 'wait'"),
    (HEAD + GOOD_STEP + '[[lesson.steps]]\ntext = "y"\nuntil = "t >= 4"\n',
     "not after the previous checkpoint"),
    (HEAD + '[[lesson.steps]]\ntext = "x"\n[[lesson.steps]]\ntext = "y"\n', "reset = true"),
    ('lesson = 3\n', "must be a table"),
])
def test_bad_lesson_files_name_the_problem(body, match):
    with pytest.raises(ParamError, match=match):
        presets.from_toml(body, "bad.toml")


@pytest.mark.slow
def test_a_bad_lesson_file_is_an_error_line_with_status_2(tmp_path):
    bad = tmp_path / "lesson_bad.toml"
    bad.write_text(HEAD + '[[lesson.steps]]\ntext = "x"\nuntil = "switch_to_mcp"\n')
    for command in (["run", str(bad)], ["serve", str(bad)]):
        out = subprocess.run([sys.executable, "-m", "clmpc_app", *command],
                             capture_output=True, text=True, timeout=60)
        assert out.returncode == 2, out.stderr
        lines = out.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: ")
        assert "lesson step 1 of 1.until" in lines[0] and "switch_to_mpc" in lines[0]


def test_set_accepts_nested_tables_and_resets_rebuild():
    lesson = lessons.from_toml(HEAD + '[[lesson.steps]]\ntext = "a"\nuntil = "t >= 2"\n'
                               '[[lesson.steps]]\ntext = "b"\nset = { switch = { eps_tol = '
                               '0.05 } }\nuntil = "t >= 3"\n[[lesson.steps]]\ntext = "c"\n'
                               'set = { "adaptive.stack_size" = 8 }\n', "x.toml")
    a, b, c = lesson.steps
    assert (a.rebuild, b.rebuild, c.rebuild) == (True, False, True)   # stack_size: on Reset
    assert b.params["switch.eps_tol"] == 0.05 and c.params["switch.eps_tol"] == 0.05
    assert c.params["adaptive.stack_size"] == 8 and b.params["adaptive.stack_size"] == 10


# ---------------------------------------------------------------------- the command line
def clmpc(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "clmpc_app", *args], capture_output=True,
                          text=True, timeout=180)


@pytest.mark.slow
def test_presets_lists_lessons_with_their_titles():
    out = clmpc("presets")
    assert out.returncode == 0, out.stderr
    for name in LESSONS:
        line = next(x for x in out.stdout.splitlines() if x.startswith(name))
        assert lessons.load(name).title in line


# ---------------------------------------------------------------------- generated docs
def _gen_lessons():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "tools" / "gen_lessons.py"
    spec = importlib.util.spec_from_file_location("gen_lessons", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_lesson_pages_are_the_generated_text():
    gen = _gen_lessons()
    files = gen.render()
    assert sorted(files) == sorted([f"{n}.md" for n in LESSONS] + ["index.md"])
    committed = {p.name: p.read_text(encoding="utf-8") for p in gen.TARGET.glob("*.md")}
    stale = [n for n in files if committed.get(n) != files[n]]
    assert not stale and set(committed) == set(files), (
        f"docs/lessons/ is out of date ({stale or sorted(set(committed) - set(files))}); run "
        "python tools/gen_lessons.py")
    for name in LESSONS:
        lesson = lessons.load(name)
        page = files[f"{name}.md"]
        assert page.startswith(f"# {lesson.title}\n")
        assert all(_norm(s.text.splitlines()[-2]) in _norm(page) for s in lesson.steps)
        assert f"({name}.md)" in files["index.md"]
