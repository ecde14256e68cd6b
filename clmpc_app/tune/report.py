"""The outputs of a tune folder: ``trials.parquet``, ``pareto/NN.toml``, the figures and
``index.html`` with the trade-off table (every text escaped).

``trials.parquet`` has one row per complete trial: ``trial``, ``class`` (pareto, dominated,
infeasible), ``feasible``, ``failing`` (the constraints it misses), one column per tuned key,
one per objective (its aggregate over the robustness set, null where undefined), one per
constraint (``violation: TEXT``, ≤ 0 holds), the mean over the runs of every numeric metric
(``mean.KEY``), the runs ok / diverged / failed and ``sim_s``.
"""

from __future__ import annotations

import html
import io
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ..config import presets
from ..core.text import show
from ..support.atomic import write_bytes_atomic, write_text_atomic
from .metrics import NUMBERS
from .results import StudyResults, TrialRecord
from .spec import Tune
from .validate import Validation, as_json, preset_name

TRIALS = "trials.parquet"
PARETO = "pareto"
INDEX = "index.html"


def trials_table(tune: Tune, results: StudyResults) -> Any:
    """The rows of ``trials.parquet`` as a ``pyarrow.Table``."""
    import pyarrow as pa

    cols: dict[str, list[Any]] = {"trial": [], "class": [], "feasible": [], "failing": []}
    for key in tune.params:
        cols[key] = []
    for o in tune.objectives:
        cols[o.name] = []
    for c in tune.constraints:
        cols[f"violation: {c.text}"] = []
    for key in NUMBERS:
        cols[f"mean.{key}"] = []
    for s in ("ok", "diverged", "failed"):
        cols[f"runs_{s}"] = []
    cols["sim_s"] = []
    for t in results.trials:
        cols["trial"].append(t.number)
        cols["class"].append(t.kind)
        cols["feasible"].append(t.feasible)
        cols["failing"].append(list(t.failing))
        for key in tune.params:
            cols[key].append(t.params.get(key))
        for o, v in zip(tune.objectives, t.values, strict=True):
            cols[o.name].append(v)
        for c, v in zip(tune.constraints, t.constraints, strict=True):
            cols[f"violation: {c.text}"].append(float(v))
        for key in NUMBERS:
            cols[f"mean.{key}"].append(t.metrics.get(key))
        for s in ("ok", "diverged", "failed"):
            cols[f"runs_{s}"].append(int(t.statuses.get(s, 0)))
        cols["sim_s"].append(t.sim_s)
    types = {"trial": pa.int64(), "class": pa.string(), "feasible": pa.bool_(),
             "failing": pa.list_(pa.string())}
    arrays = {k: pa.array(v, type=types.get(k)) if k in types else _array(v)
              for k, v in cols.items()}
    return pa.table(arrays)


def _array(values: list[Any]) -> Any:
    import pyarrow as pa

    if all(v is None or (isinstance(v, int | float) and not isinstance(v, bool))
           for v in values):
        return pa.array([None if v is None else float(v) for v in values], type=pa.float64())
    return pa.array(values)


def write_trials(folder: Path, tune: Tune, results: StudyResults) -> Path:
    import pyarrow.parquet as pq

    table = trials_table(tune, results)
    table = table.replace_schema_metadata({b"clmpc.tune": json.dumps(tune.normalized())
                                           .encode()})
    buf = io.BytesIO()
    pq.write_table(table, buf)
    return write_bytes_atomic(folder / TRIALS, buf.getvalue())


def preset_text(tune: Tune, t: TrialRecord, i: int) -> str:
    """Pareto point ``i`` as a preset file: the base with ``[set]`` and its values.

    Command segments and plant changes that start after the end of the run (a shortened
    ``sim.duration``) are left out, as a preset file requires: they do not act in the run.
    """
    values = ", ".join(f"{k} = {show(v)}" for k, v in t.params.items())
    params = tune.trial_params(t.params)
    end = params["sim.duration"]
    params = params.replace({
        "command.segments": tuple(s for s in params["command.segments"] if s[0] < end),
        "plant.changes": tuple(c for c in params["plant.changes"] if c[0] < end)})
    params = params.replace({
        "name": preset_name(tune, t),
        "description": f"Pareto point {i:02d} of tune '{tune.name}' (trial {t.number}): "
                       f"{values}"})
    return presets.to_toml(params)


def write_presets(folder: Path, tune: Tune, results: StudyResults,
                  checks: Sequence[Validation]) -> list[Path]:
    """``pareto/NN.toml`` per Pareto point, and ``pareto/NN.json`` (values, validation)."""
    out_dir = folder / PARETO
    out_dir.mkdir(exist_ok=True)
    for old in out_dir.glob("*.*"):
        old.unlink()
    by = {v.number: v for v in checks}
    paths = []
    for i, t in enumerate(results.pareto):
        paths.append(write_text_atomic(out_dir / f"{i:02d}.toml", preset_text(tune, t, i)))
        info = {"trial": t.number, "params": dict(t.params),
                "values": dict(zip((o.name for o in tune.objectives), t.values, strict=True))}
        if t.number in by:
            info.update(as_json(by[t.number]))
        write_text_atomic(out_dir / f"{i:02d}.json", json.dumps(info, indent=1) + "\n")
    return paths


def _cell(value: Any) -> str:
    return html.escape(show(value, digits=4))


def index_html(tune: Tune, results: StudyResults, checks: Sequence[Validation],
               complete: bool) -> str:
    """The trade-off table: every Pareto point on the robustness and the held-out set."""
    e = html.escape
    by = {v.number: v for v in checks}
    heads = ["point", "trial", *tune.params, *(f"{o.label()} (robust set)"
                                              for o in tune.objectives),
             *(f"{o.name} (held-out)" for o in tune.objectives), "held-out constraints",
             *(f"{o.name} (preset run)" for o in tune.objectives), "preset"]
    rows = []
    for i, t in enumerate(results.pareto):
        v = by.get(t.number)
        cells = [f"{i:02d}", str(t.number), *(_cell(t.params[k]) for k in tune.params),
                 *(_cell(x) for x in t.values)]
        if v is None:
            cells += ["not validated"] * len(tune.objectives) + ["—"]
            marked = False
        else:
            cells += [_cell(x) for x in v.values]
            marked = not v.holds
            cells.append("holds" if v.holds else "FAILS: " + e("; ".join(v.failing)))
        nominal = v.nominal if v is not None else {}
        cells += [_cell(o.metric.value(nominal)) if nominal else "—" for o in tune.objectives]
        cells.append(f'<a href="{PARETO}/{i:02d}.toml">{i:02d}.toml</a>')
        cls = ' class="fails"' if marked else ""
        rows.append(f"<tr{cls}>" + "".join(f"<td>{c}</td>" for c in cells) + "</tr>")
    n = len(results.trials)
    feas = sum(t.feasible for t in results.trials)
    status = "" if complete else "<p><b>partial: the tune was interrupted</b></p>"
    constraints = "".join(f"<li><code>{e(c.text)}</code></li>" for c in tune.constraints)
    ranges = "".join(f"<li><code>{e(r.describe())}</code></li>" for r in tune.params.values())
    return f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>{e(tune.name)}: tune</title>
<style>body{{font-family:sans-serif;margin:2em}}table{{border-collapse:collapse}}
td,th{{border:1px solid #ccc;padding:3px 6px;font-size:13px}}tr.fails{{background:#fdd}}
</style></head><body>
<h1>Tune {e(tune.name)}</h1><p>{e(tune.description)}</p>{status}
<p>{n} trials, {feas} feasible, {len(results.pareto)} on the Pareto front; robustness set
{len(tune.robust.runs)} runs per trial, held-out set {len(tune.holdout.runs)} runs; hypervolume
{e(show(results.hypervolume[-1] if results.hypervolume else 0.0))} (reference point
{e(show(list(results.reference)))}).</p>
<h2>Search box</h2><ul>{ranges}</ul><h2>Constraints (on every run)</h2><ul>{constraints}</ul>
<h2>Trade-off table</h2>
<table><tr>{"".join(f"<th>{e(h)}</th>" for h in heads)}</tr>
{"".join(rows)}</table>
<p>A row marked red fails a constraint on the held-out set. "preset run": the metrics of
<code>clmpc run pareto/NN.toml</code> (the point without any draw).</p>
<h2>Pareto front</h2><img src="pareto.png" alt="Pareto front">
<h2>Hypervolume history</h2><img src="hypervolume.png" alt="hypervolume history">
<p>Every trial: <code>{TRIALS}</code>; the study: <code>optuna-dashboard sqlite:///study.db</code>.</p>
</body></html>
"""


def write_all(folder: Path, tune: Tune, results: StudyResults, checks: Sequence[Validation],
              complete: bool) -> Path:
    """Every output file of the folder; returns ``index.html``."""
    from .figures import hypervolume_figure, pareto_figure, save

    write_trials(folder, tune, results)
    write_presets(folder, tune, results, checks)
    save(pareto_figure(tune, results), folder / "pareto")
    save(hypervolume_figure(tune, results), folder / "hypervolume")
    return write_text_atomic(folder / INDEX, index_html(tune, results, checks, complete))
