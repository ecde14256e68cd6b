"""A recording in its plant's words (issue 25): the rerun viewer shows the plant's symbols,
units and terms, while the stored entities and series keep the contract's names.

Real recordings of real runs (``clmpc run --record``), read back with rerun's reader.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from helpers import clmpc_run_to

from clmpc_app.core.plant_loader import resolve
from clmpc_app.outputs.recording import load_blueprint_views, load_recording
from clmpc_app.outputs.recording.layout import series_for

ROOT = Path(__file__).resolve().parents[2]
PENDULUM = f"{ROOT / 'examples' / 'custom_plant.py'}:DampedPendulum"


def record(tmp: Path, name: str, preset: str, *sets: str) -> Path:
    return clmpc_run_to(tmp / f"{name}.rrd", "--record", preset, 3.0, *sets)


@pytest.fixture(scope="module")
def recordings(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    tmp = tmp_path_factory.mktemp("plants")
    return {"paper": record(tmp, "paper", "paper"),
            "wing_rock_elzebda": record(tmp, "elzebda", "wing_rock_elzebda"),
            "pendulum": record(tmp, "pendulum", "paper", f'plant.model="{PENDULUM}"')}


def views_by_contents(path: Path) -> dict[tuple[str, ...], object]:
    return {v.contents: v for v in load_blueprint_views(path) if v.kind == "TimeSeries"}


@pytest.mark.parametrize(("run", "model"), [("paper", "wing_rock_chowdhary"),
                                            ("wing_rock_elzebda", "wing_rock_elzebda"),
                                            ("pendulum", PENDULUM)])
def test_the_views_show_the_plants_names_and_the_data_keep_the_contracts(
        recordings: dict[str, Path], run: str, model: str) -> None:
    plant = resolve(model)
    s1, s2 = plant.states
    views = views_by_contents(recordings[run])
    weights = views[("/weights/W", "/weights/W_true")]
    assert weights.series_names["/weights/W"] == plant.w_names()
    assert weights.series_names["/weights/W_true"] == plant.w_true_names()
    assert f"[{', '.join(plant.terms)}]" in weights.name
    angle = views[("/roll/angle",)]
    assert angle.series_names["/roll/angle"] == (s1.symbol, f"{s1.symbol}_rm", "r")
    assert f"({s1.unit})" in angle.name and s1.symbol in angle.name
    rates = [v for v in load_blueprint_views(recordings[run])
             if v.contents == ("/roll/rate", "/roll/rate_limits")]
    assert len(rates) == 2                       # Tracking, and MPC and switch
    for rate in rates:
        assert rate.series_names["/roll/rate"] == (s2.symbol, f"{s2.symbol}_rm")
        assert s2.unit in rate.name and f"±{s2.symbol}_max" in rate.name
    assert f"({plant.input_unit})" in views[("/control/delta", "/control/delta_cmd",
                                             "/control/nu_ad", "/control/delta_limits")].name
    rec = load_recording(recordings[run])
    for s in series_for(plant.m):             # stored: the export columns, as contracted
        assert rec.scalars(s.path).names == s.names, s.path
    assert rec.scalars("/weights/W").names == tuple(f"W{i}" for i in range(plant.m))


@pytest.mark.parametrize("run", ["wing_rock_elzebda", "pendulum"])
def test_the_plant_document_maps_each_weight_to_its_term_and_series(
        recordings: dict[str, Path], run: str) -> None:
    rec = load_recording(recordings[run])
    text = rec.static["/plant"]["TextDocument:text"][0]
    plant = resolve(rec.static["/params"]["TextDocument:text"][0].split('model = "')[1]
                    .split('"')[0])
    assert plant.source and plant.source in text
    for i, term in enumerate(plant.terms):
        assert f"| W{i} | {term.replace('|', chr(92) + '|')} |" in text, (i, term)
        assert f"W{i}, Wtrue{i}" in text
    assert f"time in {plant.time_unit}" in text
    views = load_blueprint_views(recordings[run])
    assert any(v.kind == "TextDocument" and v.origin == "/plant" and plant.name in v.name
               for v in views)


def test_the_summary_speaks_the_plants_symbols_and_time_unit(
        recordings: dict[str, Path]) -> None:
    elz = load_recording(recordings["wing_rock_elzebda"]).static["/summary"][
        "TextDocument:text"][0]
    assert "3.00 τ simulated" in elz and "max \\|φ′\\| |" in elz and " deg/τ |" in elz
    assert "δ excess in MPC | 0.00 deg/τ² |" in elz or "δ excess in MPC | — |" in elz
    pend = load_recording(recordings["pendulum"]).static["/summary"]["TextDocument:text"][0]
    assert "RMS(θ − r)" in pend and "ω excess in MPC" in pend and "ω_max (deg/s)" in pend
    paper = load_recording(recordings["paper"]).static["/summary"]["TextDocument:text"][0]
    assert "3.00 s simulated" in paper and "RMS(φ − r)" in paper and "p_max (deg/s)" in paper


def test_the_plan_and_stack_legends_name_the_plants_states(recordings: dict[str, Path]) -> None:
    rec = load_recording(recordings["pendulum"])
    labels = rec.static["/mpc/prediction/legend"]["LineStrips2D:labels"]
    assert "θ plan (deg)" in labels and "ω plan (deg/s)" in labels
    assert "±ω_max (deg/s)" in labels
    paper = load_recording(recordings["paper"]).static["/mpc/prediction/legend"][
        "LineStrips2D:labels"]
    assert "φ plan (deg)" in paper and "±p_max (deg/s)" in paper
