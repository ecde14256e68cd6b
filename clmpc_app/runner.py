"""A :class:`~clmpc_app.core.closed_loop.Simulation` in a background thread, for the dashboard.

The :class:`Runner` owns one simulation and advances it on its own thread. Every other thread
talks to it through commands that are validated at once and take effect at the next step
boundary:

- transport: :meth:`Runner.play`, :meth:`Runner.pause`, :meth:`Runner.step`,
  :meth:`Runner.reset` (rebuild from the accepted parameters at t = 0, play state kept),
  :meth:`Runner.set_speed` — the timing is :class:`~clmpc_app.runner_pacing.Pacer`'s;
- parameters: :meth:`Runner.set_params` (live values at the next step, rebuild-only ones on
  Reset — :class:`~clmpc_app.runner_staging.Staging`), :meth:`Runner.load` (a whole new
  parameter set, rebuilt at once), :meth:`Runner.note`;
- consumers subscribe to four typed topics (:mod:`clmpc_app.runner_topics`):
  ``runner.records`` (every :class:`~clmpc_app.core.records.StepRecord`, on the simulation
  thread), ``runner.notices`` (runner-level :class:`~clmpc_app.core.records.Event` s that
  are in no record), ``runner.rebuilds`` and ``runner.param_changes``.

Failure policy: an exception in the simulation thread (in the simulation or in a subscriber)
or a divergence pauses the run, is kept in :attr:`Runner.error` and published as a notice; a
subscriber that raised is removed. Reset recovers. The thread itself never ends until
:meth:`Runner.stop`.
"""

from __future__ import annotations

import sys
import threading
import time
import traceback
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, TypeVar

from .core.closed_loop import Simulation
from .core.params import ParamError, Params
from .core.records import Event, EventKind, StepRecord
from .runner_pacing import SPEED_FASTEST, SPEED_MAX, SPEED_MIN, Pacer, check_speed
from .runner_staging import Staging, UpdateResult
from .runner_topics import ParamsChanged, Rebuilt, Topic

__all__ = [
    "SPEED_FASTEST", "SPEED_MAX", "SPEED_MIN", "ParamsChanged", "Rebuilt", "Runner",
    "Snapshot", "Topic", "UpdateResult", "check_speed",
]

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
        Monotonic clock, seconds.
    simulation
        Builds each simulation from its parameters (``Simulation``); a test may pass a
        subclass that injects faults.

    Attributes
    ----------
    records, notices, rebuilds, param_changes
        The topics consumers subscribe to (see the module docstring).
    """

    def __init__(self, params: Params, *, playing: bool = False, speed: float = 1.0,
                 max_lag: float = 1.0, clock: Callable[[], float] = time.monotonic,
                 simulation: SimulationFactory = Simulation) -> None:
        self._clock = clock
        self._simulation = simulation
        self._lock = threading.RLock()
        self._wake = threading.Condition(self._lock)
        self._staging = Staging(params)
        self._sim = simulation(params)
        self._pacer = Pacer(playing=playing, speed=speed, max_lag=max_lag)
        self._commands = _Commands()
        self._dirty = False
        self._submitted = 0
        self._applied = 0
        self._error: str | None = None
        self._finished = False
        self._generation = 0
        self._stop = False
        self._thread: threading.Thread | None = None
        self.records: Topic[StepRecord] = Topic("records")
        self.notices: Topic[Event] = Topic("notices")
        self.rebuilds: Topic[Rebuilt] = Topic("rebuilds")
        self.param_changes: Topic[ParamsChanged] = Topic("param_changes")

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> Runner:
        """Start the simulation thread (idempotent)."""
        with self._lock:
            if self._thread is None:
                self._pacer.anchor(self._clock(), self._sim.t)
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
            self._pacer.play(self._clock(), self._sim.t)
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
            self._pacer.set_speed(value, self._clock(), self._sim.t)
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

    def note(self, text: str, kind: str = "info", level: str = "INFO") -> None:
        """Attach an event to the next record."""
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
            )

    def wait_applied(self, timeout: float = 5.0) -> bool:
        """Wait until every command issued so far is applied and requested steps are done."""
        with self._wake:
            target = self._submitted
            return self._wake.wait_for(
                lambda: self._applied >= target and self._pacer.budget == 0, timeout)

    # ------------------------------------------------------------------ the thread
    def _touch(self) -> None:
        self._dirty = True
        self._submitted += 1
        self._wake.notify_all()

    def _request_rebuild(self, reason: str, kind: EventKind = "info") -> None:
        self._commands.rebuild = (reason, kind)
        self._pacer.budget = 0

    def _loop(self) -> None:
        last_yield = self._clock()
        while True:
            try:
                if not self._iterate():
                    return
            except Exception as exc:  # never let the thread die
                self._fail("runner fault", exc)
            if self._clock() - last_yield > _YIELD_EVERY_S:
                # Lets threads blocked on the lock in: CPython locks are not fair.
                time.sleep(_YIELD_S)
                last_yield = self._clock()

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
                self._wake.wait(wait if wait is not None else 1.0)
                return True
            rec = self._take_step()
        if rec is not None:
            self._publish(self.records, rec)
        return True

    def _due(self) -> float | None:
        """Seconds until the next step is due; 0 for now, None when nothing is due."""
        if self._error is not None or self._finished or self._sim.done:
            self._pacer.budget = 0
            return None
        return self._pacer.due(self._clock(), self._sim.t)

    def _take_step(self) -> StepRecord | None:
        sim = self._sim
        t = sim.t
        try:
            rec = sim.step()
        except Exception as exc:
            self._fail(f"simulation error at t = {t:.2f} s", exc)
            return None
        if self._pacer.advanced(self._clock(), sim.t):
            self._wake.notify_all()
        if sim.diverged:
            self._error = next((e.text for e in rec.events if e.kind == "divergence"),
                               f"divergence after t = {rec.t:.2f} s")
        elif sim.done:
            self._finished = True
        if sim.done:
            self._pacer.halt()
            self._wake.notify_all()
        return rec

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

    def _rebuild(self, reason: str, kind: EventKind) -> None:
        self._commands.rebuild = None
        params = self._staging.accepted
        try:
            sim = self._simulation(params)
        except Exception as exc:
            self._fail("cannot build the simulation from the current parameters", exc)
            return
        applied = list(self._staging.pending(self._sim.params))
        self._sim = sim
        self._staging.clear_live()
        self._error = None
        self._finished = False
        self._generation += 1
        self._pacer.anchor(self._clock(), sim.t)
        text = f"{reason}: restarted at t = 0"
        if applied:
            text += " with " + ", ".join(applied)
        sim.note(text, kind)
        self._publish(self.rebuilds, Rebuilt(params, self._generation))

    def _publish(self, topic: Topic[_M], message: _M) -> None:
        for failure in topic.publish(message):
            what = f"{failure.topic} subscriber {failure.name} failed and was removed"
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


def _report(what: str, exc: BaseException) -> str:
    """Print ``what`` and the traceback on stderr; return the one-line message."""
    message = f"{what}: {type(exc).__name__}: {exc}"
    print(f"clmpc runner: {message}", file=sys.stderr)
    traceback.print_exception(exc, file=sys.stderr)
    return message
