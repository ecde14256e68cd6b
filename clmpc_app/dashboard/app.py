"""The viser application: layout, the UI thread, and :func:`serve` (``clmpc serve``).

Threads: the :class:`~clmpc_app.runner.Runner` steps the simulation; viser's event loop and
thread pool run the GUI callbacks, which only issue runner commands; one UI thread of this
module pushes the status line and the charts (``plot_hz``) and the 3D scene (``scene_hz``,
independent of the charts) to the browsers, and turns events into notifications.
"""

from __future__ import annotations

import contextlib
import queue
import signal
import sys
import threading
import time
import traceback
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING

import viser

from ..core.params import Params
from ..core.plant_model import PlantModel
from ..core.records import Event, StepRecord
from ..core.text import printable
from ..runner import ComparedRecord, ParamsChanged, Rebuilt, Runner
from ..support.clock import MONOTONIC, Clock
from . import recorder_link, safe_text
from .commands import Commands
from .compare_view import ComparePanel, table_limits
from .controls import Controls
from .figures_button import FiguresButton
from .frames import MalformedFrames
from .glossary import GLOSSARY_FOLDER, glossary_markdown
from .guard import OriginPolicy, ServerGuards, UpdateGuard, parse_origin, start_server
from .history import COL, RunHistory
from .inspector_view import InspectorView
from .lesson_panel import LessonPanel, LessonPlayer, open_lesson_if_named
from .panel import Panel
from .plan_view import PlanTracker
from .plots import Charts
from .recorder_link import RecorderFactory, RunRecorder, flush_recorder, rerun_file_recorder
from .scene import Scene
from .session import Session
from .sweep_browser import SweepCatalog
from .sweep_browser import attach as attach_sweep
from .timeline import Timeline
from .tune_view import TuneCatalog
from .tune_view import attach as attach_tune

if TYPE_CHECKING:
    from ..config.lessons import Lesson
    from ..outputs.recording import Recorder

LOOPBACK = ("127.0.0.1", "localhost", "::1")
#: What the 3D view shows (under the charts).
SCENE_LEGEND = ("**3D view**: grey aircraft = the plant's roll angle φ · translucent blue ghost "
                "= the reference model's φ_rm · orange line across the roll dial (ticks every "
                "15°) = the commanded roll angle r · coloured ghosts = compared runs.")


def scene_legend(plant: PlantModel) -> str:
    """The 3D view's legend in the plant's words (:data:`SCENE_LEGEND` for the wing rock);
    a plugin's names are shown as plain text, never as markup."""
    s1 = plant.states[0]
    label, symbol = safe_text.plain(s1.label), safe_text.plain(s1.symbol)
    what = "grey aircraft (the plant has no 3D model of its own: the fighter turns by x₁)" \
        if plant.model3d is None else "grey aircraft" if plant.model3d.mesh == "fighter.obj" \
        else f"grey {safe_text.plain(plant.model3d.title)}"
    return (f"**3D view**: {what} = the plant's {label} {symbol} · translucent blue "
            f"ghost = the reference model's {symbol}_rm · orange line across the roll dial "
            f"(ticks every 15°) = the commanded {label} r · coloured ghosts = compared runs.")
TITLE = "clmpc · CL-MPC on wing rock"


class Dashboard:
    """A viser server showing and steering one :class:`Runner`, shared by every browser.

    Parameters
    ----------
    runner
        The simulation to show; the dashboard does not start or stop it.
    host, port
        Where to listen (viser takes the next free port if ``port`` is busy; see
        :attr:`port`).
    recorder, record_path
        A file recorder already writing ``record_path``, handed to the Record toggle; or
        only ``record_path``, the toggle's default file.
    record_dir
        The only folder the Record toggle writes to (default: the folder of
        ``record_path``, else ``recordings/`` in the current folder).
    recorder_factory
        Builds the Record toggle's file recorders (a rerun recording by default).
    allow_origins
        Web origins allowed besides the dashboard's own (``--allow-origin``; see
        :class:`~clmpc_app.dashboard.guard.OriginPolicy`).
    plot_hz
        Chart and status updates per second.
    scene_hz
        3D scene updates per second.
    slow_every
        The weight and learning charts update every ``slow_every``-th chart update.
    window_s, points
        Live chart window (simulated seconds) and about how many rows a chart gets.
    wait_for_browser
        Start playing when the first browser connects (``clmpc serve``); until then the run
        stays at t = 0 and the status says so.
    commit_clock
        The clock of the typed-value :class:`~clmpc_app.dashboard.commit.Settler`
        (:mod:`clmpc_app.support.clock`; a test passes a
        :class:`~clmpc_app.support.clock.FakeClock`).
    guards
        The connection guards to install (default: new ones; the classroom passes its
        token check in them, :mod:`.classroom`).
    lesson
        Show this lesson player instead of a new one (the students' page shows the
        teacher's; it is neither opened nor stopped here).
    """

    def __init__(self, runner: Runner, *, host: str = "127.0.0.1", port: int = 8080,
                 recorder: RunRecorder | None = None, record_path: Path | None = None,
                 record_dir: Path | None = None,
                 recorder_factory: RecorderFactory = rerun_file_recorder,
                 allow_origins: Iterable[str] = (),
                 plot_hz: float = 10.0, scene_hz: float = 30.0, slow_every: int = 4,
                 window_s: float = 20.0, points: int = 250,
                 wait_for_browser: bool = False, commit_clock: Clock = MONOTONIC,
                 guards: ServerGuards | None = None,
                 lesson: LessonPlayer | None = None) -> None:
        self.runner = runner
        self._shared_lesson = lesson
        self._commit_clock = commit_clock
        self.session = Session(runner)
        self.plot_hz, self.scene_hz, self.slow_every = plot_hz, scene_hz, slow_every
        self.origins = OriginPolicy(host, allow_origins)
        self.guards = guards if guards is not None else ServerGuards()
        self.frames: MalformedFrames = self.guards.frames
        self.server = server = start_server(self.origins, host=host, port=port, label=TITLE,
                                            guards=self.guards)
        refuse_share_requests(server)
        try:
            self.guard = UpdateGuard(server, self._refused_value)
            self._build(runner, recorder, record_path, record_dir, recorder_factory,
                        window_s, points)
            if wait_for_browser:
                self._wait_for_browser()
        except BaseException:
            server.stop()
            raise

    def _build(self, runner: Runner, recorder: RunRecorder | None, record_path: Path | None,
               record_dir: Path | None, recorder_factory: RecorderFactory, window_s: float,
               points: int) -> None:
        server = self.server
        gui = server.gui
        gui.configure_theme(show_share_button=False, show_logo=False, control_width="large",
                            brand_color=(28, 126, 214))
        gui.main_panel.dock_right()
        self.history = RunHistory()
        self.history.set_thresholds(runner.params)
        self.history.clear(runner.params)
        self._events: queue.SimpleQueue[Event] = queue.SimpleQueue()
        self._recorders: list[RunRecorder] = []
        self.panel = Panel(server, runner, self.session, self.attach_recorder, record_path,
                           record_dir, recorder_factory)
        self.lesson = self._shared_lesson or LessonPlayer(runner)
        # under the transport buttons: with a lesson open, the status line and Play stay
        # above the fold of a 768 px screen (issue 22, item 10)
        self.lesson_panel = LessonPanel(gui, self.lesson,
                                        order=self.panel.transport.speed.order + 0.01)
        self.figures = FiguresButton(gui, runner, self.panel.messages.show)
        self.compare = ComparePanel(gui, runner, self.panel.messages.show)
        self.controls = Controls(gui, runner, self.panel.messages.show, self.guard.expect,
                                 clock=self._commit_clock)
        charts_panel = gui.add_panel()
        plots_tab = charts_panel.add_tab("Plots")
        self.charts = Charts(gui, plots_tab, self.history, runner.params["controller"],
                             points=points, plant=runner.params.plant)
        with plots_tab:
            self.timeline = Timeline(gui, self.history, runner.pause,
                                     runner.params["sim.duration"])
            self.timeline.set_span(window_s)
            self.scene_legend = gui.add_markdown(scene_legend(runner.params.plant),
                                                 order=115.0)
        self.commands = Commands(gui, self.panel.transport, self.timeline, self.lesson)
        stack_tab = charts_panel.add_tab("Stack")
        with stack_tab:
            self.inspector = InspectorView(gui, runner.params, container=stack_tab)
            with gui.add_folder(GLOSSARY_FOLDER, expand_by_default=False):
                gui.add_markdown(glossary_markdown())
        charts_panel.dock_left()
        charts_panel.set_width(560)
        self.scene = Scene(server, runner.params.plant.model3d)
        self._compared_shown: tuple[str, ...] = ()
        self.plans = PlanTracker()
        with plots_tab:
            self.plan_line = gui.add_markdown("", order=105.0)
        self._plan_text = ""
        self._unsubscribe = (
            runner.records.subscribe(self._on_record),
            runner.compared_records.subscribe(self._on_compared),
            runner.notices.subscribe(self._events.put),
            runner.rebuilds.subscribe(self._on_rebuild),
            runner.param_changes.subscribe(self._on_params),
        )
        self._main = runner.params["controller"]
        self.waiting = False
        if self._shared_lesson is None:
            open_lesson_if_named(self.lesson, runner.params)
        self._new_run: Params | None = None
        self._initial: Params | None = None
        self._stop = threading.Event()
        self.ui_errors = 0
        self._ticks = 0
        self._thread = threading.Thread(target=self._ui_loop, name="clmpc-ui", daemon=True)
        self._thread.start()
        if recorder is not None and record_path is not None:
            self.panel.recording.adopt_recording(recorder, record_path)

    @property
    def port(self) -> int:
        return self.server.get_port()

    @property
    def url(self) -> str:
        host = self.server.get_host()
        host = f"[{host}]" if ":" in host else host
        return f"http://{host}:{self.port}/"

    def attach_recorder(self, recorder: RunRecorder) -> Callable[[], None]:
        """Feed ``recorder`` (a :mod:`clmpc_app.outputs.recording` recorder) from the run.

        It is flushed whenever the run pauses. Returns the function that detaches it.
        """
        detach_runner = recorder_link.attach(self.runner, recorder)
        self._recorders.append(recorder)

        def detach() -> None:
            detach_runner()
            if recorder in self._recorders:
                self._recorders.remove(recorder)

        return detach

    def stop(self) -> None:
        """Stop the UI thread, close a recording and stop the viser server (frees the port)."""
        self._stop.set()
        self._thread.join(5.0)
        for unsubscribe in self._unsubscribe:
            unsubscribe()
        self.controls.close()
        if self._shared_lesson is None:
            self.lesson.stop()
        self.figures.close()
        self.panel.recording.stop_recording()
        self.panel.close()     # the learning summary stops following the run
        self.session.close()   # session.base stops following loads
        self.server.stop()

    def _refused_value(self, client_id: int, handle: object, reason: str) -> None:
        """A value a browser sent was refused by the guard (viser's event loop)."""
        panel = getattr(self, "panel", None)
        if panel is None:
            return
        label = str(getattr(handle, "label", "") or "value")
        panel.messages.show("refused", f"refused: {label}: {reason}",
                           self.server.get_clients().get(client_id))

    # ------------------------------------------------------------------ runner callbacks
    def _on_record(self, rec: StepRecord) -> None:
        self.history.push(rec)
        self.plans.push(rec)
        self.inspector.push(rec)
        self.compare.table.push(self._main, rec)
        for event in rec.events:
            self._events.put(event)

    def _on_compared(self, message: ComparedRecord) -> None:
        self.history.push_compared(message.controller, message.record)
        self.compare.table.push(message.controller, message.record)

    def _on_rebuild(self, rebuilt: Rebuilt) -> None:
        params = rebuilt.params
        self.history.set_thresholds(params)
        self.history.clear(params)
        self.plans.clear()
        self.inspector.clear(params)
        self._main = params["controller"]
        self.compare.table.reset(self._main, self.runner.compared, table_limits(params))
        self._new_run = params  # the UI thread clears the events, 3D view and timeline

    def _on_params(self, change: ParamsChanged) -> None:
        params = change.params
        self.history.set_thresholds(params)
        self.inspector.set_params(params)
        if change.source != "dashboard":
            self.controls.sync(params)
        if change.source == "preset":
            self.panel.presets.sync_preset(params["name"])

    # ------------------------------------------------------------------ UI thread
    def _ui_loop(self) -> None:
        clock = time.monotonic
        next_plot = next_scene = clock()
        was_playing = False
        while not self._stop.is_set():
            try:
                self._drain_events()
                now = clock()
                if now >= next_scene:
                    next_scene = max(next_scene + 1.0 / self.scene_hz, now)
                    self._update_scene()
                if now >= next_plot:
                    next_plot = max(next_plot + 1.0 / self.plot_hz, now)
                    snap = self.runner.snapshot()
                    if was_playing and not snap.playing:
                        for recorder in tuple(self._recorders):
                            flush_recorder(recorder)
                    was_playing = snap.playing
                    self.panel.update(snap)
                    self.panel.recording.follow_recording()
                    self._show_compared(snap.controller, snap.compared)
                    self.compare.update()
                    view = self.timeline.update(snap.playing)
                    self._show_plan(view.live)
                    self.charts.update(view, self.slow_every)
                    self._ticks += 1
                    if self._ticks % self.slow_every == 0 or not snap.playing:
                        self.inspector.update()   # at the slow charts' rate
            except Exception as exc:  # keep the UI alive, but say so
                self.ui_errors += 1
                traceback.print_exc(file=sys.stderr)
                with contextlib.suppress(Exception):
                    self.panel.messages.show("error", f"dashboard fault: {exc}", None)
            self._stop.wait(max(0.0, min(next_plot, next_scene) - clock()))

    def _update_scene(self) -> None:
        """The 3D view: the newest sample, or the time the slider shows."""
        view = self.timeline.view
        if view.t_end is not None:
            row = self.history.row_at(view.t_end)
            if row is not None:
                self.scene.update(row[COL["phi"]], row[COL["phi_rm"]], row[COL["r"]])
                for ctrl in self._compared_shown:
                    self.scene.update_compared(ctrl, row[COL[f"phi.{ctrl}"]])
            return
        rec = self.history.latest
        if rec is None and self._initial is not None:
            phi0 = float(self._initial["sim.x0"][0])
            self.scene.update(phi0, phi0, 0.0)  # a new run: attitude x(0)
            for ctrl in self._compared_shown:
                self.scene.update_compared(ctrl, phi0)
            self._initial = None
        if rec is not None:
            self.scene.update(rec.phi, rec.phi_rm, rec.r)
            row = self.history.row_at(rec.t) if self._compared_shown else None
            if row is not None:
                for ctrl in self._compared_shown:
                    self.scene.update_compared(ctrl, row[COL[f"phi.{ctrl}"]])

    def _show_plan(self, live: bool) -> None:
        """The MPC's latest plan in the charts and its line (UI thread; none while the
        time slider looks back)."""
        plan = self.plans.latest() if live else None
        self.charts.set_plan(plan)
        text = plan.text() if plan is not None else ""
        if text != self._plan_text:
            self._plan_text = text
            self.plan_line.content = text

    def _show_compared(self, main: str, compared: tuple[str, ...]) -> None:
        """Charts, ghosts and checkboxes for the runs now in effect (UI thread)."""
        if compared == self._compared_shown and main == self.charts.main:
            return
        self._compared_shown = compared
        self.charts.set_compared(main, compared)
        self.scene.set_compared(compared)
        self.compare.sync(main, compared)

    def _wait_for_browser(self) -> None:
        """Start playing when the first browser connects (``clmpc serve``)."""
        self.waiting = True
        self.panel.status_view.set_waiting(True)

        def connected(client: viser.ClientHandle) -> None:
            if self.waiting:
                self.waiting = False
                self.panel.status_view.set_waiting(False)
                self.runner.play()
                print("clmpc dashboard: a browser connected, playing at 1×", flush=True)

        self.server.on_client_connect(connected)

    def _drain_events(self) -> None:
        new_run, self._new_run = self._new_run, None
        if new_run is not None:  # events, timeline and the 3D view are per run
            self.panel.event_log.clear_events()
            self.timeline.new_run(float(new_run["sim.duration"]))
            self.charts.set_plant(new_run.plant)
            self.scene.set_model(new_run.plant.model3d)
            self.scene_legend.content = scene_legend(new_run.plant)
            self.charts.new_run()
            self.compare.new_run(new_run["controller"], self.runner.compared, new_run)
            self._initial = new_run
        for _ in range(200):
            try:
                event = self._events.get_nowait()
            except queue.Empty:
                return
            if event.kind == "error" and event.text.startswith("refused by the simulation"):
                self.controls.sync(self.runner.params)  # the widgets show the values in use
            self.panel.event_log.on_event(event)


def refuse_share_requests(server: viser.ViserServer) -> None:
    """Make ``server`` ignore share-URL requests from its clients.

    Hiding the share button is not enough: viser answers a ``ShareUrlRequest`` message from
    any websocket client by opening a public tunnel through share.viser.studio (it looks up
    ``server.request_share_url`` when the message arrives). This replaces that method on the
    instance, so a crafted message is refused and nothing leaves the machine.
    """

    def refuse(verbose: bool = True) -> None:
        print("clmpc dashboard: refused a share-URL request (public tunnels are disabled)",
              file=sys.stderr)

    server.request_share_url = refuse  # type: ignore[method-assign]


def exposure_warning(host: str) -> str | None:
    """The warning printed when ``host`` is not a loopback address, else None."""
    if host in LOOPBACK:
        return None
    return (f"warning: listening on {host}: anyone who can reach this address can watch and "
            "steer the simulation (use --host 127.0.0.1 to keep it local)")


def serve(params: Params, *, host: str = "127.0.0.1", port: int = 8080,
          record: Path | None = None, rerun_port: int | None = None,
          paused: bool = False, allow_origins: Iterable[str] = (),
          sweep: SweepCatalog | None = None, lesson: Lesson | None = None,
          tune: TuneCatalog | None = None) -> int:
    """Run the dashboard until SIGINT or SIGTERM (``clmpc serve``).

    Parameters
    ----------
    params
        Parameters of the first simulation.
    host, port
        Where to listen; anything but a loopback address exposes the controls to the
        network, which is warned about.
    record
        Record the session to this .rrd file; its folder is the one the Record toggle
        writes to (else ``recordings/`` in the current folder).
    rerun_port
        Also serve a live rerun gRPC stream on this port.
    paused
        Start paused instead of playing at 1×.
    allow_origins
        Web origins allowed besides the dashboard's own (``--allow-origin``).
    sweep
        A sweep whose runs the Sweep folder lists and replays (``--sweep DIR``).
    tune
        A tune folder the Tune folder shows first (``--tune DIR``); without it the folder
        offers a new tune only.
    lesson
        The lesson to open in the Lesson panel (``clmpc serve LESSON``, also a file); a
        built-in or saved lesson named by ``params`` opens without it.

    Returns
    -------
    int
        Exit status: 0 after a clean stop, 2 for a bad origin or if a recording cannot
        start.
    """
    try:
        allow = [parse_origin(o) for o in allow_origins]
    except ValueError as exc:
        print(f"error: --allow-origin {exc}", file=sys.stderr)
        return 2
    warning = exposure_warning(host)
    if warning:
        print(warning, file=sys.stderr)
    try:
        opened = _open_recorders(record, rerun_port, params)
    except RuntimeError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    file_rec, live = opened
    runner = Runner(params, playing=False)
    try:
        dashboard = Dashboard(runner, host=host, port=port, recorder=file_rec,
                              record_path=record, allow_origins=allow,
                              wait_for_browser=not paused)
    except BaseException:
        _close(opened)
        raise
    if live is not None:
        dashboard.attach_recorder(live)
    if sweep is not None:  # clmpc serve --sweep DIR (docs/sweeps.md)
        attach_sweep(dashboard, sweep)
    tune_view = attach_tune(dashboard, tune)  # the Tune folder; --tune DIR (docs/tuning.md)
    if lesson is not None and dashboard.lesson.view.lesson != lesson:
        dashboard.lesson.open(lesson)
    with _until_signal() as stop:
        try:
            runner.start()
            state = "paused" if paused else "plays at 1× when the first browser connects"
            print(f"clmpc dashboard: {dashboard.url}  ({state}; Ctrl+C to stop)", flush=True)
            if live is not None:
                print(f"rerun live stream: {live.connect_hint}", flush=True)
            while not stop.wait(0.5):
                pass
        finally:
            tune_view.close()      # a tune started from the page stops with the dashboard
            runner.stop()
            dashboard.stop()
            _close((None, live))
    print("clmpc dashboard stopped", flush=True)
    failure = dashboard.panel.recording.failure
    if failure is not None:
        print(printable(f"error: --record: {failure}"), file=sys.stderr, flush=True)
        return 2
    return 0


def _open_recorders(record: Path | None, rerun_port: int | None,
                    params: Params) -> tuple[Recorder | None, Recorder | None]:
    """The file recorder and the live one that ``clmpc serve`` was asked for."""
    file_rec = _open_recorder(record, None, params) if record is not None else None
    try:
        live = _open_recorder(None, rerun_port, params) if rerun_port is not None else None
    except RuntimeError:
        _close((file_rec, None))
        raise
    return file_rec, live


def _close(recorders: tuple[Recorder | None, Recorder | None]) -> None:
    for rec in recorders:
        if rec is not None:
            rec.close()


@contextlib.contextmanager
def _until_signal() -> Iterator[threading.Event]:
    """An event set by SIGINT or SIGTERM while the block runs (handlers on the main thread)."""
    stop = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    previous = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, on_signal)
    try:
        yield stop
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def _open_recorder(path: Path | None, port: int | None, params: Params) -> Recorder:
    """A rerun recorder writing ``path`` or serving ``port``; RuntimeError, readable, if not."""
    what = f"record to {path}" if path is not None else f"serve the rerun stream on port {port}"
    try:
        from ..outputs.recording import Recorder

        if path is not None:
            return Recorder.to_file(path, params)
        return Recorder.serve_grpc(int(port or 0), params)
    except Exception as exc:
        raise RuntimeError(f"cannot {what}: {type(exc).__name__}: {exc}") from exc
