"""The one value formatter and TOML writer (clmpc_app/core/text.py)."""

import math
import tomllib

import pytest

from clmpc_app.config import presets
from clmpc_app.core.text import ELLIPSIS, MISSING, fixed, percent, shorten, show, toml, with_minus


def test_show_writes_numbers_in_g_form_to_the_digits_asked():
    assert show(0.03) == "0.03" and show(1e-5) == "1e-05" and show(6.2314) == "6.2314"
    assert show(1 / 3) == "0.333333" and show(1 / 3, digits=4) == "0.3333"
    assert show(20.0) == "20" and show(20.0, digits=None) == "20.0"
    assert show(0.1 + 0.2, digits=None) == "0.30000000000000004"
    assert show(7) == "7" and show(math.inf) == "inf"


def test_show_writes_lists_in_brackets_at_any_depth_and_none_as_missing():
    assert show((0.8, (1.0, -2.5))) == "[0.8, [1, -2.5]]"
    assert show([]) == "[]"
    assert show(None) == MISSING == "—"
    assert show(True) == "True"


def test_show_quotes_strings_only_when_asked():
    assert show("clmrac") == "clmrac"
    assert show("a'b\n", quote=True) == repr("a'b\n")
    assert show(("x", 1.5), quote=True) == "['x', 1.5]"


def test_fixed_and_percent_give_table_cells():
    assert fixed(1.23456) == "1.23" and fixed(1.23456, 3, " s") == "1.235 s"
    assert fixed(None) == MISSING and percent(None) == MISSING
    assert percent(0.25) == "25.0 %" and percent(0.256, 0) == "26 %"


def test_with_minus_writes_a_real_minus_sign():
    assert with_minus("-0.8") == "−0.8" and with_minus("0.8") == "0.8"


@pytest.mark.parametrize("n", [5, 10, 11, 50])
def test_shorten_keeps_at_most_limit_characters(n):
    text = "abcdefghijklmnopqrstuvwxyz" * 3
    for middle in (False, True):
        cut = shorten(text, n, middle=middle)
        assert len(cut) == n and cut.count(ELLIPSIS) == 1
        assert cut.startswith(text[:n * 2 // 3 if middle else n - 1])
        if middle:
            assert cut.endswith(text[-(n - n * 2 // 3 - 1):])
    assert shorten(text, len(text)) == text


@pytest.mark.parametrize("value", [0.1 + 0.2, 5.0, 1e-300, -0.0, 3, True, "a \"b\" \\ c\nd",
                                   (5.0, 10.0, 30.0), ((5.0, 10.0, 30.0), (15.0, 20.0, -45.0)),
                                   ((40.0, (0.8, 6.2314, 2.1918, -0.6245, 0.0095, 0.0214)),)])
def test_toml_reads_back_exactly(value):
    def canon(v):
        return tuple(canon(x) for x in v) if isinstance(v, list | tuple) else v

    got = tomllib.loads(f"v = {toml(value)}")["v"]
    if isinstance(got, list) and got and isinstance(got[0], dict):      # plant.changes
        got = [(c["t"], c["W"]) for c in got]
    assert canon(got) == canon(value) and type(canon(got)) is type(canon(value))


def test_toml_refuses_what_a_preset_cannot_hold():
    with pytest.raises(ValueError, match="non-finite"):
        toml(math.nan)
    with pytest.raises(TypeError):
        toml({"a": 1})
    with pytest.raises(presets.ParamError, match="non-finite"):
        presets.toml_value(math.inf)
