"""Pin the paper scenario to a recorded reference, so that an optimisation that changes the
behaviour (not just float noise) fails.

Regenerate only after a deliberate change of behaviour::

    python -c "import tests.test_reference as t; t.write_reference()"
"""

import json
from pathlib import Path

import numpy as np

from clmpc_app.analysis import metrics
from clmpc_app.config import presets
from clmpc_app.core.closed_loop import run

REFERENCE = Path(__file__).resolve().parents[1] / "data" / "paper_reference.json"


def current() -> dict:
    result = run(presets.load("paper"))
    c, m = result.columns, metrics.compute(result)
    i = round(m["switch_times"][0] / 0.01)
    return {"switch_times": m["switch_times"], "t_full_rank": m["t_full_rank"],
            "W_final": [float(c[f"W{j}"][-1]) for j in range(6)],
            "W_at_switch": [float(c[f"W{j}"][i]) for j in range(6)],
            "phi_final": float(c["phi"][-1]), "qp_solves": m["qp_solves"]}


def write_reference() -> None:
    REFERENCE.write_text(json.dumps(current(), indent=2) + "\n")


def test_paper_run_matches_the_recorded_reference():
    ref = json.loads(REFERENCE.read_text())
    now = current()
    assert now["switch_times"] == ref["switch_times"]
    assert now["t_full_rank"] == ref["t_full_rank"]
    assert now["qp_solves"] == ref["qp_solves"]
    np.testing.assert_allclose(now["W_at_switch"], ref["W_at_switch"], rtol=0, atol=1e-7)
    np.testing.assert_allclose(now["W_final"], ref["W_final"], rtol=0, atol=1e-6)
    assert abs(now["phi_final"] - ref["phi_final"]) < 1e-5
