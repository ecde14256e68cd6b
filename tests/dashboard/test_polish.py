"""Issue 22 (dashboard polish), the parts that need no browser: the strict number reading,
the time slider's marks, the keyboard commands' documentation."""

from __future__ import annotations

import math

import helpers
import pytest

from clmpc_app.core.params import SPEC_BY_KEY, ParamError
from clmpc_app.dashboard.commands import COMMANDS
from clmpc_app.dashboard.history import Mark
from clmpc_app.dashboard.number_text import format_number, parse_number, parse_pair
from clmpc_app.dashboard.timeline import mark_labels

EPS, N_P, NOISE = SPEC_BY_KEY["mpc.eps"], SPEC_BY_KEY["mpc.horizon"], SPEC_BY_KEY["plant.noise"]


@pytest.mark.parametrize(("typed", "value"), [
    ("1e-5", 1e-5), ("0.2e-1", 0.02), ("  3.5 ", 3.5), ("−2", -2.0), (".5", 0.5),
    ("5.", 5.0), ("+1E+2", 100.0), (0.25, 0.25),
])
def test_a_number_box_reads_decimals_and_scientific_notation(typed: object,
                                                             value: float) -> None:
    assert parse_number(typed, EPS) == value


@pytest.mark.parametrize("typed", ["0.0.1", "1,5", "1e999", "abc", "nan", "inf", "", "   ",
                                   "0.1, 0.2", "1e", "--1", "0x10", "1_000", True])
def test_a_number_box_refuses_anything_else(typed: object) -> None:
    with pytest.raises(ParamError, match=r"mpc\.eps"):
        parse_number(typed, EPS)


def test_an_integer_box_takes_whole_numbers_only() -> None:
    assert parse_number("5e1", N_P) == 50 and isinstance(parse_number("50", N_P), int)
    with pytest.raises(ParamError, match="not a whole number"):
        parse_number("50.5", N_P)


def test_a_pair_box_reads_two_numbers() -> None:
    assert parse_pair("0.1, 0.2", NOISE) == (0.1, 0.2)
    assert parse_pair("[1e-1,2]", NOISE) == (0.1, 2.0)
    assert parse_pair("(0.5, 0.5)", NOISE) == (0.5, 0.5)
    for bad in ("0.1", "0.1, 0.2, 0.3", "0.1; 0.2", "a, b", "1,,2"):
        with pytest.raises(ParamError):
            parse_pair(bad, NOISE)


@pytest.mark.parametrize("value", [1e-5, 0.03, 300.0, 0.1 + 0.2, 1e-10, 123456789.123, -0.8])
def test_a_number_box_shows_a_value_that_reads_back_exactly(value: float) -> None:
    assert parse_number(format_number(value), EPS) == value
    assert format_number(0.03) == "0.03" and format_number(1e-5) == "1e-05"
    assert format_number(30, "int") == "30"


def test_time_slider_marks_have_both_ends_and_no_crowded_labels() -> None:
    marks = (Mark(6.34, "full_rank"), Mark(6.5, "plant_change"), Mark(12.3, "switch_to_mpc"))
    got = mark_labels(marks, 60.0)
    assert got[0] == (0.0, "0") and got[-1] == (60.0, "60")
    assert (6.34, "rank") in got and (6.5, None) in got and (12.3, "MPC") in got
    assert [t for t, _ in got] == sorted(t for t, _ in got)
    assert not math.isnan(got[1][0])


def test_the_readme_lists_every_keyboard_command() -> None:
    readme = (helpers.ROOT / "README.md").read_text()
    for command in COMMANDS:
        assert f"| {command.key_name} |" in readme or f"{command.key_name} /" in readme or \
            f"/ {command.key_name} |" in readme, command
    assert "does not pass key presses" not in readme


def test_the_glossary_page_is_the_table_the_dashboard_shows() -> None:
    from clmpc_app.dashboard.glossary import GLOSSARY, glossary_markdown, glossary_page

    page = (helpers.ROOT / "docs" / "glossary.md").read_text(encoding="utf-8")
    assert page == glossary_page(), "run: python -m clmpc_app.dashboard.glossary > " \
        "docs/glossary.md"
    terms = {t.term for t in GLOSSARY}
    assert terms >= {"rank", "σ_min(Z)", "residual", "ε_tol", "ε_back", "Γλ_min/p"}
    assert all(t.meaning and t.source for t in GLOSSARY)
    assert glossary_markdown() in page


@pytest.mark.parametrize(("text", "pair", "partial"), [
    ("1e", False, True), ("1e-", False, True), ("-", False, True), ("", False, True),
    (".", False, True), ("0.1,", True, True), ("abc", False, False), ("0.0.1", False, False),
    ("1e999", False, False), ("nan", False, False), ("5", False, False), ("0.1,", False, False),
])
def test_a_number_still_being_typed_is_told_from_a_malformed_one(text: str, pair: bool,
                                                                 partial: bool) -> None:
    from clmpc_app.dashboard.number_text import is_partial

    assert is_partial(text, pair) is partial
