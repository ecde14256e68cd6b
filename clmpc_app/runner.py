"""A :class:`~clmpc_app.core.closed_loop.Simulation` in a background thread, for the dashboard.

The :class:`Runner` owns one simulation and advances it on its own thread, paced to real
time × a speed factor (or as fast as possible). Every other thread talks to it through
thread-safe commands that take effect at the next step boundary:

- transport: :meth:`Runner.play`, :meth:`Runner.pause`, :meth:`Runner.step`,
  :meth:`Runner.reset` (rebuild from the current parameters, t = 0, play state kept),
  :meth:`Runner.set_speed`;
- parameters: :meth:`Runner.set_params` validates at once against the spec and either queues
  live-tunable values for the next step or keeps rebuild-only ones as *pending* until the next
  Reset; :meth:`Runner.load_preset`, :meth:`Runner.perturb_plant`;
- consumers: :meth:`Runner.subscribe` (every :class:`~clmpc_app.core.records.StepRecord`, on the
  simulation thread, e.g. the rerun recorder), :meth:`Runner.subscribe_notices` (runner-level
  :class:`~clmpc_app.core.records.Event` s that are not part of a record),
  :meth:`Runner.subscribe_reset`
  and :meth:`Runner.subscribe_params`.

Failure policy: an exception in the simulation thread (in the simulation or in a subscriber)
or a divergence pauses the run, is kept in :attr:`Runner.error` and sent as a notice; Reset
recovers. The thread itself never ends until :meth:`Runner.stop`.
"""

from __future__ import annotations

import math
import sys
import threading
import time
import traceback
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from . import presets
from .core.closed_loop import Simulation
from .core.params import SPEC_BY_KEY, ParamError, Params, get_spec
from .core.records import MODE_NAMES, Event, StepRecord

SPEED_MIN = 0.1
SPEED_MAX = 10.0
#: Speed factor meaning "as fast as possible".
SPEED_FASTEST = math.inf

_YIELD_EVERY_S = 0.01
_YIELD_S = 0.0005

RecordCallback = Callable[[StepRecord], None]
EventCallback = Callable[[Event], None]
ResetCallback = Callable[[Params, int], None]
ParamsCallback = Callable[[Params, str], None]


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
        Name of the loaded parameter set.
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

    @property
    def mode_name(self) -> str:
        return MODE_NAMES.get(self.mode, str(self.mode))

    @property
    def status_line(self) -> str:
        """The dashboard's status line, e.g. ``"t = 27.74 s · MPC"``."""
        return f"t = {self.t:.2f} s · {self.mode_name}"


@dataclass(frozen=True, slots=True)
class UpdateResult:
    """Outcome of an accepted :meth:`Runner.set_params`.

    Attributes
    ----------
    live
        Keys queued for the next step.
    on_reset
        Rebuild-only keys that now wait for the next Reset.
    """

    live: tuple[str, ...]
    on_reset: tuple[str, ...]


def speed_label(speed: float) -> str:
    """``"1×"``, ``"0.25×"`` or ``"max"``."""
    return "max" if math.isinf(speed) else f"{speed:g}×"


def check_speed(speed: float) -> float:
    """Return ``speed`` if it is ``SPEED_FASTEST`` or within ``SPEED_MIN … SPEED_MAX``.

    Raises
    ------
    ParamError
        Otherwise.
    """
    if isinstance(speed, bool) or not isinstance(speed, int | float) or math.isnan(speed):
        raise ParamError(f"speed: expected a number, got {speed!r}")
    if math.isinf(speed) and speed > 0:
        return SPEED_FASTEST
    if not SPEED_MIN <= speed <= SPEED_MAX:
        raise ParamError(f"speed {speed:g} is out of range; allowed: {SPEED_MIN:g} … "
                         f"{SPEED_MAX:g}, or as fast as possible")
    return float(speed)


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
    """

    def __init__(self, params: Params, *, playing: bool = False, speed: float = 1.0,
                 max_lag: float = 1.0, clock: Callable[[], float] = time.monotonic) -> None:
        self._clock = clock
        self._max_lag = max_lag
        self._lock = threading.RLock()
        self._wake = threading.Condition(self._lock)
        self._dispatch_lock = threading.RLock()
        self._params = params
        self._base = params
        self._sim = Simulation(params)
        self._live: dict[str, Any] = {}
        self._live_sources: list[str] = []
        self._notes: list[tuple[str, str, str]] = []
        self._reset_requested = False
        self._reset_reason = ("", "info")
        self._dirty = False
        self._submitted = 0
        self._applied = 0
        self._budget = 0
        self._playing = playing
        self._speed = check_speed(speed)
        self._error: str | None = None
        self._finished = False
        self._generation = 0
        self._slips = 0
        self._anchor_wall = clock()
        self._anchor_t = 0.0
        self._meter: deque[tuple[float, float]] = deque(maxlen=64)
        self._record_subs: list[RecordCallback] = []
        self._notice_subs: list[EventCallback] = []
        self._reset_subs: list[ResetCallback] = []
        self._params_subs: list[ParamsCallback] = []
        self._stop = False
        self._thread: threading.Thread | None = None

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> Runner:
        """Start the simulation thread (idempotent)."""
        with self._lock:
            if self._thread is None:
                self._anchor()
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
            if self._error is not None and not self._reset_requested:
                return False
            if self._finished and not self._reset_requested:
                self._request_reset("restart after the end of the run")
            self._playing = True
            self._budget = 0
            self._anchor()
            self._touch()
        return True

    def pause(self) -> None:
        with self._wake:
            self._playing = False
            self._budget = 0
            self._touch()

    def toggle(self) -> bool:
        """Play if paused, pause if playing; return the new play state."""
        with self._lock:
            if self._playing:
                self.pause()
                return False
            return self.play()

    def step(self, n: int = 1) -> None:
        """Pause and advance exactly ``n`` samples."""
        if n < 1:
            raise ValueError(f"step count must be at least 1, got {n}")
        with self._wake:
            if (self._error is not None or self._finished) and not self._reset_requested:
                return
            self._playing = False
            self._budget += int(n)
            self._touch()

    def step_mpc_interval(self) -> int:
        """Pause and advance one MPC interval (Δt_MPC / Δt samples); return that count."""
        with self._lock:
            n = self._sim.mpc_every
        self.step(n)
        return n

    def reset(self) -> None:
        """Rebuild the simulation from the current parameters at t = 0, keeping play state."""
        with self._wake:
            self._request_reset("reset")
            self._touch()

    def set_speed(self, speed: float) -> None:
        """Set the speed factor (:data:`SPEED_FASTEST` for as fast as possible)."""
        value = check_speed(speed)
        with self._wake:
            self._speed = value
            self._anchor()
            self._touch()

    # ------------------------------------------------------------------ parameters
    @property
    def params(self) -> Params:
        """Accepted parameters: what the next Reset builds."""
        with self._lock:
            return self._params

    @property
    def sim_params(self) -> Params:
        """Parameters of the running simulation (live values as of the last step)."""
        with self._lock:
            return self._sim.params

    @property
    def pending(self) -> dict[str, Any]:
        """Rebuild-only values accepted but not yet in the running simulation."""
        with self._lock:
            return self._pending_locked()

    def _pending_locked(self) -> dict[str, Any]:
        current = self._sim.params
        return {s.key: self._params[s.key] for s in SPEC_BY_KEY.values()
                if not s.live and self._params[s.key] != current[s.key]}

    def set_params(self, updates: Mapping[str, Any], source: str = "dashboard") -> UpdateResult:
        """Validate ``updates`` now and apply them at the next step (live keys) or on Reset.

        Raises
        ------
        ParamError
            If a key is unknown or a value (or the combination) is invalid; nothing changes.
        """
        if not updates:
            return UpdateResult((), ())
        for key in updates:
            get_spec(key)
        with self._wake:
            new = self._params.replace(updates)
            live = tuple(k for k in updates if SPEC_BY_KEY[k].live)
            for key in live:
                self._live[key] = new[key]
            if live:
                self._live_sources.append(source)
            self._params = new
            waiting = self._pending_locked()
            on_reset = tuple(k for k in updates if k in waiting)
            self._touch()
            subs = tuple(self._params_subs)
        self._notify_params(subs, new, source)
        return UpdateResult(live, on_reset)

    def set_param(self, key: str, value: Any, source: str = "dashboard") -> UpdateResult:
        """:meth:`set_params` for one key."""
        return self.set_params({key: value}, source)

    def load_preset(self, name: str) -> Params:
        """Load a built-in or user preset (or a .toml path) and rebuild at t = 0.

        Raises
        ------
        ParamError
            If the preset does not exist or is invalid; nothing changes.
        """
        params = presets.load(name)
        with self._wake:
            self._params = params
            self._base = params
            self._live.clear()
            self._live_sources.clear()
            self._request_reset(f"preset '{params['name']}' loaded", "preset_load")
            self._touch()
            subs = tuple(self._params_subs)
        self._notify_params(subs, params, "preset")
        return params

    def perturb_plant(self, w: tuple[float, ...] | None = None,
                      source: str = "plant change") -> tuple[float, ...]:
        """Change the true weights W* while running; return the new W*.

        Parameters
        ----------
        w
            New W*; by default the one-click demo: flip the sign of the constant term W*₀
            (a trim change), which the switch test detects within a fraction of a second.
        """
        if w is None:
            with self._lock:
                current = list(self._sim.params["plant.W"])
            current[0] = -current[0] if current[0] != 0.0 else 0.8
            w = tuple(current)
        self.set_params({"plant.W": tuple(w)}, source)
        return tuple(w)

    def restore_plant(self) -> tuple[float, ...]:
        """Set W* back to the value of the loaded preset."""
        return self.perturb_plant(tuple(self._base["plant.W"]), source="plant restored")

    def note(self, text: str, kind: str = "info", level: str = "INFO") -> None:
        """Attach an event to the next record."""
        with self._wake:
            self._notes.append((text, kind, level))
            self._touch()

    # ------------------------------------------------------------------ consumers
    def subscribe(self, fn: RecordCallback) -> Callable[[], None]:
        """Call ``fn(record)`` on the simulation thread for every step; return an unsubscribe.

        The unsubscribe function returns only after any call of ``fn`` in flight finished.
        """
        return self._add(self._record_subs, fn)

    def subscribe_notices(self, fn: EventCallback) -> Callable[[], None]:
        """Call ``fn(event)`` for runner-level events that are not part of a record.

        Examples: an error that paused the run, a live value the simulation refused. Called on
        the thread that caused them.
        """
        return self._add(self._notice_subs, fn)

    def subscribe_reset(self, fn: ResetCallback) -> Callable[[], None]:
        """Call ``fn(params, generation)`` on the simulation thread after every rebuild."""
        return self._add(self._reset_subs, fn)

    def subscribe_params(self, fn: ParamsCallback) -> Callable[[], None]:
        """Call ``fn(params, source)`` whenever the accepted parameters change."""
        return self._add(self._params_subs, fn)

    def _add(self, subs: list, fn: Callable) -> Callable[[], None]:
        with self._lock:
            subs.append(fn)

        def unsubscribe() -> None:
            with self._lock:
                if fn in subs:
                    subs.remove(fn)
            with self._dispatch_lock:
                pass

        return unsubscribe

    # ------------------------------------------------------------------ state
    @property
    def error(self) -> str | None:
        """Message of the failure that paused the run (None when healthy)."""
        with self._lock:
            return self._error

    def snapshot(self) -> Snapshot:
        with self._lock:
            sim = self._sim
            return Snapshot(
                t=sim.t, step=sim.k, mode=sim.mode, playing=self._playing, speed=self._speed,
                measured_speed=self._measured_speed(), slips=self._slips,
                finished=self._finished, diverged=sim.diverged, error=self._error,
                pending=tuple(self._pending_locked()), generation=self._generation,
                n_samples=sim.n_samples, dt=sim.dt, preset=str(self._params["name"]),
            )

    def wait_applied(self, timeout: float = 5.0) -> bool:
        """Wait until every command issued so far is applied and requested steps are done."""
        with self._wake:
            target = self._submitted
            return self._wake.wait_for(
                lambda: self._applied >= target and self._budget == 0, timeout)

    # ------------------------------------------------------------------ internals
    def _touch(self) -> None:
        self._dirty = True
        self._submitted += 1
        self._wake.notify_all()

    def _anchor(self) -> None:
        self._anchor_wall = self._clock()
        self._anchor_t = self._sim.t
        self._meter.clear()

    def _request_reset(self, reason: str, kind: str = "info") -> None:
        self._reset_requested = True
        self._reset_reason = (reason, kind)
        self._budget = 0

    def _measured_speed(self) -> float:
        m = self._meter
        if not self._playing or len(m) < 2:
            return 0.0
        (w0, t0), (w1, t1) = m[0], m[-1]
        return (t1 - t0) / (w1 - w0) if w1 > w0 else 0.0

    def _loop(self) -> None:
        last_yield = self._clock()
        while True:
            try:
                if not self._iterate():
                    return
            except Exception as exc:  # never let the thread die
                self._fail("runner fault", exc)
            now = self._clock()
            if now - last_yield > _YIELD_EVERY_S:
                # Lets threads blocked on the lock in: CPython locks are not fair.
                time.sleep(_YIELD_S)
                last_yield = self._clock()

    def _iterate(self) -> bool:
        """One step or one wait; False when stopped."""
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
            sim = self._sim
            t = sim.t
            try:
                rec = sim.step()
            except Exception as exc:
                self._fail(f"simulation error at t = {t:.2f} s", exc)
                return True
            if self._budget > 0:
                self._budget -= 1
                if self._budget == 0:
                    self._wake.notify_all()
            self._after_step(rec)
            subs = tuple(self._record_subs)
        self._dispatch(rec, subs)
        return True

    def _due(self) -> float | None:
        """Seconds until the next step is due; 0 for now, None when nothing is due."""
        if self._error is not None or self._finished or self._sim.done:
            self._budget = 0
            return None
        if self._budget > 0:
            return 0.0
        if not self._playing:
            return None
        if math.isinf(self._speed):
            return 0.0
        now = self._clock()
        behind = self._anchor_t + (now - self._anchor_wall) * self._speed - self._sim.t
        if behind >= 0.0:
            if behind > self._max_lag * self._speed:
                self._slips += 1
                self._anchor()
            return 0.0
        return -behind / self._speed

    def _after_step(self, rec: StepRecord) -> None:
        sim = self._sim
        now = self._clock()
        if not self._meter or now - self._meter[-1][0] >= 0.02:
            self._meter.append((now, sim.t))
        if sim.diverged:
            text = next((e.text for e in rec.events if e.kind == "divergence"),
                        f"divergence after t = {rec.t:.2f} s")
            self._error = text
            self._playing = False
        elif sim.done:
            self._finished = True
            self._playing = False
        if sim.done:
            self._budget = 0
            self._wake.notify_all()

    def _apply_commands(self) -> None:
        self._dirty = False
        if self._reset_requested:
            self._rebuild()
        if self._live:
            updates = dict(self._live)
            source = ", ".join(dict.fromkeys(self._live_sources))
            self._live.clear()
            self._live_sources.clear()
            try:
                self._sim.set_params(updates, source)
            except ParamError as exc:
                current = self._sim.params
                self._params = self._params.replace({k: current[k] for k in updates})
                self._notice(Event(self._sim.t, self._sim.k, "error",
                                   f"refused by the simulation: {exc}", "WARN"))
        for text, kind, level in self._notes:
            self._sim.note(text, kind, level)
        self._notes.clear()

    def _rebuild(self) -> None:
        self._reset_requested = False
        reason, kind = self._reset_reason
        try:
            sim = Simulation(self._params)
        except Exception as exc:
            self._fail("cannot build the simulation from the current parameters", exc)
            return
        applied = list(self._pending_locked())
        self._sim = sim
        self._live.clear()
        self._live_sources.clear()
        self._error = None
        self._finished = False
        self._generation += 1
        self._anchor()
        text = f"{reason}: restarted at t = 0"
        if applied:
            text += " with " + ", ".join(applied)
        sim.note(text, kind)
        for fn in tuple(self._reset_subs):
            try:
                fn(self._params, self._generation)
            except Exception as exc:
                self._reset_subs.remove(fn)
                self._fail(f"reset subscriber {_name(fn)} failed and was removed", exc)

    def _dispatch(self, rec: StepRecord, subs: tuple[RecordCallback, ...]) -> None:
        with self._dispatch_lock:
            for fn in subs:
                try:
                    fn(rec)
                except Exception as exc:
                    with self._lock:
                        if fn in self._record_subs:
                            self._record_subs.remove(fn)
                    self._fail(f"record subscriber {_name(fn)} failed and was removed", exc)

    def _notify_params(self, subs: tuple[ParamsCallback, ...], params: Params,
                       source: str) -> None:
        for fn in subs:
            try:
                fn(params, source)
            except Exception as exc:
                self._fail(f"parameter subscriber {_name(fn)} failed", exc)

    def _notice(self, event: Event) -> None:
        for fn in tuple(self._notice_subs):
            try:
                fn(event)
            except Exception:
                traceback.print_exc(file=sys.stderr)

    def _fail(self, what: str, exc: BaseException) -> None:
        """Pause, keep the message, tell stderr and the notice subscribers."""
        message = f"{what}: {type(exc).__name__}: {exc}"
        print(f"clmpc runner: {message}", file=sys.stderr)
        traceback.print_exception(exc, file=sys.stderr)
        with self._wake:
            self._error = message
            self._playing = False
            self._budget = 0
            sim = self._sim
            event = Event(sim.t, sim.k, "error", message, "ERROR")
            self._wake.notify_all()
        self._notice(event)


def _name(fn: Callable) -> str:
    return getattr(fn, "__qualname__", None) or repr(fn)
