"""Local workers and a real Dask cluster give the same study, trial for trial, for the same
tune file (the same sampler seed and generations)."""

from __future__ import annotations

import json

import pyarrow.parquet as pq
import pytest

#: Every test here runs `clmpc tune` or its engine on worker processes.
pytestmark = pytest.mark.slow

distributed = pytest.importorskip("distributed")

MACHINE = ("wall_s", "realtime_factor", "qp_us_p50", "qp_us_p99")


def test_local_and_dask_give_the_same_trials(small_tune, run_clmpc, tmp_path):
    file = small_tune(trials=8, batch=4)
    local = tmp_path / "local"
    proc = run_clmpc("tune", str(file), "--out", str(local), "--workers", "2", "--quiet")
    assert proc.returncode == 0, proc.stderr
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        dask = tmp_path / "dask"
        proc = run_clmpc("tune", str(file), "--out", str(dask), "--scheduler",
                         cluster.scheduler_address, "--quiet")
    assert proc.returncode == 0, proc.stderr
    a = pq.read_table(local / "trials.parquet").drop(["sim_s"]).to_pylist()
    b = pq.read_table(dask / "trials.parquet").drop(["sim_s"]).to_pylist()
    assert len(a) == 8 and a == b
    assert len({r["adaptive.gamma_w"] for r in a}) == 8      # eight different trials
    for pa_, pb in zip(sorted((local / "pareto").glob("*.json")),
                       sorted((dask / "pareto").glob("*.json")), strict=True):
        ja, jb = json.loads(pa_.read_text()), json.loads(pb.read_text())
        for doc in (ja, jb):
            for key in MACHINE:
                doc["preset_metrics"].pop(key)
        assert ja == jb
