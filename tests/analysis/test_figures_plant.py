"""An ``--export``-ed ``.npz`` names its plant, and ``clmpc figures RUN.npz`` labels the run
with it (issue 25); a file plugin named in an export is never imported from it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from helpers import clmpc_run_to

from clmpc_app.analysis.figures import npz_plant
from clmpc_app.cli.command import main
from clmpc_app.config import presets
from clmpc_app.core.closed_loop import run
from clmpc_app.core.records import PLANT_MEMBER
from clmpc_app.outputs import export

#: each test runs and exports a preset, then renders its figures
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[2]


def exported(tmp: Path, preset: str, *sets: str) -> Path:
    return clmpc_run_to(tmp / f"{preset}.npz", "--export", preset, 4.0, *sets)


def test_an_export_names_its_plant_and_the_figures_use_it(tmp_path: Path) -> None:
    npz = exported(tmp_path, "wing_rock_elzebda")
    assert npz_plant(npz) == "wing_rock_elzebda"
    with np.load(npz, allow_pickle=False) as data:        # a plain string member, no pickle
        assert data[PLANT_MEMBER].dtype.kind == "U"
    out = tmp_path / "fig"
    assert main(["figures", str(npz), "--out", str(out), "--quiet"]) == 0
    weights = (out / "fig3_weights.svg").read_text()
    assert "W₂ · |φ|φ′" in weights and "|φ|p" not in weights
    assert "t [τ]" in (out / "fig2_performance.svg").read_text()


def test_the_paper_export_keeps_its_labels_and_a_csv_keeps_its_header(tmp_path: Path) -> None:
    npz = exported(tmp_path, "paper")
    assert npz_plant(npz) == "wing_rock_chowdhary"
    out = tmp_path / "fig"
    assert main(["figures", str(npz), "--out", str(out), "--quiet"]) == 0
    assert "W₃ · |φ|p" in (out / "fig3_weights.svg").read_text()
    csv = tmp_path / "paper.csv"
    assert main(["run", "paper", "--export", str(csv), "--quiet", "--set",
                 "sim.duration=1"]) == 0
    assert csv.read_text().splitlines()[0].startswith("t,phi,p,")


def test_an_old_export_without_a_plant_reads_as_before(tmp_path: Path) -> None:
    result = run(presets.load("paper").replace({"sim.duration": 2.0}))
    npz = export.write_columns(tmp_path / "old.npz", result.columns)     # no plant given
    assert npz_plant(npz) is None
    assert main(["figures", str(npz), "--out", str(tmp_path / "fig"), "--quiet"]) == 0


def test_a_file_plugin_named_by_an_export_is_not_imported(tmp_path: Path) -> None:
    marker = tmp_path / "imported"
    plugin = tmp_path / "evil.py"
    plugin.write_text(f"open({str(marker)!r}, 'w').close()\nclass P: pass\n")
    npz = exported(tmp_path, "wing_rock_elzebda")
    crafted = tmp_path / "crafted.npz"
    with np.load(npz, allow_pickle=False) as data:
        members = {k: data[k] for k in data.files}
    members[PLANT_MEMBER] = np.array(f"{plugin}:P")
    np.savez(crafted, **members)
    out = tmp_path / "fig"
    assert main(["figures", str(crafted), "--out", str(out), "--quiet"]) == 0
    assert not marker.exists(), "the export's file plugin was imported"
    page = (out / "index.html").read_text()
    assert "not imported from an export" in page and "--set plant.model=" in page


def test_an_export_naming_an_unknown_plant_is_one_error_line(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    npz = exported(tmp_path, "paper")
    with np.load(npz, allow_pickle=False) as data:
        members = {k: data[k] for k in data.files}
    members[PLANT_MEMBER] = np.array("no_such_plant")
    np.savez(tmp_path / "bad.npz", **members)
    assert main(["figures", str(tmp_path / "bad.npz"), "--out", str(tmp_path / "f")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "names plant.model = 'no_such_plant'" in err[0], err
    # --set plant.model wins over what the export says
    assert main(["figures", str(tmp_path / "bad.npz"), "--out", str(tmp_path / "f"),
                 "--quiet", "--set", "plant.model=wing_rock_chowdhary"]) == 0
