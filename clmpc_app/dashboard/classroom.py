"""Classroom mode (``clmpc serve --classroom``): one teacher drives, every student follows.

Three kinds of viser server, each with its own secret (:mod:`.tokens`) and each a whole
:class:`~clmpc_app.dashboard.app.Dashboard`:

- **the teacher's** (``--port``): the dashboard as always, on the teacher's
  :class:`~clmpc_app.runner.Runner`, plus a Class folder with the number of students connected
  and of private runs, and "Lock students to my run" (no new private run while ticked);
- **the students'** (``--port`` + 1): a second dashboard on the *same* runner, so every
  student sees the teacher's run live (status, plots, 3D view, learning summary, the teacher's
  Lesson panel, events). Every control on it is disabled on the page and refused on the
  server (:meth:`Classroom.student_gate`, one log line each), whatever a client sends; only
  "My own run" is taken. It takes only widget values and the camera from its clients.
- **a private run** per student who presses "My own run" (from ``--port`` + 2 on): a dashboard
  on a new runner that starts from the teacher's state at that sample
  (:meth:`~clmpc_app.runner.Runner.fork`: t, x, W, stack, supervisor mode, parameters). Its
  student tunes it freely, except that nothing there writes a file (Record, the recording
  file, Save preset are refused). It pauses when its last browser leaves, and is freed after
  ``private_timeout_s`` without one. At most ``max_private`` exist; a student over the limit,
  or while the class is locked, is told so.

Why separate servers rather than roles on one: viser sends its shared GUI to every client of a
server, so a page whose controls are disabled for some clients only would have to patch every
message; one server per role keeps each page whole, and the roles are the servers' tokens.
"""

from __future__ import annotations

import contextlib
import os
import sys
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import viser

from ..config.lessons import Lesson
from ..core.closed_loop import Simulation
from ..core.params import Params
from ..runner import ParamsChanged, Runner
from ..support.signals import SignalCatcher
from .app import Dashboard
from .guard import ServerGuards
from .inbound import RefusedMessages
from .lesson_panel import LessonPlayer
from .tokens import AccessCheck, ClassTokens, TokenFileError, link, load_or_create, new_token

#: The only message types the students' page may send (no form submits: nothing to type).
STUDENT_MESSAGES = frozenset({"GuiUpdateMessage", "ViewerCameraMessage"})
#: The students' Class line while they may fork.
FOLLOWING = ("You are following the teacher's run. **My own run** starts a copy of it at this "
             "moment that only you steer.")
#: Seconds a private run without a browser is kept (paused) before it is freed.
PRIVATE_TIMEOUT_S = 300.0
#: How often the class line is refreshed and idle private runs are looked at (seconds).
TICK_S = 0.5
#: Kinds of refusal (where, which widget) logged on their first occurrence.
_MAX_KINDS = 500
#: What one private run costs (measured by bench/bench_classroom.py on the 2-core machine).
PRIVATE_COST = ("one costs about 11 MB and 4 threads; a class of 30 with 10 private runs "
                "took 0.8 of a core")


def default_max_private() -> int:
    """Private runs allowed by default: 4 per core beyond the one the teacher's run uses."""
    return max(1, 4 * max(1, (os.cpu_count() or 1) - 1))


@dataclass
class PrivateRun:
    """One student's own run: its runner, its dashboard and when it was last watched."""

    number: int
    runner: Runner
    dashboard: Dashboard
    access: AccessCheck
    forked_at: float
    owner: int
    idle_since: float | None = None
    watched: bool = False

    @property
    def url(self) -> str:
        return link(self.dashboard.url, self.access.token)


@dataclass
class _Counter:
    """A thread-safe count of refusals with one log line for the first of each kind (then
    every 100th), so a flood cannot fill the log."""

    log: Callable[[str], None]
    count: int = 0
    _kinds: set[str] = field(default_factory=set)
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def note(self, kind: str, line: str) -> None:
        with self._lock:
            self.count += 1
            count = self.count
            first = kind not in self._kinds and len(self._kinds) < _MAX_KINDS
            if first:
                self._kinds.add(kind)
        if first or count % 100 == 0:
            self.log(f"{line}; {count} refused so far")


class Classroom:
    """The teacher's and the students' servers on one runner, and the private runs.

    Parameters
    ----------
    runner
        The teacher's run (started and stopped by the caller).
    tokens
        The teacher's and the students' secrets.
    host, port
        Where to listen: the teacher on ``port``, the students on ``port + 1`` (or the next
        free one), private runs from ``port + 2`` on.
    max_private
        Most private runs at once (default :func:`default_max_private`).
    private_timeout_s
        A private run without a browser for this long is freed.
    wait_for_browser
        The teacher's run plays when the teacher's first browser connects.
    allow_origins
        Web origins every server of the class accepts besides its own (``--allow-origin``;
        a wildcard ``--host`` adds the machine's address on the network).
    record_path
        The teacher's Record toggle's default file (students never record).
    log
        Where refusals and notices are written (stderr by default; never a token).
    dash_kw
        More arguments for each :class:`Dashboard` (``plot_hz`` …).
    """

    def __init__(self, runner: Runner, tokens: ClassTokens, *, host: str = "127.0.0.1",
                 port: int = 8080, max_private: int | None = None,
                 private_timeout_s: float = PRIVATE_TIMEOUT_S, wait_for_browser: bool = False,
                 allow_origins: Iterable[str] = (), record_path: Path | None = None,
                 log: Callable[[str], None] | None = None, **dash_kw: Any) -> None:
        self.runner = runner
        self.tokens = tokens
        self.host = host
        self.max_private = default_max_private() if max_private is None else int(max_private)
        self.private_timeout_s = float(private_timeout_s)
        self.log = log or (lambda line: print(line, file=sys.stderr, flush=True))
        self._dash_kw = dash_kw
        self._origins = tuple(allow_origins)
        self._lock = threading.RLock()
        self.private: dict[int, PrivateRun] = {}      # by the owner's client id
        self._numbers = 0
        self.locked = False
        self.refused = _Counter(self.log)
        base = f"clmpc_{port}"
        self.teacher_access = AccessCheck(tokens.teacher, f"{base}_teacher", "teacher", self.log)
        self.student_access = AccessCheck(tokens.student, f"{base}_student", "student", self.log)
        self.teacher = Dashboard(
            runner, host=host, port=port, allow_origins=self._origins,
            record_path=record_path, wait_for_browser=wait_for_browser,
            guards=ServerGuards(access=self.teacher_access), **dash_kw)
        try:
            self.students = Dashboard(
                runner, host=host, port=self.teacher.port + 1, allow_origins=self._origins,
                lesson=self.teacher.lesson,
                guards=ServerGuards(access=self.student_access, allowed=STUDENT_MESSAGES,
                                    messages=RefusedMessages(allowed=STUDENT_MESSAGES)),
                **dash_kw)
        except BaseException:
            self.teacher.stop()
            raise
        self._cookie_base = base
        self._build_teacher_folder()
        self._build_student_folder()
        self.students.guard.gate = self.student_gate
        self.students.guard.on_refused = self._tell_student
        self._unfollow = runner.param_changes.subscribe(self._follow_params)
        self._mirror_controls()
        self.disable_student_controls()
        self.students.commands.close()      # the students' page has no keyboard commands
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="clmpc-classroom", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ addresses
    @property
    def teacher_link(self) -> str:
        return link(self.teacher.url, self.tokens.teacher)

    @property
    def student_link(self) -> str:
        return link(self.students.url, self.tokens.student)

    def students_connected(self) -> int:
        """Browsers on the students' page now."""
        return len(self.students.server.get_clients())

    # ------------------------------------------------------------------ the pages
    def _build_teacher_folder(self) -> None:
        gui = self.teacher.server.gui
        with gui.add_folder("Class", order=-100.0):
            self.class_line = gui.add_markdown(self._class_text())
            self.lock = gui.add_checkbox(
                "Lock students to my run", initial_value=False,
                hint="While ticked no student can start a private run (existing ones go on).")
        self.lock.on_update(lambda _e: self._set_locked(bool(self.lock.value)))

    def _set_locked(self, locked: bool) -> None:
        self.locked = locked
        self.log(f"clmpc classroom: students {'locked to' if locked else 'free to leave'} "
                 "the teacher's run")

    def _class_text(self) -> str:
        n = self.students_connected() if hasattr(self, "students") else 0
        with self._lock:
            runs = len(self.private)
        lock = " · locked to your run" if self.locked else ""
        return (f"**Class**: {n} student{'s' if n != 1 else ''} connected · {runs} of "
                f"{self.max_private} private runs{lock}")

    def _build_student_folder(self) -> None:
        gui = self.students.server.gui
        self.student_folder = gui.add_folder("Class", order=-100.0)
        with self.student_folder:
            self.student_line = gui.add_markdown(FOLLOWING)
            self.fork_button = gui.add_button("My own run", icon=viser.Icon.GIT_FORK)
        self.fork_button.on_click(lambda event: self._on_fork(event.client))
        self._student_allowed = {self.fork_button._impl.uuid}
        self._links: dict[int, Any] = {}

    def disable_student_controls(self) -> int:
        """Disable every input of the students' page except "My own run"; how many changed.

        Run at start (so a new page's replay has them disabled) and on every tick (the
        dashboard enables some buttons as the run goes, e.g. the lesson's Next). A button
        group, which viser cannot disable, is hidden instead.
        """
        changed = 0
        handles = tuple(self.students.server.gui._gui_input_handle_from_uuid.values())
        for handle in handles:
            if handle._impl.uuid in self._student_allowed:
                continue
            if isinstance(handle, viser.GuiButtonGroupHandle):  # viser cannot disable one
                if handle.visible:
                    handle.visible = False
                    changed += 1
            elif not handle.disabled:
                handle.disabled = True
                changed += 1
        return changed

    def student_gate(self, client_id: int, handle: Any) -> str | None:
        """Why a student may not change ``handle`` (every widget but "My own run")."""
        if handle._impl.uuid in self._student_allowed:
            return None
        label = str(getattr(handle, "label", "") or "a widget")
        self.refused.note(f"student|{handle._impl.uuid}|{client_id}",
                          f"clmpc classroom: refused {label!r} from student client "
                          f"{client_id}: students cannot change the teacher's run")
        return "students cannot change the teacher's run (press My own run to steer a copy)"

    def _tell_student(self, client_id: int, handle: Any, reason: str) -> None:
        """A student's refused value: told to that student only (the shared message line of
        the students' page stays the teacher's run's)."""
        client = self.students.server.get_clients().get(client_id)
        if client is not None:
            label = str(getattr(handle, "label", "") or "value")
            client.add_notification("Value refused", f"refused: {label}: {reason}",
                                    auto_close_seconds=8.0, color="red")

    def _follow_params(self, change: ParamsChanged) -> None:
        """The students' widgets show the teacher's values (their own dashboard skips
        changes made on a dashboard, which would be its own elsewhere)."""
        if change.source == "dashboard":
            self.students.controls.sync(change.params)

    def _mirror_controls(self) -> None:
        """A parameter widget the teacher moves moves on the students' page at once (before
        it settles and applies: the students watch the slider move). The students' widgets
        ignore values set by the server, so nothing is applied twice."""
        mine = self.students.controls.controls
        for key, control in self.teacher.controls.controls.items():
            twin = mine.get(key)
            if twin is None or len(twin.handles) != len(control.handles):
                continue
            for handle, copy in zip(control.handles, twin.handles, strict=True):
                handle.on_update(lambda event, copy=copy: self._copy_value(event, copy))

    @staticmethod
    def _copy_value(event: viser.GuiEvent, copy: Any) -> None:
        with contextlib.suppress(Exception):   # a value the copy cannot take: sync fixes it
            copy.value = event.target.value

    # ------------------------------------------------------------------ private runs
    def _on_fork(self, client: viser.ClientHandle | None) -> None:
        if client is None:
            return
        result = self.fork(client.client_id)
        if isinstance(result, str):
            client.add_notification("No private run", result, auto_close_seconds=8.0,
                                    color="orange")
            return
        old = self._links.pop(client.client_id, None)
        if old is not None:
            old.remove()
        with self.student_folder:
            self._links[client.client_id] = client.gui.add_markdown(
                f"**Your own run is ready** (from t = {result.forked_at:.2f} s): "
                f"[open it]({result.url}). Its page has a link back to the teacher.")
        client.add_notification("Your own run is ready", "Open it with the link in the "
                                "Class folder.", auto_close_seconds=8.0, color="green")

    def fork(self, owner: int) -> PrivateRun | str:
        """Start (or return) ``owner``'s private run from the teacher's state now; the
        reason as a string if it cannot be (locked, over the limit)."""
        with self._lock:
            if owner in self.private:
                return self.private[owner]
            if self.locked:
                return "The teacher has locked the class to their run."
            if len(self.private) >= self.max_private:
                return (f"All {self.max_private} private runs are in use; follow the teacher "
                        "for now.")
            self._numbers += 1
            number = self._numbers
            sim = self.runner.fork()
            first = [sim]

            def simulation(params: Any) -> Any:
                if first:
                    return first.pop()
                return Simulation(params)

            private = Runner(sim.params, playing=False, simulation=simulation)
            access = AccessCheck(new_token(), f"{self._cookie_base}_run{number}",
                                 f"private run {number}", self.log)
            lesson = LessonPlayer(private)   # not opened: a lesson would restart at t = 0
            used = {r.dashboard.port for r in self.private.values()}
            port = self.students.port + 1    # the lowest port no private run holds
            while port in used:
                port += 1
            try:
                dash = Dashboard(
                    private, host=self.host, port=port, wait_for_browser=True,
                    allow_origins=self._origins, lesson=lesson,
                    guards=ServerGuards(access=access), **self._dash_kw)
            except BaseException:
                lesson.stop()
                private.stop()
                raise
            dash.guard.gate = self._private_gate(dash)
            gui = dash.server.gui
            with gui.add_folder("Class", order=-100.0):
                gui.add_markdown(f"**Your own run**, forked from the teacher's at "
                                 f"t = {sim.t:.2f} s: only you steer it. "
                                 f"[Follow the teacher]({self.students.url})")
            private.start()
            run = PrivateRun(number, private, dash, access, float(sim.t), owner,
                             idle_since=time.monotonic())
            self.private[owner] = run
        self.log(f"clmpc classroom: private run {number} for student client {owner} "
                 f"from t = {sim.t:.2f} s ({len(self.private)} of {self.max_private})")
        return run

    def _private_gate(self, dash: Dashboard) -> Callable[[int, Any], str | None]:
        """A private run refuses what writes files: Record, its file, Save preset."""
        panel = dash.panel
        blocked = {h._impl.uuid for h in (panel.recording.record, panel.recording.record_file,
                                          panel.presets.save, panel.presets.save_name,
                                          panel.presets.overwrite)}
        for handle in (panel.recording.record, panel.recording.record_file, panel.presets.save,
                       panel.presets.save_name, panel.presets.overwrite):
            handle.disabled = True

        def gate(client_id: int, handle: Any) -> str | None:
            if handle._impl.uuid not in blocked:
                return None
            label = str(getattr(handle, "label", "") or "a widget")
            self.refused.note(f"private|{handle._impl.uuid}|{client_id}",
                              f"clmpc classroom: refused {label!r} in a private run: "
                              "students write no files")
            return "a private run writes no files (no recording, no saved preset)"

        return gate

    def free(self, owner: int) -> bool:
        """Stop and forget ``owner``'s private run; False if there is none."""
        with self._lock:
            run = self.private.pop(owner, None)
            link_md = self._links.pop(owner, None)
        if link_md is not None and owner in self.students.server.get_clients():
            with contextlib.suppress(Exception):  # the student's page is just leaving
                link_md.remove()
        if run is None:
            return False
        run.runner.stop()
        run.dashboard.stop()
        run.dashboard.lesson.stop()
        self.log(f"clmpc classroom: private run {run.number} freed")
        return True

    def _watch_private(self, now: float) -> None:
        """Pause a private run whose browsers left; free one left alone for the timeout."""
        with self._lock:
            runs = tuple(self.private.values())
        for run in runs:
            watched = len(run.dashboard.server.get_clients()) > 0
            if watched:
                run.idle_since = None
                run.watched = True
                continue
            if run.idle_since is None:
                run.idle_since = now
                run.runner.pause()
            elif now - run.idle_since >= self.private_timeout_s:
                self.free(run.owner)

    # ------------------------------------------------------------------ the loop
    def _student_text(self) -> tuple[str, bool]:
        """The students' Class line, and whether "My own run" is enabled (not while locked;
        when every private run is in use it stays enabled: the one page holding a run gets
        its link back, the others are told)."""
        with self._lock:
            full = len(self.private) >= self.max_private
        if self.locked:
            return ("You are following the teacher's run. The teacher has **locked** the "
                    "class to it for now.", False)
        if full:
            return (f"You are following the teacher's run. All {self.max_private} private "
                    "runs are in use for now.", True)
        return (FOLLOWING, True)

    def _loop(self) -> None:
        shown = ""
        while not self._stop.wait(TICK_S):
            try:
                self.disable_student_controls()
                self._watch_private(time.monotonic())
                text = self._class_text()
                if text != shown:
                    shown = text
                    self.class_line.content = text
                line, can_fork = self._student_text()
                if self.student_line.content != line:
                    self.student_line.content = line
                if self.fork_button.disabled == can_fork:   # a page holding a run keeps
                    self.fork_button.disabled = not can_fork  # its link in the folder
            except Exception as exc:  # keep the class going, but say so
                self.log(f"clmpc classroom: fault: {type(exc).__name__}: {exc}")

    def stop(self) -> None:
        """Free the private runs and stop both servers (the teacher's runner is the
        caller's)."""
        self._stop.set()
        self._thread.join(5.0)
        self._unfollow()
        with self._lock:
            owners = tuple(self.private)
        for owner in owners:
            self.free(owner)
        self.students.stop()
        self.teacher.stop()


class _Stop(SignalCatcher):
    """SIGINT / SIGTERM end the class."""

    def __init__(self) -> None:
        super().__init__()
        self.event = threading.Event()

    def handle(self, signum: int, first: bool) -> None:
        self.event.set()


def lan_address() -> str | None:
    """This machine's address on the network a wildcard bind serves (no packet is sent)."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        try:
            probe.connect(("192.0.2.1", 9))   # TEST-NET-1: only picks the outgoing interface
            return str(probe.getsockname()[0])
        except OSError:
            return None


def serve_classroom(params: Params, *, host: str = "127.0.0.1", port: int = 8080,
                    max_private: int | None = None, token_file: Path | None = None,
                    private_timeout_s: float = PRIVATE_TIMEOUT_S, paused: bool = False,
                    allow_origins: Iterable[str] = (), lesson: Lesson | None = None) -> int:
    """Run a class until SIGINT or SIGTERM (``clmpc serve --classroom``); print the links.

    Returns
    -------
    int
        0 after a clean stop, 2 for a bad token file or origin (one ``error:`` line).
    """
    try:
        tokens = load_or_create(token_file)
    except TokenFileError as exc:
        print(f"error: --token-file: {exc}", file=sys.stderr)
        return 2
    origins = list(allow_origins)
    shown_host = host
    if host in ("", "0.0.0.0", "::"):
        lan = lan_address()
        if lan is not None:
            shown_host = lan
            origins += [f"http://{lan}:{p}" for p in range(port, port + 2 + 4 * (
                max_private if max_private is not None else default_max_private()))]
    runner = Runner(params, playing=False)
    try:
        room = Classroom(runner, tokens, host=host, port=port, max_private=max_private,
                         private_timeout_s=private_timeout_s, wait_for_browser=not paused,
                         allow_origins=origins)
    except ValueError as exc:
        print(f"error: --allow-origin {exc}", file=sys.stderr)
        return 2
    if lesson is not None and room.teacher.lesson.view.lesson != lesson:
        room.teacher.lesson.open(lesson)

    def shown(url: str) -> str:
        return url.replace(f"//{room.teacher.server.get_host()}:", f"//{shown_host}:", 1) \
            if shown_host != host else url

    with _Stop() as stop:
        try:
            runner.start()
            print("clmpc classroom: keep the teacher link to yourself; give the student "
                  "link to the class", flush=True)
            print(f"  teacher: {shown(room.teacher_link)}", flush=True)
            print(f"  student: {shown(room.student_link)}", flush=True)
            print(f"  at most {room.max_private} private runs ({PRIVATE_COST}); Ctrl+C to "
                  "stop", flush=True)
            while not stop.event.wait(0.5):
                pass
        finally:
            runner.stop()
            room.stop()
    print("clmpc classroom stopped", flush=True)
    return 0
