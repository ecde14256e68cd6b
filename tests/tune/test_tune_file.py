"""The tune file format: what is accepted, and every refusal (one error: line, exit 2)."""

from __future__ import annotations

import math

import pytest

from clmpc_app.analysis import metrics
from clmpc_app.config import presets
from clmpc_app.core.closed_loop import run
from clmpc_app.tune import spec
from clmpc_app.tune.metrics import ALL_KEYS, parse_metric
from clmpc_app.tune.objectives import Objective, parse_constraint

BASE = """
base = "paper"
constraints = ["p_excess_max_mpc <= 0.8"]
[set]
"sim.duration" = 30.0
[params]
"switch.eps_tol" = {}
[objectives]
"switch_times[0]" = "minimize"
"""


def parse(text: str) -> spec.Tune:
    return spec.parse(text, source="t.toml")


def test_a_minimal_file_takes_the_slider_range_and_log_flag_of_the_spec():
    t = parse(BASE)
    r = t.params["switch.eps_tol"]
    assert (r.low, r.high, r.log) == (0.005, 0.2, True)
    # without a slider range, the spec's bounds
    g = parse(BASE.replace('"switch.eps_tol" = {}', '"adaptive.gamma_w" = {}'))
    assert (g.params["adaptive.gamma_w"].low, g.params["adaptive.gamma_w"].high) == (0.0, 100.0)
    assert [c.text for c in t.constraints] == ["p_excess_max_mpc <= 0.8", "not_diverged",
                                               "defined"]
    assert t.robust.runs == ({},) and t.start["sim.duration"] == 30.0
    # the hash ignores name, description and trials (a study may be continued)
    assert parse(BASE + "\n").digest() == parse('name = "x"\ntrials = 9\n' + BASE).digest()
    assert parse(BASE).digest() != parse('seed = 1\n' + BASE).digest()


def test_the_robustness_set_is_seeds_times_draws_and_the_holdout_set_is_new():
    t = parse(BASE + """
[robust]
seeds = [0, 1, 2]
draws = 2
random = { "plant.W" = { dist = "scale", low = 0.8, high = 1.2 } }
""")
    assert len(t.robust.runs) == 6
    assert sorted({r["sim.seed"] for r in t.robust.runs}) == [0, 1, 2]
    ws = {r["plant.W"] for r in t.robust.runs}
    assert len(ws) == 6                       # every run its own draw (paired = false)
    held = t.holdout.runs
    assert {r["sim.seed"] for r in held} == {3, 4, 5}
    assert not ({r["plant.W"] for r in held} & ws)
    paper = presets.load("paper")["plant.W"]
    for w in ws:
        assert all(0.8 - 1e-12 <= a / b <= 1.2 + 1e-12 for a, b in zip(w, paper, strict=True))


REFUSALS = [
    ('bogus = 1\n' + BASE, "unknown key 'bogus'"),
    (BASE.replace('"switch.eps_tol" = {}', '"switch.eps_to" = {}'),
     "did you mean 'switch.eps_tol'"),
    (BASE.replace('"switch.eps_tol" = {}', '"switch.eps_tol" = { low = 0.1, high = 0.1 }'),
     "is empty"),
    (BASE.replace('"switch.eps_tol" = {}', '"switch.eps_tol" = { low = 0.1, high = 20.0 }'),
     "out of range"),
    (BASE.replace('"switch.eps_tol" = {}', '"switch.eps_tol" = { low = 0.0, high = 0.1, '
                  'log = true }'), "log range needs low > 0"),
    (BASE.replace('"switch.eps_tol" = {}', '"switch.eps_tol" = { low = 0.01, high = 0.9 }'),
     "switch.eps_back = 0.5 must exceed"),
    (BASE.replace('"switch.eps_tol" = {}', '"plant.W" = { low = 0.0, high = 1.0 }'),
     "cannot be tuned"),
    (BASE.replace('"switch.eps_tol" = {}', ''), "[params] is empty"),
    (BASE.replace('"switch_times[0]"', '"rms_after"'), "'rms_after' is not a metric"),
    (BASE.replace('"switch_times[0]"', '"switch_times"'), "is a list"),
    (BASE.replace('"switch_times[0]"', '"wall_s"'), "measures the machine"),
    (BASE.replace('"switch_times[0]"', '"diverged"'), "not a number"),
    (BASE.replace('= "minimize"', '= "smaller"'), "direction = 'smaller'"),
    (BASE.replace('= "minimize"', '= { direction = "minimize", aggregate = "median" }'),
     "aggregate = 'median'"),
    (BASE.replace('= "minimize"', '= { direction = "minimize", aggregate = "cvar", '
                  'alpha = 1.5 }'), "tail share"),
    (BASE.replace('"p_excess_max_mpc <= 0.8"', '"p_excess_max_mpc <= -1"'), "can never hold"),
    (BASE.replace('"p_excess_max_mpc <= 0.8"', '"mpc_fraction >= 2"'), "can never hold"),
    (BASE.replace('"p_excess_max_mpc <= 0.8"', '"rms_cmd <= 1", "rms_cmd >= 2"'),
     "cannot hold together"),
    (BASE.replace('"p_excess_max_mpc <= 0.8"', '"p_excess_max_mpc < 0.8"'), "operator '<'"),
    (BASE.replace('"p_excess_max_mpc <= 0.8"', '"no_such_thing"'), "expected 'METRIC <="),
    (BASE.replace('"p_excess_max_mpc <= 0.8"', '"p_excess <= 0.8"'), "is not a metric"),
    (BASE.replace("[objectives]\n\"switch_times[0]\" = \"minimize\"", ""), "[objectives] is empty"),
    ('sampler = "cmaes"\n' + BASE, "sampler = 'cmaes'"),
    ('trials = 0\n' + BASE, "trials = 0"),
    pytest.param('sampler = "gp"\n' + BASE, "needs PyTorch",
                 marks=pytest.mark.skipif(bool(__import__("importlib.util").util.find_spec(
                     "torch")), reason="PyTorch is installed")),
    (BASE + '[robust]\nrandom = { "switch.eps_tol" = { dist = "uniform", low = 0.01, '
     'high = 0.02 } }\n', "is tuned in [params]"),
    (BASE + '[robust]\nrandom = { "plant.W" = { dist = "gauss", low = 1, high = 2 } }\n',
     "unknown distribution 'gauss'"),
    (BASE + '[robust]\nseeds = [1, 1]\n', "a seed appears twice"),
    (BASE + '[robust]\ndraws = 3\n', "is empty: give the uncertain keys"),
    (BASE + '[robust]\nseeds = [0, 1]\n[holdout]\nseeds = [1, 2]\n',
     "held-out set takes new seeds"),
    (BASE + '[robust]\nrandom = { "plant.W" = { dist = "scale", low = 0.8, high = 1.2 } }\n'
     '[holdout]\nseed = 0\n', "would repeat its draws"),
    (BASE + '[holdout]\nwhat = 1\n', "[holdout] unknown key 'what'"),
    (BASE.replace('"sim.duration" = 30.0', '"sim.duration" = -1.0'), "[set]"),
]


@pytest.mark.parametrize("text, needle", REFUSALS,
                         ids=[r.values[1] if hasattr(r, "values") else r[1] for r in REFUSALS])
def test_a_mistake_is_refused_with_one_line(text, needle):
    with pytest.raises(spec.TuneError) as info:
        parse(text)
    message = str(info.value)
    assert needle in message and "\n" not in message and message.startswith("t.toml")


@pytest.mark.slow
def test_the_command_refuses_a_bad_file_with_one_error_line_and_exit_2(tmp_path, run_clmpc):
    bad = tmp_path / "bad.toml"
    bad.write_text(BASE.replace('"switch.eps_tol" = {}', '"switch.eps_tol" = { low = 0.2, '
                                'high = 0.1 }'))
    out = tmp_path / "out"
    proc = run_clmpc("tune", str(bad), "--out", str(out))
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "is empty" in lines[0]
    assert not out.exists()                   # nothing ran, nothing was created
    proc = run_clmpc("tune", str(tmp_path / "missing.toml"))
    assert proc.returncode == 2 and proc.stderr.startswith("error: ")
    proc = run_clmpc("tune", str(bad), "--workers", "2", "--scheduler", "tcp://x:1")
    assert proc.returncode == 2 and "exclude each other" in proc.stderr


def test_the_metric_expressions_know_every_key_of_the_metrics_json():
    keys = metrics.compute(run(presets.load("paper").replace({"sim.duration": 1.0})))
    assert set(keys) == set(ALL_KEYS)
    row = {"switch_times": [4.0, 9.0], "switch_back_times": [], "rms_cmd_post": None}
    assert parse_metric("switch_times[1]").value(row) == 9.0
    assert parse_metric("switch_times[2]").value(row) is None
    assert parse_metric("count(switch_times)").value(row) == 2.0
    assert parse_metric("rms_cmd_post").value(row) is None


def test_aggregates_and_constraint_violations():
    m = parse_metric("rms_cmd")
    xs = [1.0, 2.0, 3.0, 10.0]
    assert Objective(m, "minimize", "mean").combine(xs) == 4.0
    assert Objective(m, "minimize", "worst").combine(xs) == 10.0
    assert Objective(m, "maximize", "worst").combine(xs) == 1.0
    assert Objective(m, "minimize", "cvar", alpha=0.5).combine(xs) == 6.5
    assert Objective(m, "maximize", "cvar", alpha=0.5).combine(xs) == 1.5
    assert Objective(m, "minimize", "cvar", alpha=0.01).combine(xs) == 10.0
    assert Objective(m, "minimize").combine([1.0, None]) is None
    c = parse_constraint("p_excess_max_mpc <= 0.8")
    assert math.isclose(c.violation({"p_excess_max_mpc": 1.0}), 0.2)
    assert c.violation({"p_excess_max_mpc": 0.5}) < 0
    assert c.violation({"p_excess_max_mpc": None}) == 0.0     # never in MPC: no excess there
    assert c.violation({"status": "failed"}) == 1.0
    assert parse_constraint("no_switch_back").violation({"switch_back_times": [3.0]}) == 1.0
    assert parse_constraint("not_diverged").violation({"diverged": True}) == 1.0
    assert parse_constraint("qp_failures == 0").violation({"qp_failures": 2}) == 2.0


def test_every_example_tune_file_validates_and_quick_is_small():
    from pathlib import Path

    root = Path(__file__).resolve().parents[2] / "presets" / "tunes"
    files = sorted(root.glob("*.toml"))
    assert {f.stem for f in files} >= {"quick", "paper_tradeoff"}
    for f in files:
        spec.load(f)
    quick = spec.load(root / "quick.toml")
    runs = quick.trials * len(quick.robust.runs) * quick.start["sim.duration"]
    assert quick.trials <= 40 and runs <= 2000          # simulated seconds in all
