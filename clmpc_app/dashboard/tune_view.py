"""The dashboard's **Tune** folder (``clmpc serve --tune DIR``): a tune's Pareto points, one
applied.

:class:`TuneCatalog` reads a tune folder without Optuna: ``tune.json`` (what was tuned), the
trials told so far (counted in ``study.db`` with the standard library's sqlite3, so a tune
running in another process shows its progress on Refresh) and the Pareto points
(``pareto/NN.json`` and the presets ``pareto/NN.toml``). :class:`TuneView` shows it in the
side panel: a progress line, the trade-off table (robust set and held-out values, the failed
held-out constraints), a dropdown of the points and **Apply**, which loads the chosen
point's preset through the normal path (a rebuild at t = 0, like a preset load), where every
control then tunes it live. A point is applied only if it is one of the folder's. **Start**
runs (or resumes) the folder's own tune (``clmpc tune FILE --out DIR``, the file it was
started from) as a child process and the folder follows its progress; **Stop** sends it
SIGTERM (it stops resumable, exit 130).

The **Pareto front** chart plots the first two objectives of every trial told so far (from
``study.db``, refreshed while a started tune runs): the Pareto points, the dominated feasible
ones and the infeasible ones told apart.
"""

from __future__ import annotations

import json
import math
import signal
import sqlite3
import subprocess
import sys
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ..config import presets
from ..core.params import ParamError, Params
from ..core.text import show
from ..sweep.spec import SweepError
from ..tune.pareto import nondominated

#: A chart series: (label, colour, point size).
KINDS = (("Pareto", "#d62728", 9), ("dominated", "#1f77b4", 6), ("infeasible", "#7f7f7f", 5))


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
        normalized = self.manifest.get("normalized", {})
        self.objectives: tuple[str, ...] = tuple(normalized.get("objectives", {}))
        self.keys: tuple[str, ...] = tuple(normalized.get("params", {}))
        self.points: list[dict[str, Any]] = []
        self.told = 0
        self.refresh()

    @property
    def name(self) -> str:
        return str(self.manifest.get("name", self.folder.name))

    def refresh(self) -> None:
        """Re-read the trials told and the Pareto points."""
        self.told = self._count()
        points = []
        for path in sorted((self.folder / "pareto").glob("[0-9][0-9].json")):
            try:
                info = json.loads(path.read_text(encoding="utf-8"))
            except (OSError, ValueError):
                continue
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
        target = self.manifest.get("trials")
        of = f" of {target}" if target else ""
        return (f"**{self.name}**: {self.told}{of} trials told, {len(self.points)} Pareto "
                "points" + ("" if self.points else " (written when the tune ends)"))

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
            attrs.setdefault(int(number), {})[key] = json.loads(value)
        out = []
        for number in sorted(attrs):
            values = tuple(attrs[number].get("values") or ())
            cons = attrs[number].get("constraints") or [1.0]
            ok = all(v <= 0 for v in cons) and bool(values) and None not in values
            out.append((number, values, ok))
        return out

    def chart(self) -> tuple[tuple[list[float], ...], str, str]:
        """The Pareto chart's data (x sorted, one y per kind, None where not that kind) and
        the axis labels: the first two objectives (one objective: against the trial)."""
        points = self.told_points()
        two = len(self.objectives) >= 2
        minimize = [d.get("direction") != "maximize" for d in
                    self.manifest.get("normalized", {}).get("objectives", {}).values()]
        feas = [(n, v) for n, v, ok in points if ok]
        signed = [tuple(x if m else -x for x, m in zip(v, minimize, strict=False))
                  for _, v in feas]
        front = {feas[i][0] for i in nondominated(signed)}
        rows = []
        for n, v, ok in points:
            x = v[0] if two else float(n)
            y = v[1] if two else (v[0] if v else None)
            if x is None or y is None or abs(x) >= 1e5 or abs(y) >= 1e5:
                continue
            kind = 0 if n in front else (1 if ok else 2)
            rows.append((float(x), float(y), kind))
        rows.sort()
        xs = [r[0] for r in rows]
        ys = tuple([r[1] if r[2] == k else None for r in rows] for k in range(len(KINDS)))
        xlabel = self.objectives[0] if two else "trial"
        ylabel = self.objectives[1] if two else (self.objectives[0] if self.objectives else "")
        return (xs, *ys), xlabel, ylabel

    def command(self) -> list[str]:
        """The ``clmpc tune`` command that resumes this folder's tune."""
        source = self.manifest.get("source")
        if not source or not Path(source).is_file():
            raise SweepError(f"tune '{self.name}': its tune file {source!r} is not there any "
                             "more; run clmpc tune FILE --out DIR by hand")
        return [sys.executable, "-m", "clmpc_app", "tune", str(Path(source).resolve()),
                "--out", str(self.folder.resolve()), "--quiet"]

    def label(self, point: dict[str, Any]) -> str:
        values = point.get("values", {})
        text = ", ".join(f"{k} {show(values.get(k), 4)}" for k in self.objectives)
        return f"{point['index']:02d} · trial {point['trial']} · {text}"

    def markdown(self) -> str:
        """The trade-off table: every point on the robust and the held-out set."""
        cols = ["NN", *self.keys, *self.objectives,
                *(f"{o} (held-out)" for o in self.objectives), "held-out"]
        head = "| " + " | ".join(cols) + " |\n|" + "---|" * len(cols) + "\n"
        rows = []
        for p in self.points:
            held = p.get("holdout_values")
            failing = p.get("holdout_failing")
            status = "—" if failing is None else ("holds" if not failing else
                                                  "FAILS " + "; ".join(failing))
            cells = [f"{p['index']:02d}", *(show(p["params"].get(k), 4) for k in self.keys),
                     *(show(p["values"].get(o), 4) for o in self.objectives),
                     *(show(held[i], 4) if held else "—" for i in range(len(self.objectives))),
                     status]
            rows.append("| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |\n")
        return head + "".join(rows)

    def params(self, index: Any) -> Params:
        """The preset of Pareto point ``index`` (an integer among the folder's points)."""
        known = {p["index"] for p in self.points}
        if isinstance(index, bool) or not isinstance(index, int) or index not in known:
            raise SweepError(f"Pareto point {index!r} is not in tune '{self.name}'; points: "
                             + (", ".join(f"{i:02d}" for i in sorted(known)) or "none yet"))
        return presets.load(str(self.folder / "pareto" / f"{index:02d}.toml"))


class TuneView:
    """The Tune folder of the side panel.

    Parameters
    ----------
    gui
        viser's ``server.gui``.
    catalog
        The tune folder to show.
    load
        Called with a point's parameters and a reason text to apply it (``Runner.load``).
    message
        Called as ``message(kind, text, client)`` ("info" or "refused").
    """

    def __init__(self, gui: Any, catalog: TuneCatalog, load: Callable[[Params, str], None],
                 message: Callable[[str, str, Any], None]) -> None:
        self.catalog = catalog
        self._load = load
        self._message = message
        self.applied: int | None = None
        self._labels: dict[str, int] = {}
        with gui.add_folder("Tune"):
            self.progress = gui.add_markdown("")
            data, xlabel, ylabel = catalog.chart()
            self.scatter = gui.add_uplot(
                self._arrays(data),
                ({"label": xlabel}, *({"label": label, "stroke": colour, "width": 0,
                                        "points": {"show": True, "size": size,
                                                   "fill": colour}}
                                       for label, colour, size in KINDS)),
                title="Pareto front", scales={"x": {"time": False}},
                axes=({"label": xlabel}, {"label": ylabel, "size": 50}), aspect=1.3)
            self.table = gui.add_markdown("")
            self.choice = gui.add_dropdown("Pareto point", ("—",),
                                           hint="a point of the Pareto front")
            self.apply_button = gui.add_button("Apply", hint="load the point's preset from "
                                               "t = 0; every control then tunes it live")
            self.refresh_button = gui.add_button("Refresh", hint="read the folder again (a "
                                                 "tune running elsewhere)")
            self.start_button = gui.add_button("Start", hint="run or resume this tune in a "
                                               "child process")
            self.stop_button = gui.add_button("Stop", hint="stop the tune (resumable)",
                                              disabled=True)
        self.apply_button.on_click(lambda e: self._apply_choice(e.client))
        self.refresh_button.on_click(lambda _e: self.refresh())
        self.start_button.on_click(lambda e: self.start(e.client))
        self.stop_button.on_click(lambda _e: self.stop())
        self.process: subprocess.Popen[bytes] | None = None
        self.exit_status: int | None = None
        self.refresh()

    def refresh(self) -> None:
        """Re-read the folder and redraw."""
        self.catalog.refresh()
        self.progress.content = self.catalog.progress()
        self.scatter.data = self._arrays(self.catalog.chart()[0])
        self.table.content = self.catalog.markdown()
        self._labels = {self.catalog.label(p): p["index"] for p in self.catalog.points}
        options = tuple(self._labels) or ("—",)
        self.choice.options = options
        self.choice.value = options[0]

    @staticmethod
    def _arrays(data: tuple[list[float], ...]) -> tuple[np.ndarray, ...]:
        xs = data[0] or [0.0]
        ys = [[math.nan if y is None else y for y in col] or [math.nan] for col in data[1:]]
        return (np.asarray(xs, float), *(np.asarray(col, float) for col in ys))

    def start(self, client: Any = None, every: float = 1.0) -> bool:
        """Run the folder's tune as a child process; the folder refreshes while it runs."""
        if self.process is not None and self.process.poll() is None:
            self._message("refused", "the tune is already running", client)
            return False
        try:
            command = self.catalog.command()
        except ParamError as exc:
            self._message("refused", str(exc), client)
            return False
        self.exit_status = None
        self.process = subprocess.Popen(command, stdout=subprocess.DEVNULL,
                                        stderr=subprocess.DEVNULL)
        self.start_button.disabled = True
        self.stop_button.disabled = False
        self._message("info", f"tune '{self.catalog.name}' started", client)
        threading.Thread(target=self._follow, args=(self.process, every), daemon=True,
                         name="clmpc-tune-follow").start()
        return True

    def _follow(self, process: subprocess.Popen[bytes], every: float) -> None:
        while True:
            try:
                status = process.wait(timeout=every)
            except subprocess.TimeoutExpired:
                self.refresh()
                continue
            self.exit_status = status
            self.refresh()
            self.start_button.disabled = False
            self.stop_button.disabled = True
            done = {0: "finished", 130: "stopped (resumable: Start resumes it)"}
            self._message("info", f"tune '{self.catalog.name}' "
                          f"{done.get(status, f'ended with exit status {status}')}", None)
            return

    def stop(self) -> None:
        """Ask the running tune to stop (SIGTERM: it keeps every told trial)."""
        if self.process is not None and self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)

    def _apply_choice(self, client: Any) -> None:
        index = self._labels.get(self.choice.value)
        if index is None:
            self._message("refused", "no Pareto point to apply yet", client)
            return
        self.apply(index, client)

    def apply(self, index: Any, client: Any = None) -> Params | None:
        """Load Pareto point ``index``; one that is not the folder's is refused."""
        try:
            params = self.catalog.params(index)
        except ParamError as exc:
            self._message("refused", str(exc), client)
            return None
        self.applied = int(index)
        self._load(params, f"tune '{self.catalog.name}' point {index:02d} applied")
        self._message("info", f"tune '{self.catalog.name}': point {index:02d} applied", client)
        return params


def attach(dashboard: Any, tune: TuneCatalog | Path | str) -> TuneView:
    """Add the Tune folder to a running :class:`~clmpc_app.dashboard.app.Dashboard`."""
    catalog = tune if isinstance(tune, TuneCatalog) else TuneCatalog(tune)
    return TuneView(dashboard.server.gui, catalog,
                    lambda p, why: dashboard.runner.load(p, reason=why, source="tune"),
                    dashboard.panel.messages.show)
