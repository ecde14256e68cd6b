"""The dashboard's live comparison (clmpc_app/dashboard/compare_view.py): the online table
equals the headless ``clmpc run --compare`` table, and what a parameter means for which
controller is said from the spec."""

from __future__ import annotations

from typing import Any

import pytest

from clmpc_app.analysis.compare import run_comparison
from clmpc_app.config import presets
from clmpc_app.core.params import SPECS
from clmpc_app.core.records import StepRecord
from clmpc_app.dashboard.compare_view import CompareTable, scope_text, table_limits


def test_the_live_table_equals_the_headless_comparison() -> None:
    params = presets.load("paper").replace({"sim.duration": 30.0})
    fed: list[tuple[str, StepRecord]] = []
    comparison = run_comparison(params, ("clmrac", "mrac"),
                                on_record=lambda c, r: fed.append((c, r)))
    table = CompareTable("clmpc", table_limits(params))
    table.reset("clmpc", ("clmrac", "mrac"), table_limits(params))
    main = [r for c, r in fed if c == "clmpc"]
    others = {c: [r for cc, r in fed if cc == c] for c in ("clmrac", "mrac")}
    for k, rec in enumerate(main):      # lockstep order: main first, then the compared
        table.push("clmpc", rec)
        for ctrl, recs in others.items():
            table.push(ctrl, recs[k])
    assert table.t_split == comparison.t_split is not None
    rows = dict(table.rows())
    for run_ in comparison.runs:
        live: dict[str, Any] = rows[run_.controller]
        want = run_.table
        assert live["rms"] == pytest.approx(want["rms"], rel=1e-9)
        assert live["within"] == pytest.approx(want["within"], rel=1e-9)
        assert live["p_excess"] == pytest.approx(want["p_excess_max_after"], abs=1e-9)
        assert live["d_excess"] == pytest.approx(want["delta_excess_max_after"], abs=1e-9)
        assert live["w_err"] == pytest.approx(want["w_err_final"], rel=1e-9)
    html = table.html()
    assert f"t_split = {comparison.t_split:.2f} s" in html and "clmpc*" in html


def test_before_the_split_the_table_covers_the_whole_run() -> None:
    params = presets.load("paper").replace({"sim.duration": 5.0})
    table = CompareTable("clmpc", table_limits(params))
    result = run_comparison(params, ())
    for rec in _records(params):
        table.push("clmpc", rec)
    assert table.t_split is None
    (ctrl, row), = table.rows()
    assert ctrl == "clmpc" and row["rms"] == pytest.approx(result.runs[0].metrics["rms_cmd"])
    assert "no switch to MPC yet" in table.html()


def _records(params: Any) -> list[StepRecord]:
    from clmpc_app.core.closed_loop import Simulation
    sim = Simulation(params)
    out = []
    while not sim.done:
        out.append(sim.step())
    return out


def test_the_scope_line_comes_from_the_spec() -> None:
    text = scope_text()
    assert "Switch: clmpc only" in text and "MPC: clmpc only" in text
    gamma_wb = next(s for s in SPECS if s.key == "adaptive.gamma_wb")
    assert f"{gamma_wb.symbol}" in text.split("clmpc, clmrac only")[0]
    p_max = next(s for s in SPECS if s.key == "limits.p_max")
    assert f"{p_max.symbol} (" not in text      # applies to every run: not listed
