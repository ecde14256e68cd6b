"""When the next sample is due: play state, step requests, speed and the real-time schedule.

:class:`Pacer` holds no thread and reads no clock: every method that needs the time takes
``now`` (wall-clock seconds, monotonic) and ``t`` (simulated seconds of the next sample), so
it is tested with made-up times. The :class:`~clmpc_app.runner.Runner` asks it, before each
sample, how long to wait (:meth:`Pacer.due`) and tells it, after each sample, that one was
taken (:meth:`Pacer.advanced`).

Schedule: while playing at speed ``s`` the sample at simulated time ``t`` is due at wall time
``anchor_wall + (t - anchor_t) / s``. If the run falls more than ``max_lag`` wall-clock
seconds behind (a slow step, a suspended laptop), the backlog is dropped — the schedule is
re-anchored at the present and the event counted in :attr:`Pacer.slips` — instead of being
caught up in a burst.

Seeking (:meth:`Pacer.seek`, "Run to next event"): paused, yet every sample is due at once
until the runner ends the seek (:meth:`Pacer.end_seek`) or a transport command (play, pause,
requested steps, halt) cancels it; the speed setting is left alone, so Play afterwards goes
on at that speed.
"""

from __future__ import annotations

import math
from collections import deque

from ..core.params import ParamError

SPEED_MIN = 0.1
SPEED_MAX = 10.0
#: Speed factor meaning "as fast as possible".
SPEED_FASTEST = math.inf

#: Wall-clock seconds between two samples of the measured speed, and how many are kept.
_METER_EVERY_S = 0.02
_METER_SAMPLES = 64


def check_speed(speed: float) -> float:
    """Return ``speed`` if it is :data:`SPEED_FASTEST` or within ``SPEED_MIN … SPEED_MAX``.

    Raises
    ------
    ParamError
        Otherwise (also for NaN, booleans and non-numbers).
    """
    if isinstance(speed, bool) or not isinstance(speed, int | float) or math.isnan(speed):
        raise ParamError(f"speed: expected a number, got {speed!r}")
    if math.isinf(speed) and speed > 0:
        return SPEED_FASTEST
    if not SPEED_MIN <= speed <= SPEED_MAX:
        raise ParamError(f"speed {speed:g} is out of range; allowed: {SPEED_MIN:g} … "
                         f"{SPEED_MAX:g}, or as fast as possible")
    return float(speed)


class Pacer:
    """Play state, requested steps and the real-time schedule of one run.

    Parameters
    ----------
    playing
        Start playing (True) or paused.
    speed
        Simulated seconds per wall-clock second, see :func:`check_speed`.
    max_lag
        Wall-clock seconds the run may fall behind before the backlog is dropped.

    Attributes
    ----------
    playing
        True while the run advances on its own.
    budget
        Samples still to take on request (:meth:`request_steps`), played or not.
    seeking
        True while samples are taken as fast as possible until the runner ends the seek.
    speed
        The requested speed factor.
    slips
        How often the backlog was dropped.
    """

    def __init__(self, *, playing: bool = False, speed: float = 1.0,
                 max_lag: float = 1.0) -> None:
        self.playing = playing
        self.budget = 0
        self.seeking = False
        self.speed = check_speed(speed)
        self.max_lag = max_lag
        self.slips = 0
        self._anchor_wall = 0.0
        self._anchor_t = 0.0
        self._meter: deque[tuple[float, float]] = deque(maxlen=_METER_SAMPLES)

    # ------------------------------------------------------------------ commands
    def anchor(self, now: float, t: float) -> None:
        """Start the schedule afresh: the sample at ``t`` is due at ``now``."""
        self._anchor_wall = now
        self._anchor_t = t
        self._meter.clear()

    def play(self, now: float, t: float) -> None:
        """Advance on its own from ``t``, due now; cancels requested steps and a seek."""
        self.playing = True
        self.budget = 0
        self.seeking = False
        self.anchor(now, t)

    def pause(self) -> None:
        """Stop advancing; cancels requested steps and a seek."""
        self.playing = False
        self.budget = 0
        self.seeking = False

    def halt(self) -> None:
        """Stop for a reason of the run's own (its end, an error): paused, nothing requested."""
        self.pause()

    def request_steps(self, n: int) -> None:
        """Pause and take ``n`` more samples as fast as possible; cancels a seek."""
        if n < 1:
            raise ValueError(f"step count must be at least 1, got {n}")
        self.playing = False
        self.seeking = False
        self.budget += int(n)

    def seek(self) -> None:
        """Pause, then take samples as fast as possible until :meth:`end_seek`."""
        self.playing = False
        self.budget = 0
        self.seeking = True
        self._meter.clear()

    def end_seek(self) -> None:
        """The seek reached its goal: paused right after that sample."""
        self.seeking = False

    def set_speed(self, speed: float, now: float, t: float) -> None:
        """Change the speed factor (validated) and re-anchor the schedule."""
        self.speed = check_speed(speed)
        self.anchor(now, t)

    # ------------------------------------------------------------------ the schedule
    def due(self, now: float, t: float) -> float | None:
        """Seconds until the sample at ``t`` is due: 0 for now, None when none is due."""
        if self.budget > 0 or self.seeking:
            return 0.0
        if not self.playing:
            return None
        if math.isinf(self.speed):
            return 0.0
        behind = self._anchor_t + (now - self._anchor_wall) * self.speed - t
        if behind >= 0.0:
            if behind > self.max_lag * self.speed:
                self.slips += 1
                self.anchor(now, t)
            return 0.0
        return -behind / self.speed

    def advanced(self, now: float, t: float) -> bool:
        """One sample was taken; the next is at ``t``. True if the requested steps ran out."""
        m = self._meter
        if not m or now - m[-1][0] >= _METER_EVERY_S:
            m.append((now, t))
        if self.budget > 0:
            self.budget -= 1
            return self.budget == 0
        return False

    def measured_speed(self) -> float:
        """Simulated seconds per wall-clock second over about the last second (0 if paused;
        while seeking, the seek's speed)."""
        m = self._meter
        if not (self.playing or self.seeking) or len(m) < 2:
            return 0.0
        (w0, t0), (w1, t1) = m[0], m[-1]
        return (t1 - t0) / (w1 - w0) if w1 > w0 else 0.0
