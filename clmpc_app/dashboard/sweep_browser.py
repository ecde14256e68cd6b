"""The dashboard's **Sweep** folder (``clmpc serve --sweep DIR``): browse a sweep, replay a run.

:class:`SweepCatalog` reads a sweep folder (``results.parquet``, or the parts of an unfinished
sweep) and rebuilds any run's full parameter set from ``DIR/manifest.json``, exactly as
``clmpc run --from-sweep DIR:RUN`` does; it needs no GUI. :class:`SweepBrowser` shows it in
the side panel: the runs sorted by a metric (ascending or descending), the first
:data:`SHOWN` of them in a table and a dropdown, a run number box for any other, and a Load
button that hands the run's parameters to the simulation (a rebuild at t = 0, like a preset
load), where every control then tunes it live.

What a browser sends is checked here too: a run is loaded only if it is one of the sweep's
(an integer 0 … N − 1), and a sort key only if it is one of the offered columns.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from ..core.params import ParamError, Params
from ..core.text import show
from ..sweep.expand import params_of, run_spec
from ..sweep.spec import SweepError
from ..sweep.store import LEAD, read_results, sweep_of
from .safe_text import code, plain

#: Runs listed in the table and the dropdown.
SHOWN = 20
#: The sort key derived from ``switch_times``: the first switch to MPC, s.
T_SWITCH = "t_switch"
#: Metrics that measure the machine, not the run: not offered as sort keys.
TIMING = ("wall_s", "realtime_factor", "qp_us_p50", "qp_us_p99")


def _number(value: Any) -> float | None:
    if isinstance(value, bool):
        return float(value)
    if isinstance(value, int | float) and math.isfinite(value):
        return float(value)
    return None


def _show(value: Any) -> str:
    return show(value, digits=4)


class SweepCatalog:
    """The runs of one sweep folder, sortable, and the parameters of each.

    Raises
    ------
    SweepError
        If ``folder`` is not a sweep folder, or its manifest, a part file or
        ``results.parquet`` is damaged (``store.read_results``).
    """

    def __init__(self, folder: Path | str) -> None:
        self.folder = Path(folder)
        table, self.manifest, self.complete = read_results(self.folder)
        self.rows: list[dict[str, Any]] = table.to_pylist()
        for row in self.rows:
            times = row.get("switch_times")
            row[T_SWITCH] = times[0] if times else None
        self.sweep = sweep_of(self.manifest, self.folder)
        self.swept: tuple[str, ...] = tuple(self.manifest["swept"])
        self.sort_keys = self._sort_keys(table.column_names)

    @property
    def name(self) -> str:
        return str(self.manifest["name"])

    @property
    def n_runs(self) -> int:
        return int(self.manifest["runs"])

    def _sort_keys(self, columns: Sequence[str]) -> tuple[str, ...]:
        keys = ["run", T_SWITCH]
        for name in columns:
            if name in LEAD or name in TIMING or name in keys:
                continue
            if any(_number(r.get(name)) is not None for r in self.rows):
                keys.append(name)
        return tuple(keys)

    def order(self, key: str, descending: bool = False) -> list[dict[str, Any]]:
        """The rows sorted by ``key``; rows without a value (null, failed) come last."""
        if key not in self.sort_keys:
            raise ParamError(f"cannot sort by {key!r}; allowed: {', '.join(self.sort_keys)}")
        have = [r for r in self.rows if _number(r.get(key)) is not None]
        rest = [r for r in self.rows if _number(r.get(key)) is None]
        have.sort(key=lambda r: (_number(r[key]), r["run"]), reverse=descending)
        return have + rest

    def params(self, run: Any) -> Params:
        """The full parameter set of run ``run`` (an integer 0 … N − 1)."""
        if isinstance(run, bool) or not isinstance(run, int | float) or \
                not float(run).is_integer() or not 0 <= run < self.n_runs:
            raise SweepError(f"run {run!r} is not in sweep '{self.name}'; runs are 0 … "
                             f"{self.n_runs - 1}")
        return params_of(self.sweep, run_spec(self.sweep, int(run)))

    def label(self, row: dict[str, Any], key: str) -> str:
        """The dropdown text of a row: ``run 7 · ok · rms_cmd_post = 3.21``."""
        text = f"run {row['run']} · {row['status']}"
        return text if key == "run" else f"{text} · {key} = {_show(row.get(key))}"

    def markdown(self, rows: Sequence[dict[str, Any]], key: str) -> str:
        """A table of ``rows``: run, status, the swept values and the sort key. Every key and
        value is shown as plain text (:func:`~clmpc_app.dashboard.safe_text.plain`): they
        come from the sweep's files."""
        cols = ["run", "status", *self.swept, *([key] if key != "run" else [])]
        head = "| " + " | ".join(plain(c) for c in cols) + " |\n|" + "---|" * len(cols) + "\n"
        body = "".join("| " + " | ".join(plain(_show(r.get(c))) for c in cols) + " |\n"
                       for r in rows)
        return head + body


class SweepBrowser:
    """The Sweep folder of the side panel.

    Parameters
    ----------
    gui
        viser's ``server.gui``.
    catalog
        The sweep to show.
    load
        Called with a run's parameters and a reason text to replay it (e.g. ``Runner.load``).
    message
        Called as ``message(kind, text, client)`` for what happened ("info" or "refused").
    """

    def __init__(self, gui: Any, catalog: SweepCatalog,
                 load: Callable[[Params, str], None],
                 message: Callable[[str, str, Any], None]) -> None:
        self.catalog = catalog
        self._load = load
        self._message = message
        self.loaded: int | None = None
        done = "" if catalog.complete else f" (partial: {len(catalog.rows)} done)"
        with gui.add_folder("Sweep"):
            gui.add_markdown(f"**{plain(catalog.name)}**: {catalog.n_runs} runs{done}; "
                             "swept: " + ", ".join(code(k) for k in catalog.swept))
            self.sort = gui.add_dropdown("Sort by", catalog.sort_keys, initial_value="run",
                                         hint="metric (or run index) to order the runs by")
            self.descending = gui.add_checkbox("Descending", False)
            self.table = gui.add_markdown("")
            self.choice = gui.add_dropdown("Run", ("—",), hint="one of the listed runs")
            self.load_button = gui.add_button("Load run", hint="replay it from t = 0; every "
                                              "control then tunes it live")
            self.number = gui.add_number("Run #", 0, min=0, max=max(catalog.n_runs - 1, 0),
                                         step=1, hint="any run of the sweep by its index")
            self.load_number = gui.add_button("Load run #")
        self.sort.on_update(lambda _e: self.refresh())
        self.descending.on_update(lambda _e: self.refresh())
        self.load_button.on_click(lambda e: self._load_choice(e.client))
        self.load_number.on_click(lambda e: self.load_run(self.number.value, e.client))
        self._labels: dict[str, int] = {}
        self.refresh()

    def refresh(self) -> None:
        """Re-sort and redraw the table and the dropdown."""
        key = self.sort.value
        rows = self.catalog.order(key, bool(self.descending.value))[:SHOWN]
        self.table.content = self.catalog.markdown(rows, key)
        self._labels = {self.catalog.label(r, key): r["run"] for r in rows}
        options = tuple(self._labels) or ("—",)
        self.choice.options = options
        self.choice.value = options[0]

    def _load_choice(self, client: Any) -> None:
        run = self._labels.get(self.choice.value)
        if run is None:
            self._message("refused", "choose a listed run first", client)
            return
        self.load_run(run, client)

    def load_run(self, run: Any, client: Any = None) -> Params | None:
        """Replay run ``run`` of the sweep; a run that is not the sweep's is refused."""
        try:
            params = self.catalog.params(run)
        except ParamError as exc:
            self._message("refused", str(exc), client)
            return None
        self.loaded = int(run)
        self._load(params, f"sweep '{self.catalog.name}' run {int(run)} loaded")
        self._message("info", f"sweep '{self.catalog.name}': run {int(run)} loaded", client)
        return params


def attach(dashboard: Any, sweep: SweepCatalog | Path | str) -> SweepBrowser:
    """Add the Sweep folder to a running :class:`~clmpc_app.dashboard.app.Dashboard`."""
    catalog = sweep if isinstance(sweep, SweepCatalog) else SweepCatalog(sweep)
    return SweepBrowser(dashboard.server.gui, catalog,
                        lambda p, why: dashboard.runner.load(p, reason=why, source="sweep"),
                        dashboard.panel.messages.show)
