"""A recording and an export of a plant with five weights: m series, a rank lane to m, the
plant named in the summary, m weight columns."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from clmpc_app.config import presets
from clmpc_app.core.closed_loop import run
from clmpc_app.outputs.export import write_columns

ROOT = Path(__file__).resolve().parents[2]


def test_a_five_weight_run_records_and_exports_five_weights(tmp_path):
    recording = pytest.importorskip("clmpc_app.outputs.recording")
    params = presets.load(str(ROOT / "presets" / "wing_rock_tarn_hsu.toml")).replace(
        {"sim.duration": 12.0})
    path = tmp_path / "tarn.rrd"
    with recording.Recorder.to_file(path, params) as rec:
        result = run(params, on_record=rec.log)
    loaded = recording.load_recording(path)
    w = loaded.scalars("/weights/W")
    assert w.names == ("W0", "W1", "W2", "W3", "W4")
    np.testing.assert_allclose(w.values[:, 3], result.columns["W3"])
    assert loaded.scalars("/weights/W_true").values.shape[1] == 5
    states = [s.state for s in loaded.states("/state/rank")]
    assert states[0] == "rank 0 of 5" and states[-1] == "full rank"
    summary = next(v for k, v in loaded.static.items() if "summary" in str(k).lower())
    assert "**Plant:** `wing_rock_tarn_hsu`, 5 weights W on [φ, φ′, φ²φ′, φφ′², φ³]" in \
        summary["TextDocument:text"][0]
    out = write_columns(tmp_path / "tarn.npz", result.columns)
    data = np.load(out)
    assert [f for f in data.files if f.startswith("W")] == [
        *(f"W{i}" for i in range(5)), *(f"Wtrue{i}" for i in range(5))]
