"""A :class:`~clmpc_app.core.closed_loop.Simulation` in a background thread, for the dashboard.

The :class:`Runner` owns one simulation and advances it on its own thread. Every other thread
talks to it through commands that are validated at once and take effect at the next step
boundary:

- transport: :meth:`Runner.play`, :meth:`Runner.pause`, :meth:`Runner.step`,
  :meth:`Runner.reset` (rebuild from the accepted parameters at t = 0, play state kept),
  :meth:`Runner.set_speed` — the timing is :class:`~clmpc_app.runner.pacing.Pacer`'s;
- parameters: :meth:`Runner.set_params` (live values at the next step, rebuild-only ones on
  Reset — :class:`~clmpc_app.runner.staging.Staging`), :meth:`Runner.load` (a whole new
  parameter set, rebuilt at once), :meth:`Runner.note`;
- comparison: :meth:`Runner.set_compared` (other controllers on the same plant, command,
  x(0) and noise, rebuilt at t = 0 and then stepped in lockstep with the main run —
  :class:`~clmpc_app.runner.compared.ComparedRuns`), :meth:`Runner.ignored_by`;
- seeking: :meth:`Runner.run_to_event` ("Run to next event": as fast as possible until a
  main-run record carries a switch, switch back or full-rank event, then paused);
- consumers subscribe to five typed topics (:mod:`clmpc_app.runner.topics`):
  ``runner.records`` (every :class:`~clmpc_app.core.records.StepRecord` of the main run, on
  the simulation thread), ``runner.compared_records`` (every sample of every compared run,
  as a :class:`~clmpc_app.runner.topics.ComparedRecord`, right after the main run's record
  of that sample, on the simulation thread), ``runner.notices`` (runner-level
  :class:`~clmpc_app.core.records.Event` s that are in no record), ``runner.rebuilds`` and
  ``runner.param_changes``.

Lockstep: every step of the main simulation is followed, in the same step of the thread, by
one step of each compared simulation still running, so all runs are always at the same
sample; live values go to every run they mean something for
(:func:`clmpc_app.analysis.compare.applies_to`), rebuild-only ones reach every run at the next
rebuild. A compared run's records are exactly those of
``Simulation(compare.variant(params, controller))`` given the same live values at the same
samples (the runner's own notes, e.g. "reset: restarted at t = 0", go to the main run only).

Failure policy: an exception in the simulation thread (in the main simulation or in a
subscriber) or a divergence of the main run pauses the run, is kept in :attr:`Runner.error`
and published as a notice; a subscriber that raised stays subscribed. Reset recovers. A compared
run never pauses anything: one that diverges stops on its own, one whose simulation raises is
dropped, each with a notice (the next rebuild builds it again). The thread itself never ends
until :meth:`Runner.stop`.
"""

from __future__ import annotations

import sys
import threading
import time
import traceback
from collections.abc import Callable, Collection, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any, TypeVar, get_args

from ..analysis import compare
from ..core.closed_loop import Simulation
from ..core.params import ParamError, Params, get_spec
from ..core.records import Event, EventKind, StepRecord
from ..support.clock import MONOTONIC, Clock
from .compared import ComparedRuns, ComparedStatus
from .fork import fork_simulation
from .pacing import Pacer, check_speed
from .staging import Staging, UpdateResult
from .topics import ComparedRecord, ParamsChanged, Rebuilt, Topic

#: Event kinds "Run to next event" stops at by default: the switch to MPC, the switch back,
#: and the history stack's first full rank.
SEEK_KINDS: tuple[EventKind, ...] = ("switch_to_mpc", "switch_back", "full_rank")
_EVENT_KINDS: tuple[str, ...] = get_args(EventKind)

#: Builds the simulation of a run; ``Simulation`` unless a caller supplies its own.
SimulationFactory = Callable[[Params], Simulation]

_YIELD_EVERY_S = 0.01
_YIELD_S = 0.0005
_M = TypeVar("_M")


@dataclass(frozen=True, slots=True)
class Snapshot:
    """What the UI shows about the run, read atomically.

    Attributes
    ----------
    t
        Time of the next sample, s.
    step
        Index of the next sample.
    mode
        Current supervisor mode (``records.MODE_*``).
    playing
        True while the run advances on its own.
    speed
        Requested speed factor; ``math.inf`` for as fast as possible.
    measured_speed
        Simulated seconds per wall-clock second over about the last second (0 when paused).
    slips
        How often the runner fell more than ``max_lag`` behind its real-time schedule and
        dropped the backlog.
    finished, diverged
        The run reached its end / left its physical bounds.
    error
        Message of the failure that paused the run, or None.
    pending
        Rebuild-only keys whose accepted value differs from the running simulation's.
    generation
        Incremented by every rebuild (Reset, preset load).
    n_samples, dt
        Of the running simulation.
    preset
        Name of the accepted parameter set.
    qp_solves, qp_failures
        QPs solved and failed so far in the running simulation.
    compared
        Controllers of the running comparison, in the order asked for (empty: none).
    compared_runs
        Their state: running, finished, diverged or failed, with the time and the reason.
    seeking
        True while "Run to next event" advances the run (``playing`` is False meanwhile).
    controller
        The running main simulation's controller.
    """

    t: float
    step: int
    mode: int
    playing: bool
    speed: float
    measured_speed: float
    slips: int
    finished: bool
    diverged: bool
    error: str | None
    pending: tuple[str, ...]
    generation: int
    n_samples: int
    dt: float
    preset: str
    qp_solves: int = 0
    qp_failures: int = 0
    compared: tuple[str, ...] = ()
    compared_runs: tuple[ComparedStatus, ...] = ()
    seeking: bool = False
    controller: str = ""


@dataclass(slots=True)
class _Commands:
    """Commands waiting for the next step boundary (besides the staged live values)."""

    rebuild: tuple[str, EventKind] | None = None      # reason and event kind
    notes: list[tuple[str, str, str]] = field(default_factory=list)


class Runner:
    """Drive one :class:`Simulation` from a background thread.

    Parameters
    ----------
    params
        Parameters of the first simulation.
    playing
        Start playing (True) or paused.
    speed
        Speed factor, see :func:`check_speed`.
    max_lag
        Wall-clock seconds the run may fall behind its schedule before the backlog is dropped
        (counted in :attr:`Snapshot.slips`) instead of caught up in a burst.
    clock
        What the thread reads the time from and waits on (:mod:`clmpc_app.support.clock`): the real
        time (:data:`~clmpc_app.support.clock.MONOTONIC`) unless a test passes a
        :class:`~clmpc_app.support.clock.FakeClock` that it moves by hand.
    simulation
        Builds each simulation (the main and the compared ones) from its parameters
        (``Simulation``); a test may pass a subclass that injects faults.
    compared
        Controllers to compare from the start (see :meth:`set_compared`).

    Attributes
    ----------
    records, compared_records, notices, rebuilds, param_changes
        The topics consumers subscribe to (see the module docstring).

    Raises
    ------
    ParamError
        If ``compared`` is not a valid list (see :meth:`set_compared`).
    """

    def __init__(self, params: Params, *, playing: bool = False, speed: float = 1.0,
                 max_lag: float = 1.0, clock: Clock = MONOTONIC,
                 simulation: SimulationFactory = Simulation,
                 compared: Iterable[str] = ()) -> None:
        self._clock = clock
        self._simulation = simulation
        self._lock = threading.RLock()
        self._wake = threading.Condition(self._lock)
        self._staging = Staging(params)
        self._sim = simulation(params)
        self._compared = _parse_compared(compared, params["controller"])
        self._others = ComparedRuns(params, self._compared, simulation, _report)
        self._seek_kinds: frozenset[str] = frozenset(SEEK_KINDS)
        self._pacer = Pacer(playing=playing, speed=speed, max_lag=max_lag)
        self._commands = _Commands()
        self._dirty = False
        self._submitted = 0
        self._applied = 0
        self._error: str | None = None
        self._delivering = False       # a sample taken, its records not yet published
        self._finished = False
        self._generation = 0
        self._stop = False
        self._thread: threading.Thread | None = None
        self.records: Topic[StepRecord] = Topic("records")
        self.compared_records: Topic[ComparedRecord] = Topic("compared_records")
        self.notices: Topic[Event] = Topic("notices")
        self.rebuilds: Topic[Rebuilt] = Topic("rebuilds")
        self.param_changes: Topic[ParamsChanged] = Topic("param_changes")

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> Runner:
        """Start the simulation thread (idempotent)."""
        with self._lock:
            if self._thread is None:
                self._pacer.anchor(self._clock.now(), self._sim.t)
                self._thread = threading.Thread(target=self._loop, name="clmpc-runner",
                                                daemon=True)
                self._thread.start()
        return self

    def stop(self, timeout: float = 5.0) -> None:
        """Stop the thread and wait for it."""
        with self._wake:
            self._stop = True
            self._wake.notify_all()
        thread = self._thread
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout)

    def __enter__(self) -> Runner:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def alive(self) -> bool:
        """True while the simulation thread runs."""
        return self._thread is not None and self._thread.is_alive()

    # ------------------------------------------------------------------ transport
    def play(self) -> bool:
        """Start advancing; a finished run restarts from t = 0.

        Returns
        -------
        bool
            False if the run is paused by an error (Reset first).
        """
        with self._wake:
            rebuilding = self._commands.rebuild is not None
            if self._error is not None and not rebuilding:
                return False
            if self._finished and not rebuilding:
                self._request_rebuild("restart after the end of the run")
            self._pacer.play(self._clock.now(), self._sim.t)
            self._touch()
        return True

    def pause(self) -> None:
        with self._wake:
            self._pacer.pause()
            self._touch()

    def toggle(self) -> bool:
        """Play if paused, pause if playing; return the new play state."""
        with self._lock:
            if self._pacer.playing:
                self.pause()
                return False
            return self.play()

    def step(self, n: int = 1) -> None:
        """Pause and advance exactly ``n`` samples."""
        if n < 1:
            raise ValueError(f"step count must be at least 1, got {n}")
        with self._wake:
            stuck = self._error is not None or self._finished
            if stuck and self._commands.rebuild is None:
                return
            self._pacer.request_steps(n)
            self._touch()

    def step_mpc_interval(self) -> int:
        """Pause and advance one MPC interval (Δt_MPC / Δt samples); return that count."""
        with self._lock:
            n = self._sim.mpc_every
        self.step(n)
        return n

    def run_to_event(self, kinds: Collection[str] = SEEK_KINDS) -> bool:
        """"Run to next event": advance as fast as possible until a record of the main run
        carries an event of one of ``kinds``, then pause right after that sample.

        The speed setting is left as it was (Play afterwards goes on at that speed). While
        it runs :attr:`Snapshot.seeking` is True and :attr:`Snapshot.playing` False; Play,
        Pause, Step and every rebuild (Reset, preset load, :meth:`set_compared`) cancel it,
        and the end of the run or a failure ends it. A live parameter change does not.

        Returns
        -------
        bool
            False (and nothing changes) if the run is finished or paused by an error and no
            rebuild is pending: Reset first (or Play, which restarts a finished run).

        Raises
        ------
        ParamError
            If ``kinds`` is empty or names an unknown event kind.
        """
        wanted = frozenset([kinds] if isinstance(kinds, str) else kinds)
        unknown = sorted(k for k in wanted if k not in _EVENT_KINDS)
        if not wanted or unknown:
            what = f"unknown event kind {unknown[0]!r}" if unknown else "no event kind given"
            raise ParamError(f"run to next event: {what}; allowed: {', '.join(_EVENT_KINDS)}")
        with self._wake:
            stuck = self._error is not None or self._finished
            if stuck and self._commands.rebuild is None:
                return False
            self._seek_kinds = wanted
            self._pacer.seek()
            self._touch()
        return True

    def reset(self) -> None:
        """Rebuild the simulation from the accepted parameters at t = 0, keeping play state."""
        with self._wake:
            self._request_rebuild("reset")
            self._touch()

    def set_speed(self, speed: float) -> None:
        """Set the speed factor (:data:`SPEED_FASTEST` for as fast as possible).

        Raises
        ------
        ParamError
            If the speed is out of range.
        """
        value = check_speed(speed)
        with self._wake:
            self._pacer.set_speed(value, self._clock.now(), self._sim.t)
            self._touch()

    # ------------------------------------------------------------------ parameters
    @property
    def params(self) -> Params:
        """Accepted parameters: what the next Reset builds."""
        with self._lock:
            return self._staging.accepted

    @property
    def sim_params(self) -> Params:
        """Parameters of the running simulation (live values as of the last step)."""
        with self._lock:
            return self._sim.params

    @property
    def pending(self) -> dict[str, Any]:
        """Rebuild-only values accepted but not yet in the running simulation."""
        with self._lock:
            return self._staging.pending(self._sim.params)

    def set_params(self, updates: Mapping[str, Any], source: str = "dashboard") -> UpdateResult:
        """Validate ``updates`` now and apply them at the next step (live keys) or on Reset.

        Raises
        ------
        ParamError
            If a key is unknown or a value (or the combination) is invalid; nothing changes.
        """
        with self._wake:
            result = self._staging.stage(updates, source, self._sim.params)
            if not updates:
                return result
            accepted = self._staging.accepted
            self._touch()
        self._publish(self.param_changes, ParamsChanged(accepted, source))
        return result

    def set_param(self, key: str, value: Any, source: str = "dashboard") -> UpdateResult:
        """:meth:`set_params` for one key."""
        return self.set_params({key: value}, source)

    def load(self, params: Params, reason: str, kind: EventKind = "preset_load",
             source: str = "preset") -> None:
        """Accept ``params`` as a whole and rebuild at t = 0 (e.g. a preset load).

        The first record of the new run carries the event ``"REASON: restarted at t = 0"``
        of kind ``kind``; ``param_changes`` subscribers get ``source``.
        """
        with self._wake:
            self._staging.load(params)
            self._request_rebuild(reason, kind)
            self._touch()
        self._publish(self.param_changes, ParamsChanged(params, source))

    # ------------------------------------------------------------------ comparison
    def set_compared(self, controllers: Iterable[str]) -> tuple[str, ...]:
        """Compare the main run with ``controllers`` from now on; restart at t = 0.

        Each compared run is the accepted parameters with only ``controller`` replaced
        (:func:`clmpc_app.analysis.compare.variant`): the same plant, command, x(0) and noise. Like
        :meth:`load` it rebuilds every run at t = 0 (play state kept); the first record of
        the new main run carries the event ``"compare clmrac, mrac: restarted at t = 0"``
        (``"compare off: …"`` for an empty list). Asking for the comparison already in
        effect changes nothing (no restart).

        Parameters
        ----------
        controllers
            Other controllers, in the order they are shown (a comma-separated string works
            too); empty turns the comparison off.

        Returns
        -------
        tuple[str, ...]
            The compared controllers now in effect.

        Raises
        ------
        ParamError
            For an unknown or repeated name or the accepted main controller itself; nothing
            changes.
        """
        with self._wake:
            chosen = _parse_compared(controllers, self._staging.accepted["controller"])
            if chosen != self._compared:
                self._compared = chosen
                self._request_rebuild("compare " + (", ".join(chosen) if chosen else "off"))
                self._touch()
            return chosen

    @property
    def compared(self) -> tuple[str, ...]:
        """Compared controllers asked for (what the next rebuild builds)."""
        with self._lock:
            return self._compared

    def ignored_by(self, key: str) -> tuple[str, ...]:
        """The running controllers (main, then compared) that ``key`` means nothing for,
        e.g. ``("mrac", "baseline")`` for ``mpc.q_phi``: the UI says "applies to clmpc only".

        Raises
        ------
        ParamError
            If ``key`` is unknown.
        """
        get_spec(key)
        with self._lock:
            running = (self._sim.params["controller"], *self._others.controllers)
        return compare.ignored_by(key, running)

    def note(self, text: str, kind: str = "info", level: str = "INFO") -> None:
        """Attach an event to the next record of the main run."""
        with self._wake:
            self._commands.notes.append((text, kind, level))
            self._touch()

    # ------------------------------------------------------------------ state
    @property
    def error(self) -> str | None:
        """Message of the failure that paused the run (None when healthy)."""
        with self._lock:
            return self._error

    def snapshot(self) -> Snapshot:
        with self._lock:
            sim, pacer = self._sim, self._pacer
            return Snapshot(
                t=sim.t, step=sim.k, mode=sim.mode, playing=pacer.playing, speed=pacer.speed,
                measured_speed=pacer.measured_speed(), slips=pacer.slips,
                finished=self._finished, diverged=sim.diverged, error=self._error,
                pending=tuple(self._staging.pending(sim.params)), generation=self._generation,
                n_samples=sim.n_samples, dt=sim.dt, preset=str(self._staging.accepted["name"]),
                qp_solves=sim.qp_solves, qp_failures=sim.qp_failures,
                compared=self._others.controllers, compared_runs=self._others.statuses(),
                seeking=pacer.seeking, controller=str(sim.params["controller"]),
            )

    def fork(self) -> Simulation:
        """A copy of the main simulation between two samples that goes on alone
        (:func:`~clmpc_app.runner.fork.fork_simulation`; the classroom's "My own run")."""
        with self._lock:
            return fork_simulation(self._sim)

    def wait_applied(self, timeout: float = 5.0) -> bool:
        """Wait until every command issued so far is applied and requested steps (and a
        seek) are done, their records delivered to every topic's subscribers."""
        with self._wake:
            target = self._submitted
            pacer = self._pacer
            return self._wake.wait_for(
                lambda: (self._applied >= target and pacer.budget == 0
                         and not pacer.seeking and not self._delivering), timeout)

    # ------------------------------------------------------------------ the thread
    def _touch(self) -> None:
        self._dirty = True
        self._submitted += 1
        self._wake.notify_all()

    def _request_rebuild(self, reason: str, kind: EventKind = "info") -> None:
        self._commands.rebuild = (reason, kind)
        self._pacer.budget = 0
        self._pacer.end_seek()

    def _loop(self) -> None:
        # The yield is about sharing the CPU with other threads, not about the schedule: it
        # runs on the real time whatever the run's clock is.
        last_yield = time.monotonic()
        while True:
            try:
                if not self._iterate():
                    return
            except Exception as exc:  # never let the thread die
                self._fail("runner fault", exc)
            if time.monotonic() - last_yield > _YIELD_EVERY_S:
                # Lets threads blocked on the lock in: CPython locks are not fair.
                time.sleep(_YIELD_S)
                last_yield = time.monotonic()

    def _iterate(self) -> bool:
        """Apply the commands, then take one step or wait; False when stopped."""
        with self._wake:
            if self._stop:
                return False
            if self._dirty:
                self._apply_commands()
                self._applied = self._submitted
                self._wake.notify_all()
            wait = self._due()
            if wait is None or wait > 0.0:
                self._clock.wait(self._wake, wait if wait is not None else 1.0)
                return True
            step = self._take_step()
        if step is not None:
            rec, compared, notices = step
            self._publish(self.records, rec)
            for message in compared:
                self._publish(self.compared_records, message)
            for event in notices:
                self._publish(self.notices, event)
            with self._wake:
                self._delivering = False
                self._wake.notify_all()
        return True

    def _due(self) -> float | None:
        """Seconds until the next step is due; 0 for now, None when nothing is due."""
        if self._error is not None or self._finished or self._sim.done:
            self._pacer.budget = 0
            self._pacer.end_seek()
            return None
        return self._pacer.due(self._clock.now(), self._sim.t)

    def _take_step(self) -> tuple[StepRecord, list[ComparedRecord], list[Event]] | None:
        """One sample of the main run, then of each compared run (lockstep); what to publish."""
        sim, pacer = self._sim, self._pacer
        t = sim.t
        try:
            rec = sim.step()
        except Exception as exc:
            self._fail(f"simulation error at t = {t:.2f} s", exc)
            return None
        compared: list[ComparedRecord] = []
        notices: list[Event] = []
        if self._others:
            records, notices = self._others.step()
            generation = self._generation
            compared = [ComparedRecord(c, generation, r) for c, r in records]
        self._delivering = True
        if pacer.advanced(self._clock.now(), sim.t):
            self._wake.notify_all()
        if pacer.seeking and any(e.kind in self._seek_kinds for e in rec.events):
            pacer.end_seek()
            self._wake.notify_all()
        if sim.diverged:
            self._error = next((e.text for e in rec.events if e.kind == "divergence"),
                               f"divergence after t = {rec.t:.2f} s")
        elif sim.done:
            self._finished = True
        if sim.done:
            self._pacer.halt()
            self._wake.notify_all()
        return rec, compared, notices

    def _apply_commands(self) -> None:
        self._dirty = False
        commands = self._commands
        if commands.rebuild is not None:
            self._rebuild(*commands.rebuild)
        self._apply_live()
        for text, kind, level in commands.notes:
            self._sim.note(text, kind, level)
        commands.notes.clear()

    def _apply_live(self) -> None:
        taken = self._staging.take_live()
        if taken is None:
            return
        updates, source = taken
        sim = self._sim
        try:
            sim.set_params(updates, source)
        except ParamError as exc:
            self._staging.refused(updates, sim.params)
            self._publish(self.notices, Event(sim.t, sim.k, "error",
                                              f"refused by the simulation: {exc}", "WARN"))
            return
        for event in self._others.set_params(updates, source):
            self._publish(self.notices, event)

    def _rebuild(self, reason: str, kind: EventKind) -> None:
        self._commands.rebuild = None
        params = self._staging.accepted
        try:
            sim = self._simulation(params)
        except Exception as exc:
            self._fail("cannot build the simulation from the current parameters", exc)
            return
        applied = list(self._staging.pending(self._sim.params))
        main = params["controller"]
        dropped = main in self._compared
        if dropped:
            self._compared = tuple(c for c in self._compared if c != main)
        self._others = ComparedRuns(params, self._compared, self._simulation, _report)
        self._sim = sim
        self._staging.clear_live()
        self._error = None
        self._finished = False
        self._generation += 1
        self._pacer.anchor(self._clock.now(), sim.t)
        text = f"{reason}: restarted at t = 0"
        if applied:
            text += " with " + ", ".join(applied)
        if dropped:
            text += f"; {main} is no longer compared (it is the main run's controller now)"
        sim.note(text, kind)
        self._publish(self.rebuilds, Rebuilt(params, self._generation))
        for event in self._others.notices:
            self._publish(self.notices, event)
        self._others.notices.clear()

    def _publish(self, topic: Topic[_M], message: _M) -> None:
        for failure in topic.publish(message):
            what = f"{failure.topic} subscriber {failure.name} failed"
            if topic is self.notices:
                _report(what, failure.error)  # no notice about a failing notice subscriber
            else:
                self._fail(what, failure.error)

    def _fail(self, what: str, exc: BaseException) -> None:
        """Pause, keep the message, tell stderr and the notice subscribers."""
        message = _report(what, exc)
        with self._wake:
            self._error = message
            self._pacer.halt()
            sim = self._sim
            event = Event(sim.t, sim.k, "error", message, "ERROR")
            self._wake.notify_all()
        self._publish(self.notices, event)


def _parse_compared(controllers: Iterable[str], main: str) -> tuple[str, ...]:
    """:func:`clmpc_app.analysis.compare.parse_controllers`, worded for the dashboard; ()
    for none."""
    names = controllers if isinstance(controllers, str) else list(controllers)
    if not names or (isinstance(names, str) and not names.strip()):
        return ()
    try:
        return compare.parse_controllers(names, main)
    except ParamError as exc:
        raise ParamError(str(exc).replace("--compare: ", "compare: ", 1)) from None


def _report(what: str, exc: BaseException) -> str:
    """Print ``what`` and the traceback on stderr; return the one-line message."""
    message = f"{what}: {type(exc).__name__}: {exc}"
    print(f"clmpc runner: {message}", file=sys.stderr)
    traceback.print_exception(exc, file=sys.stderr)
    return message
