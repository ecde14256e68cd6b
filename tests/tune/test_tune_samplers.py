"""NSGA-II and random sampling in real (small) tunes, not only TPE: the study a ``clmpc tune``
run stores is the one the named sampler proposes."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import optuna
import pyarrow.parquet as pq
import pytest

from clmpc_app.config import presets

pytestmark = pytest.mark.slow

STUDY = "clmpc-tune"


def _stored(out: Path) -> list[optuna.trial.FrozenTrial]:
    study = optuna.load_study(study_name=STUDY, storage=f"sqlite:///{out / 'study.db'}")
    return sorted(study.get_trials(deepcopy=False), key=lambda t: t.number)


def _outputs_complete(out: Path, trials: int) -> None:
    rows = pq.read_table(out / "trials.parquet").to_pylist()
    assert len(rows) == trials and [r["trial"] for r in rows] == list(range(trials))
    pareto = sorted((out / "pareto").glob("*.toml"))
    assert pareto and len(pareto) == sum(r["class"] == "pareto" for r in rows)
    for file in pareto:
        assert presets.load(str(file))["sim.duration"] == 3.0


def test_nsga2_breeds_a_second_generation_from_the_first(
        small_tune: Callable[..., Path], run_clmpc: Callable, tmp_path: Path) -> None:
    """NSGA-II's population is max(batch, 10): 14 trials in generations of 4 reach its
    second generation, whose trials it marks and breeds from the first one's."""
    file = small_tune("nsga.toml", trials=14, batch=4, sampler="nsga2")
    out = tmp_path / "nsga"
    proc = run_clmpc("tune", str(file), "--out", str(out), "--workers", "2", "--quiet")
    assert proc.returncode == 0, proc.stderr
    trials = _stored(out)
    assert len(trials) == 14 and all(t.state == optuna.trial.TrialState.COMPLETE
                                     for t in trials)
    gens = [t.system_attrs.get("NSGAIISampler:generation") for t in trials]
    assert None not in gens, gens                      # every trial came from NSGA-II
    assert gens[:12] == [0] * 12 and gens[12:] == [1, 1], gens
    assert all("constraints" in t.system_attrs for t in trials)     # constrained domination
    _outputs_complete(out, 14)


def test_random_sampling_stores_the_random_samplers_draws(
        small_tune: Callable[..., Path], run_clmpc: Callable, tmp_path: Path) -> None:
    file = small_tune("rand.toml", trials=8, batch=4, sampler="random")
    out = tmp_path / "rand"
    proc = run_clmpc("tune", str(file), "--out", str(out), "--workers", "2", "--quiet")
    assert proc.returncode == 0, proc.stderr
    trials = _stored(out)
    assert len(trials) == 8
    # the file's seed 3 and no stored trial: Optuna's RandomSampler seeded 3 * 1_000_003
    sampler = optuna.samplers.RandomSampler(seed=3 * 1_000_003)
    study = optuna.create_study(directions=["minimize", "minimize"], sampler=sampler)
    space = {k: optuna.distributions.FloatDistribution(1.0, 20.0)
             for k in ("adaptive.gamma_w", "adaptive.gamma_wb")}
    want = [study.ask(space).params for _ in range(8)]
    assert [t.params for t in trials] == want
    assert not any(k.startswith(("NSGAIISampler", "tpe")) for t in trials
                   for k in t.system_attrs)
    _outputs_complete(out, 8)


@pytest.mark.parametrize("sampler", ["nsga2", "random"])
def test_the_same_file_gives_the_same_study(sampler: str, small_tune: Callable[..., Path],
                                            run_clmpc: Callable, tmp_path: Path) -> None:
    file = small_tune(f"{sampler}.toml", trials=6, batch=3, sampler=sampler)
    studies = []
    for i in range(2):
        proc = run_clmpc("tune", str(file), "--out", str(tmp_path / f"{sampler}{i}"),
                         "--workers", "2", "--quiet")
        assert proc.returncode == 0, proc.stderr
        studies.append([(t.params, t.values) for t in _stored(tmp_path / f"{sampler}{i}")])
    assert studies[0] == studies[1] and len(studies[0]) == 6
