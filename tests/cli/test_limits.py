"""Resource limits of ``clmpc run``: the sample budget and memory that does not grow per sample.

The parsing limits (nesting depth, integer size) and the error-line cut are here too.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from helpers import assert_same_metrics, bench_module

from clmpc_app.analysis import metrics
from clmpc_app.cli.args import DEFAULT_MAX_SAMPLES
from clmpc_app.cli.command import main
from clmpc_app.config import presets
from clmpc_app.core.closed_loop import SampleBudgetError, run
from clmpc_app.core.records import MAX_STREAM_EVENTS, Trace


def clmpc(*args: str, env: dict[str, str] | None = None, timeout: float = 120):
    full = {k: v for k, v in os.environ.items() if k != "CLMPC_MAX_SAMPLES"}
    full.update(env or {})
    return subprocess.run([sys.executable, "-m", "clmpc_app", *args], capture_output=True,
                          text=True, timeout=timeout, env=full)


def one_error_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert "Traceback" not in err
    return lines[0]


# ---------------------------------------------------------------------------- sample budget
@pytest.mark.slow
def test_the_issue_run_is_refused_up_front_with_how_to_lower_it(tmp_path):
    """36 000 001 samples (both values within their bounds): refused before any setup, no
    output created, and the line says where the budget comes from and what to change."""
    m, e = tmp_path / "m.json", tmp_path / "e.npz"
    out = clmpc("run", "paper", "--set", "sim.dt=1e-4", "--duration", "3600",
                "--metrics", str(m), "--export", str(e))
    assert out.returncode == 2
    line = one_error_line(out.stderr)
    for needle in ("36,000,001 samples", f"{DEFAULT_MAX_SAMPLES:,}", "CLMPC_MAX_SAMPLES",
                   "sim.dt", "--duration"):
        assert needle in line, needle
    assert not m.exists() and not e.exists() and list(tmp_path.iterdir()) == []


def test_the_budget_is_read_from_the_environment(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("CLMPC_MAX_SAMPLES", "6000")            # paper: 6001 samples
    assert main(["run", "paper", "--quiet"]) == 2
    assert "6,001 samples" in one_error_line(capsys.readouterr().err)
    monkeypatch.setenv("CLMPC_MAX_SAMPLES", "6_001")
    assert main(["run", "paper", "--quiet", "--metrics", "m.json"]) == 0
    assert json.loads((tmp_path / "m.json").read_text())["steps"] == 6001
    for bad in ("lots", "0", "-5", "9" * 5000):
        monkeypatch.setenv("CLMPC_MAX_SAMPLES", bad)
        assert main(["run", "paper", "--quiet"]) == 2
        assert "CLMPC_MAX_SAMPLES" in one_error_line(capsys.readouterr().err)


def test_run_refuses_a_run_over_max_samples_before_building_it():
    p = presets.load("paper")
    with pytest.raises(SampleBudgetError, match="6,001 samples"):
        run(p, max_samples=6000)
    assert len(run(p.replace({"sim.duration": 1.0}), max_samples=101).trace) == 101


PEAK_RSS = """
import resource, sys
from clmpc_app.cli import main
code = main(sys.argv[1:])
print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)   # KiB on Linux
raise SystemExit(code)
"""


@pytest.mark.slow
@pytest.mark.skipif(sys.platform != "linux", reason="ru_maxrss in KiB is Linux's")
def test_a_streaming_run_holds_under_200_bytes_per_sample(tmp_path):
    """Peak RSS of ``clmpc run --metrics --export`` at 20 001 and 80 001 samples: the
    difference per sample stays under 200 bytes (what is left is the simulation's own time
    and command tables, ~64 B). The kept trace of before grew by ~1.6 KB per sample (96 MB
    over these 60 000 samples, against the 12 MB allowed)."""
    peaks = {}
    for duration in (2, 8):
        e = tmp_path / f"e{duration}.npz"
        out = subprocess.run(
            [sys.executable, "-c", PEAK_RSS, "run", "paper", "--set", "sim.dt=1e-4",
             "--duration", str(duration), "--quiet", "--metrics", str(tmp_path / "m.json"),
             "--export", str(e)], capture_output=True, text=True, timeout=300)
        assert out.returncode == 0, out.stderr
        peaks[duration] = int(out.stdout.split()[-1]) * 1024
        assert len(np.load(e)["t"]) == duration * 10_000 + 1
    per_sample = (peaks[8] - peaks[2]) / 60_000
    assert per_sample < 200, f"{per_sample:.0f} B/sample, peaks {peaks}"


@pytest.mark.slow
def test_streamed_metrics_equal_the_batch_metrics_at_any_chunk_size():
    """Online metrics over chunks of 97 and 1 samples equal metrics.compute on the kept
    columns, for runs with a switch, a switch back (plant change) and a divergence."""
    for name in ("paper", "plant_change", "baseline"):
        p = presets.load("paper" if name == "baseline" else name).replace(
            {"sim.duration": 70.0 if name == "plant_change" else 30.0})
        if name == "baseline":      # W(0) = 0 held: diverges within 3 s
            p = p.replace({"controller": "baseline"})
        full = metrics.compute(run(p))
        for chunk in (97, 1) if name == "baseline" else (97,):
            online = metrics.Online(p)
            result = run(p, trace=Trace(keep=False, sinks=[online.add], chunk_rows=chunk))
            got = online.finish(result)
            assert_same_metrics(got, full, rel=1e-12,
                                skip=("wall_s", "realtime_factor", "qp_us_p50", "qp_us_p99"))
        if name == "plant_change":
            assert full["switch_back_times"] and full["rms_cmd_post"] is not None
        if name == "baseline":
            assert full["diverged"]


def test_a_streaming_trace_keeps_no_columns_and_a_bounded_number_of_events(monkeypatch):
    import clmpc_app.core.records as records

    monkeypatch.setattr(records, "MAX_STREAM_EVENTS", 2)
    sizes, events = [], []

    def sink(cols, ev):
        sizes.append(len(cols["t"]))
        events.extend(ev)

    trace = Trace(keep=False, sinks=[sink], chunk_rows=1000)
    result = run(presets.load("plant_change").replace({"sim.duration": 70.0}), trace=trace)
    assert sizes == [1000] * 7 + [1] and len(result.trace) == 7001
    with pytest.raises(ValueError, match="streamed"):
        result.columns  # noqa: B018
    assert len(events) > 3                                  # the sinks see every event
    assert trace.events == events[:2] and trace.events_dropped == len(events) - 2
    assert MAX_STREAM_EVENTS == 10_000


# ---------------------------------------------------------------------------- parsing limits
DEEP = {depth: "[" * depth + "]" * depth for depth in (17, 500, 1000, 40_000)}


@pytest.mark.parametrize("depth", sorted(DEEP))
def test_deep_nesting_is_refused_in_set_and_in_files(depth, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["run", "paper", "--set", f"plant.W={DEEP[depth]}"]) == 2
    assert "nested more than 16 deep" in one_error_line(capsys.readouterr().err)
    f = tmp_path / "deep.toml"
    f.write_text(f"name = 'x'\n[plant]\nchanges = [{{ t = 1.0, W = {DEEP[depth]} }}]\n")
    assert main(["run", str(f)]) == 2
    line = one_error_line(capsys.readouterr().err)
    assert "deep.toml: line 3: arrays or tables nested more than 16 deep" in line


@pytest.mark.parametrize("text", ["9" * 4301, "9" * 100_000, "0x" + "f" * 5000,
                                  "1" * 200 + ".5", "-" + "1_" * 3000 + "1"])
def test_huge_numbers_are_refused_before_conversion(text, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["run", "paper", "--set", f"sim.seed={text}"]) == 2
    assert "characters is too long (at most 100)" in one_error_line(capsys.readouterr().err)
    f = tmp_path / "big.toml"
    f.write_text(f"[sim]\nseed = {text}\n")
    assert main(["run", str(f)]) == 2
    assert "big.toml: line 2: a number or word of" in one_error_line(capsys.readouterr().err)


def test_values_at_the_limits_reach_the_spec_check(capsys):
    """16 deep and 100 digits pass the limits; the parameter spec then refuses them as usual."""
    assert main(["run", "paper", "--set", f"plant.W={'[' * 16}{']' * 16}"]) == 2
    assert "plant.W has 1 entry for wing_rock_chowdhary, which has 6 weights" in \
        one_error_line(capsys.readouterr().err)
    assert main(["run", "paper", "--set", f"sim.seed={'9' * 100}"]) == 2
    assert "sim.seed = 99999" in one_error_line(capsys.readouterr().err)


def test_brackets_and_digits_inside_strings_and_comments_count_for_nothing():
    text = ('name = "brackets [[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[ \\" [[[[[[[[[[[[[[[[[[["\n'
            "description = '''" + "[" * 40 + "''' # " + "[" * 40 + " " + "7" * 5000 + "\n"
            '[sim] # ' + "{" * 30 + "\n"
            "duration = 62.0\n")
    p = presets.from_toml(text)
    assert p["name"].startswith("brackets [[[") and p["description"] == "[" * 40
    assert p["sim.duration"] == 62.0
    presets.check_limits('x = """ a \\""" [[[[[[[[[[[[[[[[[[[[ """')


def test_parse_value_is_the_one_parser_of_value_text():
    pv = presets.parse_value
    assert pv("[1, 2.5]") == [1, 2.5] and pv("clmrac") == "clmrac" and pv(" true ") is True
    assert pv("[0.8, 6.2, 2.2, -0.6, 0.01, 0.02]", "plant.W") == (0.8, 6.2, 2.2, -0.6, 0.01,
                                                                    0.02)
    for text, key, why in [("[" * 17 + "]" * 17, "plant.W", "nested more than 16 deep"),
                           ("9" * 4301, "sim.seed", "too long"),
                           ("1\nname = 'x'", "sim.dt", "expected one value"),
                           ("[1,", "plant.W", "not a TOML value"),
                           ("'heavy'", "plant.W", "plant.W: expected a list of 6"),
                           ("", "sim.dt", "empty"),
                           ("[" + "1," * 60_000 + "]", "plant.W", "characters long")]:
        with pytest.raises(presets.ParamError, match=why):
            pv(text, key)


def test_preset_files_that_are_not_small_regular_files_are_refused(tmp_path, capsys):
    big = tmp_path / "big.toml"
    big.write_text("# " + "x" * (presets.MAX_PRESET_BYTES) + "\n")
    assert main(["run", str(big)]) == 2
    assert "larger than 16 MiB" in one_error_line(capsys.readouterr().err)
    fifo = tmp_path / "fifo.toml"
    os.mkfifo(fifo)                  # reading it would block forever
    assert main(["run", str(fifo)]) == 2
    assert "is a FIFO (named pipe), not a regular file" in one_error_line(capsys.readouterr().err)


# ---------------------------------------------------------------------------- plant changes
def test_a_schedule_of_2000_changes_is_validated_once(tmp_path, monkeypatch):
    """Loading validates the schedule once; applying each change in the loop validates
    nothing (the time of 2000 and 50 000 changes is bench/bench_changes.py's figure)."""
    import clmpc_app.core.params as params_module

    bench_changes = bench_module("bench_changes")
    calls = {"changes": 0, "coerce": 0}
    real_changes, real_coerce = params_module._changes, params_module.coerce

    def counting_changes(*a):
        calls["changes"] += 1
        return real_changes(*a)

    def counting_coerce(*a):
        calls["coerce"] += 1
        return real_coerce(*a)

    monkeypatch.setattr(params_module, "_changes", counting_changes)
    p = presets.load(str(bench_changes.schedule_file(tmp_path, 2000, 5.0)))
    assert calls["changes"] == 1 and len(p["plant.changes"]) == 2000
    monkeypatch.setattr(params_module, "coerce", counting_coerce)
    result = run(p)
    assert sum(e.kind == "plant_change" for e in result.trace.events) == 2000
    assert calls == {"changes": 1, "coerce": 0}
    assert result.params["plant.W"] == p["plant.changes"][-1][1]
