"""Resets and Record toggles of a recorded dashboard leave no threads and no memory behind.

rerun 0.46 kept 2 threads per dropped ``RecordingStream`` and 2 more per default blueprint,
so every Reset of a recorded dashboard (a new run: new streams) left about 4 threads and
2 MB behind (:mod:`clmpc_app.outputs.recording.streams`). The presses come over a real websocket,
the recording is a real rerun file (and a real gRPC stream), measured with psutil;
``bench/bench_load.py --resets`` prints the same figures.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from helpers import bench_module

from clmpc_app.config import presets
from clmpc_app.outputs.recording import Recorder, load_blueprint_views, load_recording
from clmpc_app.outputs.recording.recorder import run_file

bench_load = bench_module("bench_load")


@pytest.mark.slow
@pytest.mark.parametrize("live", [False, True])
def test_thirty_resets_and_record_toggles_leave_threads_and_rss_flat(live: bool) -> None:
    """The leak was 4 threads and 2 MB per Reset: 30 Resets would show +120 threads, +60 MB."""
    toggles = 6 if live else 12
    r = bench_load.run_resets(resets=30, toggles=toggles, live=live)
    report = bench_load.reset_table(r)
    print(report)
    assert r.runner_error is None and r.unanswered == 0, report
    assert r.files == 1 + 10 + 30 + toggles, report  # one file per run
    assert abs(r.threads_after_resets - r.threads_before) <= 1, report  # was +120
    assert abs(r.thread_growth) <= 1, report
    if not live:  # the gRPC server keeps the session for late viewers (up to 1 GiB)
        assert r.rss_growth_mb < 20.0, report  # was +60 MB
    assert r.bare_threads_per_stream >= 1.5, "rerun fixed its leak: simplify streams.py"
    assert r.released_threads_per_stream <= 0.15, report


def test_every_run_file_is_a_whole_recording_with_the_blueprint(tmp_path: Path) -> None:
    params = presets.load("paper").replace({"sim.duration": 1.0})
    from clmpc_app.core.closed_loop import Simulation

    rec = Recorder.to_file(tmp_path / "s.rrd", params)
    for run in range(3):
        sim = Simulation(params)
        for _ in range(20 + run):
            rec.log(sim.step())
        if run < 2:
            rec.new_run(params)
    rec.close()
    assert rec.files == [tmp_path / "s.rrd", tmp_path / "s-run2.rrd", tmp_path / "s-run3.rrd"]
    for run, path in enumerate(rec.files):
        assert load_recording(path).scalars("/roll/angle").step.tolist() == list(
            range(20 + run))
        assert len(load_blueprint_views(path)) > 3, path


def test_run_files_never_replace_an_existing_file(tmp_path: Path) -> None:
    base = tmp_path / "s.rrd"
    assert run_file(base, 2) == tmp_path / "s-run2.rrd"
    (tmp_path / "s-run2.rrd").write_bytes(b"keep")
    (tmp_path / "s-run2-2.rrd").write_bytes(b"keep")
    assert run_file(base, 2) == tmp_path / "s-run2-3.rrd"
