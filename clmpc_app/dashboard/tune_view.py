"""The dashboard's **Tune** folder: choose a tune, run it in the background, watch its Pareto
front grow, apply a point to the live run (docs/tuning.md, "In the dashboard").

:class:`TuneCatalog` reads a tune folder without Optuna: ``tune.json`` (what was tuned), the
trials told so far (read from ``study.db`` with the standard library's sqlite3, so a tune
running in another process shows its progress) and, once the tune has finished, its Pareto
points (``pareto/NN.json``).

:class:`TuneView` is the folder. Under **New tune** the user chooses the keys to tune (from
the parameter spec, each with its search range), one or two objectives (metrics of the
metrics contract, each minimized or maximized, aggregated over the runs of a trial), the
constraints and a budget (trials, sampler, runs per trial, the uncertainty of W*, the length
of a run, worker processes). **Start** checks every choice on the server exactly as a tune
file is checked (:func:`clmpc_app.tune.spec.from_document`), writes the tune file and its
base (the parameters the live run would Reset to) under the tunes folder (``tunes/`` of the
current folder) and runs ``clmpc tune`` on it as a child process
(:class:`~clmpc_app.tune.job.TuneJob`: its own process group, at a lower priority, so the
live run keeps its pace). While it runs, a progress bar and the **Pareto front** chart (every
told trial: Pareto, dominated and infeasible apart) follow ``study.db`` every second; the
trade-off table and the **Pareto point** dropdown appear once the tune has finished (with its
held-out validation). **Apply** sets the point's tuned values through the normal parameter
path (:meth:`~clmpc_app.runner.Runner.set_params`, source ``"tune"``), as if each had been
typed in its control: live values at the next step, the others on Reset; the "modified" mark
lists them against the loaded preset, Revert sets them back, and Reset keeps them.
**Stop** ends the tune (SIGTERM, then SIGKILL of its process group after a grace period):
every told trial stays in ``study.db`` and **Resume** (or ``clmpc tune FILE`` by hand)
continues it. ``clmpc serve --tune DIR`` opens a tune folder made by either.

Text read from a tune folder (names, keys, constraint texts) is shown as data
(:mod:`~clmpc_app.dashboard.safe_text`).
"""

from __future__ import annotations

import json
import math
import os
import re
import sqlite3
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ..config import presets
from ..core.params import SPEC_BY_KEY, ParamError, Params
from ..core.text import show
from ..runner import UpdateResult
from ..sweep.spec import SweepError
from ..tune import spec as tune_spec
from ..tune.compose import (
    DEFAULT_CONSTRAINTS,
    MAX_SEEDS,
    MAX_TRIALS,
    Choices,
    compose,
    split_constraints,
    to_toml,
)
from ..tune.job import DONE, INTERRUPTED, TuneJob, tune_command
from ..tune.metrics import LISTS, NUMBERS
from ..tune.objectives import AGGREGATES, DIRECTIONS
from ..tune.pareto import nondominated
from .safe_text import code, plain

#: A chart series: (label, colour, point size).
KINDS = (("Pareto", "#d62728", 9), ("dominated", "#1f77b4", 6), ("infeasible", "#7f7f7f", 5))
#: Where the dashboard's tunes go (under the current folder), like ``clmpc tune``'s default.
DEFAULT_ROOT = Path("tunes")
#: The name of a tune started from the dashboard: ``dashboard-N``.
PREFIX = "dashboard-"
#: Source of the parameter changes of Apply (``param_changes`` topic, events).
SOURCE = "tune"
#: Samplers a dashboard tune offers (``gp`` needs PyTorch, which clmpc does not install).
SAMPLERS = ("tpe", "nsga2", "random")
#: Keys the runs of a tune set themselves (seeds, run length): not offered for tuning.
NOT_TUNED = ("sim.seed", "sim.duration", "name", "description")
#: Metrics offered as objectives: every number of the metrics JSON but the bookkeeping ones,
#: the first switch time and the number of switches back.
OBJECTIVES = ("switch_times[0]", "rms_cmd_post",
              *(k for k in NUMBERS if k not in ("duration_s", "steps", "dt", "rms_cmd_post")),
              *(f"count({k})" for k in LISTS))
NONE = "none"
#: The built-in tune whose keys and ranges a new tune starts with (``presets/tunes/``).
FIRST_TUNE = "quick"
#: A label the chart may show (a metric expression; anything else is replaced).
_LABEL = re.compile(r"^[A-Za-z0-9_\[\]().]{1,64}$")
#: Seconds between two looks at a running tune's folder.
FOLLOW_S = 1.0


def tunable_keys() -> tuple[str, ...]:
    """The keys the Key dropdown offers: every spec key with a default search range."""
    out = []
    for key in SPEC_BY_KEY:
        if key in NOT_TUNED:
            continue
        try:
            tune_spec.default_range(key)
        except SweepError:
            continue
        out.append(key)
    return tuple(out)


class TuneCatalog:
    """A tune folder's progress and Pareto points.

    Raises
    ------
    SweepError
        If ``folder`` holds no tune (no ``tune.json``).
    """

    def __init__(self, folder: Path | str) -> None:
        self.folder = Path(folder)
        try:
            self.manifest = json.loads((self.folder / "tune.json").read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise SweepError(f"--tune {self.folder}: not a tune folder (no tune.json)") from None
        except (OSError, ValueError) as exc:
            raise SweepError(f"--tune {self.folder}: tune.json cannot be read ({exc})") from None
        if not isinstance(self.manifest, dict):
            raise SweepError(f"--tune {self.folder}: tune.json is not a tune manifest")
        normalized = self.manifest.get("normalized", {})
        self.objectives: tuple[str, ...] = tuple(map(str, normalized.get("objectives", {})))
        self.keys: tuple[str, ...] = tuple(map(str, normalized.get("params", {})))
        self.points: list[dict[str, Any]] = []
        self.told = 0
        self.refresh()

    @property
    def name(self) -> str:
        return str(self.manifest.get("name", self.folder.name))

    @property
    def target(self) -> int | None:
        """The trials the tune was started for (None if the manifest does not say)."""
        value = self.manifest.get("trials")
        return value if isinstance(value, int) and not isinstance(value, bool) else None

    @property
    def finished(self) -> bool:
        """True once the tune has written its outputs (the Pareto points, validated)."""
        return bool(self.points)

    def refresh(self) -> None:
        """Re-read the trials told and the Pareto points."""
        self.told = self._count()
        points = []
        for path in sorted((self.folder / "pareto").glob("[0-9][0-9].json")):
            try:
                info = json.loads(path.read_text(encoding="utf-8"))
            except (OSError, ValueError):
                continue
            if isinstance(info, dict) and isinstance(info.get("params"), dict):
                info["index"] = int(path.stem)
                points.append(info)
        self.points = points

    def _count(self) -> int:
        db = self.folder / "study.db"
        if not db.is_file():
            return 0
        try:
            with sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=1) as con:
                return int(con.execute("select count(*) from trials where state = 'COMPLETE'"
                                       ).fetchone()[0])
        except sqlite3.Error:
            return self.told

    def progress(self) -> str:
        """The progress line (markdown): trials told of the target, the Pareto points."""
        target = self.target
        of = f" of {target}" if target else ""
        state = (f", {len(self.points)} Pareto points" if self.points else "")
        return f"**{plain(self.name)}**: {self.told}{of} trials told{state}"

    def fraction(self) -> float:
        """Trials told as a percentage of the target (0 … 100)."""
        target = self.target or max(self.told, 1)
        return max(0.0, min(100.0, 100.0 * self.told / target))

    def told_points(self) -> list[tuple[int, tuple[float | None, ...], bool]]:
        """Every told trial: (number, its aggregated values, feasible), from ``study.db``."""
        db = self.folder / "study.db"
        if not db.is_file():
            return []
        try:
            with sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=1) as con:
                rows = con.execute(
                    "select t.number, a.key, a.value_json from trials t join "
                    "trial_user_attributes a on a.trial_id = t.trial_id where t.state = "
                    "'COMPLETE' and a.key in ('values', 'constraints')").fetchall()
        except sqlite3.Error:
            return []
        attrs: dict[int, dict[str, Any]] = {}
        for number, key, value in rows:
            try:
                attrs.setdefault(int(number), {})[key] = json.loads(value)
            except (TypeError, ValueError):
                continue
        out = []
        for number in sorted(attrs):
            raw = attrs[number].get("values")
            values = tuple(_number(v) for v in raw) if isinstance(raw, list) else ()
            cons = attrs[number].get("constraints")
            cons = cons if isinstance(cons, list) and cons else [1.0]
            ok = all((_number(v) or 0.0) <= 0 for v in cons) and bool(values) \
                and None not in values
            out.append((number, values, ok))
        return out

    def chart(self) -> tuple[tuple[list[float], ...], str, str]:
        """The Pareto chart's data (x sorted, one y per kind, None where not that kind) and
        the axis labels: the first two objectives (one objective: against the trial)."""
        points = self.told_points()
        two = len(self.objectives) >= 2
        objectives = self.manifest.get("normalized", {}).get("objectives", {})
        minimize = [not (isinstance(d, dict) and d.get("direction") == "maximize")
                    for d in objectives.values()]
        feas = [(n, v) for n, v, ok in points if ok]
        signed = [tuple(x if m else -x for x, m in zip(v, minimize, strict=False))
                  for _, v in feas]
        front = {feas[i][0] for i in nondominated(signed)}
        rows = []
        for n, v, ok in points:
            x = (v[0] if v else None) if two else float(n)
            y = (v[1] if len(v) > 1 else None) if two else (v[0] if v else None)
            if x is None or y is None or abs(x) >= 1e5 or abs(y) >= 1e5:
                continue
            kind = 0 if n in front else (1 if ok else 2)
            rows.append((float(x), float(y), kind))
        rows.sort()
        xs = [r[0] for r in rows]
        ys = tuple([r[1] if r[2] == k else None for r in rows] for k in range(len(KINDS)))
        labels = [o if _LABEL.match(o) else f"objective {i + 1}"
                  for i, o in enumerate(self.objectives)]
        xlabel = labels[0] if two else "trial"
        ylabel = labels[1] if two else (labels[0] if labels else "")
        return (xs, *ys), xlabel, ylabel

    def command(self) -> list[str]:
        """The ``clmpc tune`` command that resumes this folder's tune."""
        source = self.manifest.get("source")
        if not isinstance(source, str) or not source or not Path(source).is_file():
            raise SweepError(f"tune '{self.name}': its tune file {source!r} is not there any "
                             "more; run clmpc tune FILE --out DIR by hand")
        return tune_command(Path(source), self.folder)

    def label(self, point: dict[str, Any]) -> str:
        """The dropdown's label of a point: ``00 · trial 7 · rms_cmd 1.2, …``."""
        values = point.get("values") if isinstance(point.get("values"), dict) else {}
        text = ", ".join(f"{k} {show(values.get(k), 4)}" for k in self.objectives)
        return f"{point['index']:02d} · trial {point.get('trial')} · {text}"

    def markdown(self) -> str:
        """The trade-off table: every point on the robust and the held-out set (every cell
        plain text)."""
        cols = ["NN", *self.keys, *self.objectives,
                *(f"{o} (held-out)" for o in self.objectives), "held-out"]
        head = "| " + " | ".join(plain(c) for c in cols) + " |\n|" + "---|" * len(cols) + "\n"
        rows = []
        for p in self.points:
            held = p.get("holdout_values")
            held = held if isinstance(held, list) else None
            failing = p.get("holdout_failing")
            status = "—" if failing is None else ("holds" if not failing else
                                                  "FAILS " + "; ".join(map(str, failing)))
            values = p.get("values") if isinstance(p.get("values"), dict) else {}
            cells = [f"{p['index']:02d}", *(show(p["params"].get(k), 4) for k in self.keys),
                     *(show(values.get(o), 4) for o in self.objectives),
                     *(show(held[i], 4) if held and i < len(held) else "—"
                       for i in range(len(self.objectives))), status]
            rows.append("| " + " | ".join(plain(c) for c in cells) + " |\n")
        return head + "".join(rows)

    def values(self, index: Any) -> dict[str, Any]:
        """The tuned values of Pareto point ``index`` (an integer among the folder's points).

        Raises
        ------
        SweepError
            If ``index`` is not one of the folder's points.
        """
        by = {p["index"]: p for p in self.points}
        if isinstance(index, bool) or not isinstance(index, int) or index not in by:
            raise SweepError(f"Pareto point {index!r} is not in tune '{self.name}'; points: "
                             + (", ".join(f"{i:02d}" for i in sorted(by)) or "none yet"))
        params = by[index]["params"]
        return {k: params[k] for k in self.keys if k in params}

    def params(self, index: Any) -> Params:
        """The preset of Pareto point ``index`` (``pareto/NN.toml``)."""
        self.values(index)
        return presets.load(str(self.folder / "pareto" / f"{index:02d}.toml"))


def _number(value: Any) -> float | None:
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    return float(value) if math.isfinite(value) else None


def _set(handle: Any, name: str, value: Any) -> None:
    """Set a widget property only when it changes (every assignment is sent to every
    browser)."""
    if getattr(handle, name) != value:
        setattr(handle, name, value)


def next_name(root: Path) -> str:
    """The first ``dashboard-N`` with neither a tune file nor a folder in ``root``."""
    n = 1
    while (root / f"{PREFIX}{n}.toml").exists() or (root / f"{PREFIX}{n}").exists():
        n += 1
    return f"{PREFIX}{n}"


class TuneView:
    """The Tune folder of the side panel (module docstring).

    Parameters
    ----------
    gui
        viser's ``server.gui``.
    catalog
        A tune folder to show at first (``clmpc serve --tune DIR``), or None.
    apply
        Sets values through the normal parameter path: ``apply(values, source)``
        (:meth:`Runner.set_params`); raises ParamError for a refused set.
    message
        Called as ``message(kind, text, client)`` ("info", "on_reset" or "refused").
    base
        The parameters a new tune starts from (the live run's accepted ones).
    root
        The folder new tunes go to (created when the first one starts).
    workers
        Default worker processes of a new tune (default: the cores but one, at least 1).
    expect
        Registers a value check for a widget (the dashboard's update guard), so that a
        browser cannot move the progress bar.
    """

    def __init__(self, gui: Any, catalog: TuneCatalog | None,
                 apply: Callable[[dict[str, Any], str], UpdateResult],
                 message: Callable[[str, str, Any], None], base: Callable[[], Params],
                 root: Path = DEFAULT_ROOT, workers: int | None = None,
                 expect: Callable[[Any, Callable[[Any], str | None]], None] | None = None
                 ) -> None:
        self.catalog = catalog
        self.root = Path(root)
        self._apply = apply
        self._message = message
        self._base = base
        self._lock = threading.RLock()
        self.job: TuneJob | None = None
        self.pending: Path | None = None          # a started tune's folder, before tune.json
        self.exit_status: int | None = None
        self.applied: int | None = None
        self._follower: threading.Thread | None = None
        self._closing = threading.Event()
        self._labels: dict[str, int] = {}
        self.keys = tunable_keys()
        cores = os.cpu_count() or 2
        self.max_workers = cores
        self.chosen: dict[str, tune_spec.Range] = {}
        with gui.add_folder("Tune", expand_by_default=catalog is not None):
            self.progress = gui.add_markdown("")
            self.bar = gui.add_progress_bar(0.0, animated=False)
            self.scatter = gui.add_uplot(
                self._arrays(([],) * (1 + len(KINDS))), self._series("objective 1"),
                title="Pareto front", scales={"x": {"time": False}},
                axes=({"label": "objective 1"}, {"label": "objective 2", "size": 50}),
                aspect=1.3)
            self.table = gui.add_markdown("", visible=False)
            self.choice = gui.add_dropdown("Pareto point", ("—",), visible=False,
                                           hint="a point of the Pareto front")
            self.apply_button = gui.add_button(
                "Apply", visible=False, hint="set the point's tuned values in the live run "
                "(live ones at the next step, the others on Reset); Revert sets them back")
            self.stop_button = gui.add_button("Stop", disabled=True,
                                              hint="stop the tune (every told trial is kept; "
                                              "Resume continues it)")
            self.resume_button = gui.add_button("Resume", visible=False,
                                                hint="continue the stopped tune")
            self.refresh_button = gui.add_button("Refresh", hint="read the tune folder again "
                                                 "(a tune running in another process)")
            with gui.add_folder("New tune", expand_by_default=catalog is None):
                self.key = gui.add_dropdown("Key", self.keys, initial_value="switch.eps_tol",
                                            hint="a key of the parameter spec to tune")
                self.low = gui.add_number("Low", 0.0, hint="the lower end of the key's range")
                self.high = gui.add_number("High", 1.0,
                                           hint="the upper end of the key's range")
                self.log = gui.add_checkbox("Log scale", False,
                                            hint="search the range on a log scale")
                self.add_key_button = gui.add_button("Add key",
                                                     hint="tune this key over this range")
                self.remove_key_button = gui.add_button("Remove key",
                                                        hint="do not tune this key")
                self.chosen_md = gui.add_markdown("")
                self.objective1 = gui.add_dropdown("Objective 1", OBJECTIVES,
                                                   initial_value="switch_times[0]",
                                                   hint="a metric of every run "
                                                   "(docs/contracts.md)")
                self.direction1 = gui.add_dropdown("Direction 1", DIRECTIONS)
                self.objective2 = gui.add_dropdown("Objective 2", (NONE, *OBJECTIVES),
                                                   initial_value="rms_cmd_post")
                self.direction2 = gui.add_dropdown("Direction 2", DIRECTIONS)
                self.aggregate = gui.add_dropdown("Over the runs", AGGREGATES,
                                                  hint="mean, worst, or cvar (the mean of the "
                                                  "worst 20 %) of a trial's runs")
                self.constraints = gui.add_text(
                    "Constraints", "; ".join(DEFAULT_CONSTRAINTS),
                    hint="METRIC <= NUMBER, >=, ==, or no_switch_back, switched, "
                    "not_diverged; separated by ;")
                self.trials = gui.add_number("Trials", 24, min=1, max=MAX_TRIALS, step=1)
                self.sampler = gui.add_dropdown("Sampler", SAMPLERS,
                                                hint="tpe (default), nsga2 or random")
                self.seeds = gui.add_number("Runs per trial", 2, min=1, max=MAX_SEEDS, step=1,
                                            hint="seeds 0 … N-1 of every trial")
                self.uncertainty = gui.add_number("W* ± %", 10.0, min=0.0, max=90.0, step=1.0,
                                                  hint="each run draws W* × U(1 − u, 1 + u)")
                self.duration = gui.add_number("Run length (s)", 30.0, min=1.0, max=3600.0,
                                               step=1.0, hint="sim.duration of the trials")
                self.workers = gui.add_number("Workers", max(1, cores - 1)
                                              if workers is None else workers, min=1,
                                              max=cores, step=1,
                                              hint="worker processes of the tune")
                self.start_button = gui.add_button("Start", hint="run this tune in the "
                                                   "background (the live run goes on)")
        if expect is not None:
            expect(self.bar, lambda _v: "the progress bar takes no value from a browser")
        self.key.on_update(lambda _e: self._show_range())
        self.add_key_button.on_click(lambda e: self.add_key(e.client))
        self.remove_key_button.on_click(lambda e: self.remove_key(e.client))
        self.apply_button.on_click(lambda e: self._apply_choice(e.client))
        self.refresh_button.on_click(lambda _e: self.refresh())
        self.start_button.on_click(lambda e: self.start(e.client))
        self.stop_button.on_click(lambda _e: self.stop())
        self.resume_button.on_click(lambda e: self.resume(e.client))
        self._show_range()
        for key, r in tune_spec.load(FIRST_TUNE).params.items():
            if key in self.keys:
                self.chosen[key] = r
        self._show_chosen()
        self.refresh()

    # ------------------------------------------------------------------ choosing
    def _show_range(self) -> None:
        """Put the chosen key's default range in Low / High / Log."""
        key = self.key.value
        if key not in self.keys:
            return
        r = self.chosen.get(key) or tune_spec.default_range(key)
        numeric = r.values is None
        for widget in (self.low, self.high, self.log):
            widget.visible = numeric
        if numeric:
            self.low.value, self.high.value, self.log.value = float(r.low or 0.0), \
                float(r.high or 0.0), bool(r.log)

    def add_key(self, client: Any = None) -> bool:
        """Tune the Key dropdown's key over Low … High (a boolean or choice: every value)."""
        key = self.key.value
        if key not in self.keys:
            self._message("refused", f"{str(key)[:80]!r} cannot be tuned", client)
            return False
        r = tune_spec.default_range(key)
        if r.values is None:
            table = {"low": self.low.value, "high": self.high.value, "log": self.log.value}
            if r.kind == "int":
                table = {k: int(v) if k != "log" and float(v).is_integer() else v
                         for k, v in table.items()}
            try:
                r = tune_spec.from_range(key, table)
            except SweepError as exc:
                self._message("refused", str(exc), client)
                return False
        with self._lock:
            self.chosen[key] = r
        self._show_chosen()
        return True

    def remove_key(self, client: Any = None) -> bool:
        """Do not tune the Key dropdown's key."""
        with self._lock:
            if self.chosen.pop(self.key.value, None) is None:
                self._message("refused", f"{self.key.value} is not among the keys to tune",
                              client)
                return False
        self._show_chosen()
        return True

    def _show_chosen(self) -> None:
        lines = [f"- {code(r.describe())}" for r in self.chosen.values()]
        self.chosen_md.content = ("**Keys to tune**\n\n" + "\n".join(lines)) if lines else \
            "**Keys to tune**: none yet (Key, then Add key)"

    def choices(self) -> Choices:
        """The choices of the New tune folder, checked (a bad one raises SweepError)."""
        objectives = [(self.objective1.value, self.direction1.value)]
        if self.objective2.value != NONE:
            objectives.append((self.objective2.value, self.direction2.value))
        for metric, direction in objectives:
            if metric not in OBJECTIVES or direction not in DIRECTIONS:
                raise SweepError(f"objective {metric!r} ({direction!r}) is not offered")
        if self.aggregate.value not in AGGREGATES or self.sampler.value not in SAMPLERS:
            raise SweepError("that aggregate or sampler is not offered")
        whole = {}
        for name, widget in (("trials", self.trials), ("runs per trial", self.seeds),
                             ("workers", self.workers)):
            value = widget.value
            if not float(value).is_integer():
                raise SweepError(f"{name} {show(value)}: expected a whole number")
            whole[name] = int(value)
        if not 1 <= whole["workers"] <= self.max_workers:
            raise SweepError(f"workers {whole['workers']}: allowed 1 … {self.max_workers}")
        base = self._base()
        duration = float(self.duration.value)
        with self._lock:
            params = dict(self.chosen)
        return Choices(params=params, objectives=tuple(objectives),
                       aggregate=self.aggregate.value,
                       constraints=split_constraints(self.constraints.value),
                       trials=whole["trials"], sampler=self.sampler.value,
                       seeds=whole["runs per trial"],
                       uncertainty=float(self.uncertainty.value) / 100.0,
                       duration=None if duration == base["sim.duration"] else duration)

    # ------------------------------------------------------------------ running
    @property
    def running(self) -> bool:
        job = self.job
        return job is not None and job.running

    def start(self, client: Any = None) -> Path | None:
        """Check the New tune choices, write the tune file and run it; its folder or None.

        Nothing is written for a refused choice (one message says why).
        """
        if not self.running:
            self._join_follower()
        with self._lock:
            if self.running:
                self._message("refused", "a tune is running: Stop it first", client)
                return None
            try:
                choices = self.choices()
                workers = int(self.workers.value)
                base_params = self._base()
                self.root.mkdir(parents=True, exist_ok=True)
                name = next_name(self.root)
                doc = compose(choices, name, f"{name}.base.toml",
                              f"started from the dashboard on preset '{base_params['name']}'")
                base_file = self.root / f"{name}.base.toml"
                tune_file = self.root / f"{name}.toml"
                base_file.write_text(presets.to_toml(base_params), encoding="utf-8")
                try:
                    tune_spec.from_document(doc, "new tune", self.root)
                    tune_file.write_text(to_toml(doc), encoding="utf-8")
                except BaseException:
                    base_file.unlink(missing_ok=True)
                    raise
            except (SweepError, ParamError, OSError) as exc:
                self._message("refused", f"tune not started: {exc}", client)
                return None
            out = self.root / name
            self._launch(tune_command(tune_file, out, workers), out, client,
                         f"tune '{name}' started: {choices.trials} trials on {workers} "
                         f"worker{'s' if workers != 1 else ''} ({tune_file})")
            return out

    def resume(self, client: Any = None) -> bool:
        """Continue the tune shown (a stopped one, or one opened unfinished)."""
        if not self.running:
            self._join_follower()
        with self._lock:
            catalog = self.catalog
            if self.running or catalog is None:
                self._message("refused", "no stopped tune to resume" if catalog is None
                              else "a tune is running", client)
                return False
            try:
                command = catalog.command()
            except SweepError as exc:
                self._message("refused", str(exc), client)
                return False
            self._launch(command, catalog.folder, client, f"tune '{catalog.name}' resumed")
            return True

    def _launch(self, command: list[str], out: Path, client: Any, text: str) -> None:
        try:
            job = TuneJob(command, out.parent / f"{out.name}.log")
        except OSError as exc:
            self._message("refused", f"tune not started: cannot run clmpc tune ({exc})", client)
            return
        self.exit_status = None
        self.pending = out
        self.job = job
        self.catalog = TuneCatalog(out) if (out / "tune.json").is_file() else None
        self._message("info", text, client)
        self._follower = threading.Thread(target=self._follow, args=(self.job,), daemon=True,
                                          name="clmpc-tune-follow")
        self._follower.start()
        self.refresh()

    def _follow(self, job: TuneJob) -> None:
        """Follow a running tune until it ends (its own thread)."""
        while True:
            status = job.wait(FOLLOW_S)
            self.refresh()
            if status is not None:
                break
            if self._closing.is_set():
                job.close()
        self.exit_status = status
        name = self.catalog.name if self.catalog is not None else (
            self.pending.name if self.pending else "?")
        if status == DONE:
            self._message("info", f"tune '{name}' finished: choose a Pareto point and Apply",
                          None)
        elif status == INTERRUPTED or job.stop_requested:
            self._message("info", f"tune '{name}' stopped; every told trial is kept (Resume "
                          "continues it)", None)
        else:
            why = job.last_error()
            self._message("refused", f"tune '{name}' ended with exit status {status}"
                          + (f": {why}" if why else ""), None)
        self.refresh()

    def stop(self) -> None:
        """Stop the running tune (SIGTERM; its process group is killed if it lingers)."""
        job = self.job
        if job is not None and job.running:
            job.stop()
            self.stop_button.disabled = True

    def close(self, timeout: float = 30.0) -> None:
        """Stop a running tune and wait for it (the dashboard is stopping)."""
        self._closing.set()
        job = self.job
        if job is not None and job.running:
            job.stop()
        self._join_follower(timeout)

    def wait(self, timeout: float = 30.0) -> bool:
        """Wait until no tune runs and the folder has been followed to its end; False if
        ``timeout`` seconds passed first."""
        follower = self._follower
        if follower is not None and follower is not threading.current_thread():
            follower.join(timeout)
            if follower.is_alive():
                return False
        return not self.running

    def _join_follower(self, timeout: float = 30.0) -> None:
        follower = self._follower
        if follower is not None and follower is not threading.current_thread():
            follower.join(timeout)
        self._follower = None

    # ------------------------------------------------------------------ showing
    def refresh(self) -> None:
        """Re-read the tune folder and redraw the progress, the front and (when the tune has
        finished) the table and the points."""
        with self._lock:
            if self.catalog is None and self.pending is not None and \
                    (self.pending / "tune.json").is_file():
                try:
                    self.catalog = TuneCatalog(self.pending)
                except SweepError:
                    self.catalog = None
            running = self.running
            catalog = self.catalog
            if catalog is None:
                _set(self.progress, "content",
                     f"**{plain(self.pending.name)}**: starting…" if running and self.pending
                     else "No tune yet: choose under **New tune**, then Start.")
                _set(self.bar, "value", 0.0)
                self._show_points(False)
                _set(self.stop_button, "disabled", not running)
                _set(self.resume_button, "visible", False)
                return
            catalog.refresh()
            data, xlabel, ylabel = catalog.chart()
            done = catalog.finished and not running
            text = catalog.progress()
            if running:
                stopping = self.job is not None and self.job.stop_requested
                target = catalog.target or 0
                text += (" · stopping…" if stopping else " · validating the Pareto points on "
                         "the held-out set…" if catalog.told >= target else " · running")
            elif not done:
                text += " · not finished (Resume continues it)"
            _set(self.progress, "content", text)
            _set(self.bar, "value", catalog.fraction())
            _set(self.bar, "animated", running)
            series = self._series(xlabel)
            if self.scatter.series != series:
                self.scatter.series = series
                self.scatter.axes = ({"label": xlabel}, {"label": ylabel, "size": 50})
            arrays = self._arrays(data)
            scales = self._scales(arrays)
            if self.scatter.scales != scales:
                self.scatter.scales = scales
            shown = self.scatter.data
            if len(shown) != len(arrays) or not all(
                    np.array_equal(a, b, equal_nan=True) for a, b in zip(shown, arrays,
                                                                         strict=True)):
                self.scatter.data = arrays            # only a change goes to the browsers
            _set(self.stop_button, "disabled", not running)
            _set(self.resume_button, "visible", not running and not done)
            self._show_points(done)

    def _show_points(self, done: bool) -> None:
        catalog = self.catalog
        if done and catalog is not None:
            _set(self.table, "content", catalog.markdown())
            self._labels = {catalog.label(p): p["index"] for p in catalog.points}
            options = tuple(self._labels) or ("—",)
            if tuple(self.choice.options) != options:
                self.choice.options = options
                self.choice.value = options[0]
        else:
            self._labels = {}
        for widget in (self.table, self.choice, self.apply_button):
            _set(widget, "visible", done)

    @staticmethod
    def _series(xlabel: str) -> tuple[dict[str, Any], ...]:
        return ({"label": xlabel}, *({"label": label, "stroke": colour, "width": 0,
                                      "points": {"show": True, "size": size, "fill": colour}}
                                     for label, colour, size in KINDS))

    @staticmethod
    def _scales(arrays: tuple[np.ndarray, ...]) -> dict[str, Any]:
        """Fixed x and y ranges around the points (5 % margin). uPlot would take its ranges
        from the data, but a series has NaN where a trial is of another kind (viser sends
        float arrays, so no null), which leaves an automatic range undefined and the chart
        empty."""
        def span(values: np.ndarray) -> list[float]:
            finite = values[np.isfinite(values)]
            if finite.size == 0:
                return [0.0, 1.0]
            lo, hi = float(finite.min()), float(finite.max())
            pad = 0.05 * (hi - lo) if hi > lo else max(abs(lo) * 0.05, 0.5)
            return [lo - pad, hi + pad]

        ys = np.concatenate(arrays[1:]) if len(arrays) > 1 else np.array([])
        return {"x": {"time": False, "auto": False, "range": span(arrays[0])},
                "y": {"auto": False, "range": span(ys)}}

    @staticmethod
    def _arrays(data: tuple[list[float], ...]) -> tuple[np.ndarray, ...]:
        xs = data[0] or [0.0]
        ys = [[math.nan if y is None else y for y in col] or [math.nan] for col in data[1:]]
        return (np.asarray(xs, float), *(np.asarray(col, float) for col in ys))

    # ------------------------------------------------------------------ applying
    def _apply_choice(self, client: Any) -> None:
        index = self._labels.get(self.choice.value)
        if index is None:
            self._message("refused", "no Pareto point to apply yet", client)
            return
        self.apply(index, client)

    def apply(self, index: Any, client: Any = None) -> dict[str, Any] | None:
        """Set Pareto point ``index``'s tuned values in the live run (normal parameter path);
        a point that is not the folder's, or values the run refuses, change nothing."""
        catalog = self.catalog
        if catalog is None or not catalog.finished:
            self._message("refused", "no finished tune to apply a point of", client)
            return None
        try:
            values = catalog.values(index)
            result = self._apply(values, SOURCE)
        except (SweepError, ParamError) as exc:
            self._message("refused", f"point not applied: {exc}", client)
            return None
        self.applied = int(index)
        text = f"tune '{catalog.name}': point {index:02d} applied (" + ", ".join(
            f"{k} = {show(v, 4)}" for k, v in values.items()) + ")"
        if result.on_reset:
            self._message("on_reset", text + f"; {', '.join(result.on_reset)} on Reset",
                          client)
        else:
            self._message("info", text, client)
        return values


def attach(dashboard: Any, tune: TuneCatalog | Path | str | None = None,
           root: Path = DEFAULT_ROOT, workers: int | None = None) -> TuneView:
    """Add the Tune folder to a running :class:`~clmpc_app.dashboard.app.Dashboard`
    (``tune``: a folder to show first, ``clmpc serve --tune DIR``)."""
    catalog = tune if isinstance(tune, TuneCatalog) or tune is None else TuneCatalog(tune)
    runner = dashboard.runner
    return TuneView(dashboard.server.gui, catalog, runner.set_params,
                    dashboard.panel.messages.show, lambda: runner.params, root=root,
                    workers=workers, expect=dashboard.guard.expect)
