"""The dashboard's **Figures** button: the paper's Figs. 2–5 of the current run, downloaded.

:class:`RunCollector` keeps every sample of the current run (from t = 0; a Reset or preset
load starts a new one), subscribed to the runner's ``records`` and ``rebuilds`` topics.
The button draws the four figures and ``index.html`` with :mod:`clmpc_app.analysis.figures` (the
same code as ``clmpc figures``) and hands the browser that clicked one zip file,
``figures-PRESET-tSECONDS.zip`` (docs/figures.md).
"""

from __future__ import annotations

import re
import threading
from collections.abc import Callable
from typing import Any

import viser

from ..analysis import compare, figures
from ..core.records import Event, StepRecord, Trace
from ..runner import ComparedRecord, Rebuilt, Runner

#: Samples kept for the figures (3600 s at Δt = 0.01 s; about 87 MB); later ones are dropped.
MAX_SAMPLES = 360_001


class RunCollector:
    """Every record of the current run, for figures.

    Parameters
    ----------
    runner
        Publishes the records (on its simulation thread) and the rebuilds.
    max_samples
        Samples kept per run; the rest are counted in :attr:`dropped`.
    """

    def __init__(self, runner: Runner, max_samples: int = MAX_SAMPLES) -> None:
        self.runner = runner
        self.max_samples = max_samples
        self._lock = threading.Lock()
        self._trace = Trace(chunk_rows=1024)
        self._compared: dict[str, Trace] = {}
        self.dropped = 0
        self._unsubscribe = (runner.records.subscribe(self._on_record),
                             runner.compared_records.subscribe(self._on_compared),
                             runner.rebuilds.subscribe(self._on_rebuild))

    def _on_record(self, rec: StepRecord) -> None:
        with self._lock:
            if len(self._trace) >= self.max_samples:
                self.dropped += 1
                return
            self._trace.append(rec)

    def _on_compared(self, message: ComparedRecord) -> None:
        """A sample of a compared run (issue 22, item 12: the figures draw them too)."""
        with self._lock:
            trace = self._compared.setdefault(message.controller, Trace(chunk_rows=1024))
            if len(trace) < self.max_samples:
                trace.append(message.record)

    def _on_rebuild(self, _rebuilt: Rebuilt) -> None:
        with self._lock:
            self._trace = Trace(chunk_rows=1024)
            self._compared = {}
            self.dropped = 0

    def snapshot(self) -> tuple[dict[str, Any], list[Event]]:
        """The columns and events collected so far (copies safe to use on any thread)."""
        with self._lock:
            cols = self._trace.columns()
            return dict(cols), list(self._trace.events)

    def compared(self, controllers: tuple[str, ...]) -> dict[str, tuple[dict[str, Any],
                                                                   list[Event]]]:
        """The columns and events of each of ``controllers``' compared runs that has samples
        (a comparison restarts every run at t = 0: they cover the main run's times)."""
        with self._lock:
            return {c: (dict(self._compared[c].columns()), list(self._compared[c].events))
                    for c in controllers if c in self._compared and len(self._compared[c])}

    def close(self) -> None:
        for unsubscribe in self._unsubscribe:
            unsubscribe()


def download_name(preset: str, t: float) -> str:
    """``figures-PRESET-tSECONDS.zip`` with a file-system-safe preset name."""
    safe = re.sub(r"[^A-Za-z0-9_-]+", "_", preset)[:64] or "run"
    return f"figures-{safe}-t{t:.0f}s.zip"


def current_figures(collector: RunCollector) -> tuple[str, bytes] | None:
    """The zip of the current run's figures and its file name; None before the first sample."""
    cols, events = collector.snapshot()
    if not len(cols.get("t", ())):
        return None
    params = collector.runner.sim_params
    t_end = float(cols["t"][-1])
    run = figures.from_columns(cols, params, params["name"], params["controller"], events)
    others = []
    for ctrl, (c_cols, c_events) in collector.compared(collector.runner.compared).items():
        others.append(figures.from_columns(c_cols, compare.variant(params, ctrl), ctrl, ctrl,
                                           c_events))
    note = f"The dashboard's run from t = 0 to t = {t_end:.2f} s."
    if others:
        note += f" Compared: {', '.join(o.label for o in others)}."
    if collector.dropped:
        note += f" Only the first {collector.max_samples:,} samples are drawn."
    name = download_name(params["name"], t_end)
    return name, figures.zip_bytes(figures.render(run, others, note), name[:-len(".zip")])


class FiguresButton:
    """The **Figures** button in the current GUI container.

    Parameters
    ----------
    gui
        Where to add the button.
    runner
        The run whose figures are drawn.
    show_message
        ``show_message(kind, text, client)`` of the side panel, for what went wrong.
    order
        viser display order of the button (None: after what is already there).
    """

    def __init__(self, gui: viser.GuiApi, runner: Runner,
                 show_message: Callable[[str, str, Any], None] | None = None,
                 order: float | None = None) -> None:
        self.collector = RunCollector(runner)
        self._show = show_message
        self._busy = threading.Lock()
        self.button = gui.add_button(
            "Figures", order=order, icon=viser.Icon.DOWNLOAD,
            hint="Draw Figs. 2-5 of the paper for the current run (from t = 0 to now) and "
                 "download them with index.html as one zip.")
        self.button.on_click(lambda event: self.send(event.client))

    def send(self, client: viser.ClientHandle | None) -> str | None:
        """Draw the figures and send them to ``client``; return the file name (None if not)."""
        if not self._busy.acquire(blocking=False):
            self._say("refused", "the figures are being drawn; wait a moment", client)
            return None
        try:
            made = current_figures(self.collector)
            if made is None:
                self._say("refused", "no samples yet: play the run first", client)
                return None
            name, data = made
            if client is not None:
                client.send_file_download(name, data, save_immediately=True)
            self._say("info", f"figures sent: {name}", client)
            return name
        finally:
            self._busy.release()

    def _say(self, kind: str, text: str, client: Any) -> None:
        if self._show is not None:
            self._show(kind, text, client)

    def close(self) -> None:
        self.collector.close()
