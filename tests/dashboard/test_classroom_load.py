"""A small class under load (a bounded ``bench/bench_classroom.py``): the teacher's run keeps
1×, a slider move reaches a following student quickly, and students connecting and leaving
leave the server's threads flat."""

from __future__ import annotations

import pytest
from helpers import bench_module, free_port

pytestmark = pytest.mark.slow


def test_a_small_class_keeps_pace_and_leaves_threads_flat() -> None:
    bench = bench_module("bench_classroom")
    r = bench.run_class(students=8, browsers=0, private=2, seconds=6.0, changes=12, churn=3,
                        port=free_port())
    print(r)
    assert r["worker_errors"] == [] and r["churn_errors"] == [], r
    assert r["held"] == 8 + 2 and r["students_connected"] == 8, r
    assert 0.9 <= r["teacher_pace"] <= 1.1 and r["private_pace_min"] >= 0.9, r
    assert r["changes_seen"] == "12 of 12", r
    assert r["latency_ms_p50"] < 500, r      # 150 ms in the bench; a busy CI machine
    # flat, the callback pools aside (viser starts up to 32 workers per server on demand)
    assert len(set(r["churn_threads"])) == 1, r
    assert r["churn_pool_threads"] <= 32 * (2 + 2), r
    assert r["churn_rss_mb"][2] - r["churn_rss_mb"][1] < 20, r
