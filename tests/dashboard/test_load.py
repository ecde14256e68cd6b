"""Load: 10 websocket clients (and a headless Chromium, where installed) connect and disconnect
over and over while the dashboard plays the paper preset at 1× on 127.0.0.1.

A bounded version of ``bench/bench_load.py`` (which runs the full minute and prints the
table); see its docstring for what the clients do and how faults are collected.
"""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path

import pytest
from helpers import bench_module

from clmpc_app.dashboard.history import RunHistory

ROOT = Path(__file__).resolve().parents[2]
CHROMIUM = Path("/usr/bin/chromium")

pytestmark = pytest.mark.slow




def _browsers() -> int:
    """One browser where Chromium and Playwright are installed (required in CI)."""
    have = CHROMIUM.exists() and importlib.util.find_spec("playwright") is not None
    if not have and os.environ.get("CI", "").lower() == "true":
        pytest.fail("the load test needs /usr/bin/chromium and playwright in CI")
    return 1 if have else 0


def test_ten_clients_churning_while_playing_at_real_time() -> None:
    bench = bench_module("bench_load")
    browsers = _browsers()
    r = bench.run_load(seconds=10.0, clients=10, browsers=browsers, warmup=3.0)
    report = bench.table(r)
    print(report)

    # no exception anywhere: server threads, logs, stderr, runner, UI loop, clients
    assert r.exceptions == [], report + "\n" + "\n".join(r.exceptions)
    assert r.client_errors == [] and r.failed_connects == 0, r.client_errors
    assert r.runner_error is None and r.runner_alive and r.ui_errors == 0, report
    # the clients really came and went, in every way, and were all held at once
    assert r.held_together and r.max_held_clients == 10 and r.max_server_clients >= 10, report
    assert r.connections >= 80, report
    assert min(r.clean_closes, r.dropped, r.early_closes) > 5, report
    assert r.replays >= r.clean_closes + r.dropped
    assert r.status_updates > 200 and r.status_regressions == 0, report
    assert r.notifications_received > 20, report
    if browsers:
        assert r.browser_pages >= 1 and r.browser_errors == [], r.browser_errors
        assert r.browser_blocked == [], r.browser_blocked
    # the simulation kept real time
    assert 0.9 <= r.pace <= 1.1, report
    assert 0.9 <= r.measured_speed_mean <= 1.1 and r.measured_speed_min > 0.5, report
    assert r.slips == 0 and not r.finished, report
    # memory stays flat: no RSS climb, no Python objects left behind per connection,
    # bounded chart trace and replay buffer
    assert r.rss_growth_mb < 30.0, report
    # a forgotten connection leaves ~8 objects of its own (its handle, camera, state, buffer);
    # the total moves with caches and the rolling chart history: it gets a per-connection bound
    assert r.connection_objects_after <= r.connection_objects_before, report
    assert r.py_objects_after - r.py_objects_before < 5 * r.connections, report
    assert r.trace_rows_max <= RunHistory().capacity, report
    assert 0 < r.broadcast_after <= r.broadcast_before + 20, report
    # and the server still serves
    assert r.server_clients_after == 0 and r.new_client_ok and r.http_ok, report
