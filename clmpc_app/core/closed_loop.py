"""The closed loop of Fig. 1, one sample a step: measure → controller → record → learn → plant.

:class:`Simulation` wires the blocks of the core and advances one sample per
:meth:`Simulation.step`, returning a :class:`~clmpc_app.core.records.StepRecord`; a
background thread can drive it, and :func:`run` drives it to the end. Internally everything
is in radians; records are in the user's units (degrees, see docs/paper-reading.md).

Per step k (t = k·dt):

1. scheduled true-plant changes; measurement x̃ = x + noise (:mod:`.plant`);
2. derivative estimate Δ̂ and smoothed state x̂_j for the sample j ``lag`` steps back
   (:mod:`.estimator`); its switch residual Wᵀφ(x̂_j) − Δ̂_j goes to the supervisor and the
   point (φ(x̂_j), Δ̂_j) is offered to the history stack (:mod:`.history_stack`);
3. the controller (:mod:`.controller`): switch decision with bumpless transfer, and δ_cmd by
   eq. (6) or eq. (12) with the MPC (:mod:`.mpc`);
4. the record; then the adaptive law (:mod:`.adaptive_law`), the plant (RK4, δ held), the
   reference model and the input integral; finally the divergence check.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .adaptive_law import STACK_CONTROLLERS
from .command import Chirp, command_signal
from .controller import Controller
from .estimator import make_estimator
from .history_stack import HistoryStack, StackSettings
from .mpc import IncrementalMPC
from .params import SPEC_BY_KEY, ParamError, Params
from .plant import Plant, PlantSettings, dot_kernel
from .plant_model import PlantError
from .records import Event, EventKind, StackView, StepRecord, Trace
from .supervisor import Supervisor
from .text import show

DEG = 180.0 / math.pi
RAD = math.pi / 180.0

#: Weights beyond this magnitude mean the learning law itself diverged (explicit Euler is
#: unstable once dt·Γ·λ_max(Σ z zᵀ)/p > 2, e.g. far outside the flight envelope).
W_LIMIT = 1e6

_NO_TRUTH = (0.0, 0.0, 0.0)   # what an estimator that does not need the truth is given


class SimulationError(Exception):
    """The simulation cannot continue (already finished, or an internal fault)."""


def command_samples(params: Params, n_samples: int) -> list[float]:
    """r(k·dt) for every sample, rad (preset section ``[command]``)."""
    chirp = None
    if params["command.kind"] == "chirp":
        chirp = Chirp(params["command.amplitude"] * RAD, params["command.f0"],
                      params["command.f1"], params["command.t_start"], params["command.t_end"])
    segments = [(a, b, c * RAD) for a, b, c in params["command.segments"]]
    times = np.arange(n_samples) * params["sim.dt"]
    return command_signal(times, segments, chirp).tolist()


class Simulation:
    """One closed-loop run of the architecture of Fig. 1 on the plant ``params.plant``.

    Parameters
    ----------
    params
        Validated parameters; see :mod:`clmpc_app.core.params`.

    Attributes
    ----------
    k
        Index of the next sample to emit.
    n_samples
        duration/dt + 1.
    done
        True once every sample was emitted, or the run diverged.
    diverged
        True if the state left its physical bounds or became non-finite.
    plant, stack, estimator, control
        The blocks of Fig. 1.
    """

    def __init__(self, params: Params) -> None:
        self.params = params
        self.dt = dt = params["sim.dt"]
        self.n_samples = int(round(params["sim.duration"] / dt)) + 1
        self.k = 0
        self.done = False
        self.diverged = False
        self.wall_s = 0.0
        self._pending: list[Event] = []
        x0 = params["sim.x0"]
        x0_rad = (x0[0] * RAD, x0[1] * RAD)
        self.model = model = params.plant
        self._basis = model.basis
        self._uncertainty = model.uncertainty
        self._dot = dot_kernel(model.m)
        self.plant = Plant(PlantSettings.from_params(params), x0_rad, params["sim.seed"],
                           params["plant.changes"], model)
        self._phi_limit = params["sim.phi_limit"] * RAD
        self._p_limit = params["sim.p_limit"] * RAD
        self._r = command_samples(params, self.n_samples)
        self._times = [round(k * dt, 9) for k in range(self.n_samples)]
        self.stack = HistoryStack.from_settings(StackSettings.from_params(params), model.m)
        self.estimator = make_estimator(params)
        self._records = params["controller"] in STACK_CONTROLLERS
        self.control = Controller(params, self.stack, x0_rad)
        self._integral = 0.0                 # ∫δ dt of the applied input, rad/s
        self._stack_version = -1             # stack version the last StackView showed
        self._full_rank = False              # the stack's rank has reached m this run

    # ------------------------------------------------------------------ views
    @property
    def controller(self) -> str:
        """The controller's kind (``clmpc``, ``clmrac``, ``mrac`` or ``baseline``)."""
        return self.control.kind

    @property
    def mode(self) -> int:
        return self.control.mode

    @property
    def w(self) -> tuple[float, ...]:
        """Current weight estimate W."""
        return self.control.w

    @property
    def phi(self) -> float:
        """True roll angle of the next sample, rad."""
        return self.plant.phi

    @property
    def p(self) -> float:
        """True roll rate of the next sample, rad/s."""
        return self.plant.p

    @property
    def mpc(self) -> IncrementalMPC | None:
        return self.control.mpc

    @property
    def supervisor(self) -> Supervisor:
        return self.control.supervisor

    @property
    def qp_solves(self) -> int:
        return self.control.qp_solves

    @property
    def qp_failures(self) -> int:
        return self.control.qp_failures

    @property
    def mpc_every(self) -> int:
        """Simulation steps per MPC interval (Δt_MPC / Δt)."""
        return self.control.mpc_every

    @property
    def t(self) -> float:
        """Time of the next sample, s."""
        return self.k * self.dt

    # ------------------------------------------------------------------ configuration
    def set_params(self, updates: Mapping[str, Any], source: str = "user") -> list[Event]:
        """Apply live-tunable values at the next step; return one event per changed value.

        What each key retunes is declared in the parameter spec (``ParamSpec.retunes``).

        Raises
        ------
        ParamError
            If a key is unknown, not live-tunable, or a value is invalid; nothing is applied.
        """
        for key in updates:
            spec = SPEC_BY_KEY.get(key)
            if spec is not None and not spec.live:
                raise ParamError(f"{key} cannot change while running; it is applied on Reset")
        new = self.params.replace(updates)
        events = []
        t = self.k * self.dt
        blocks: set[str] = set()
        for key in updates:
            old, val = self.params[key], new[key]
            blocks.update(SPEC_BY_KEY[key].retunes)
            if old != val:
                kind: EventKind = "plant_change" if key == "plant.W" else "param_change"
                events.append(Event(t, self.k, kind, f"{key}: {show(old)} -> {show(val)}"
                                    f" ({source})"))
        self.params = new
        if "plant" in blocks:
            self.plant.settings = PlantSettings.from_params(new)
        if "history_stack" in blocks:
            self.stack.retune(StackSettings.from_params(new))
        self.control.retune(new, frozenset(blocks))
        self._pending.extend(events)
        return events

    def note(self, event_text: str, kind: str = "info", level: str = "INFO") -> Event:
        """Attach an external event (e.g. a preset load) to the next record."""
        ev = Event(self.k * self.dt, self.k, kind, event_text, level)  # type: ignore[arg-type]
        self._pending.append(ev)
        return ev

    # ------------------------------------------------------------------ the loop
    def step(self) -> StepRecord:
        """Emit the sample at t = k·dt and advance the closed loop to t + dt."""
        if self.done:
            raise SimulationError("the simulation has finished; reset it to run again")
        try:
            return self._step()
        except (PlantError, SimulationError):
            raise
        except Exception as exc:
            if self.model.__module__.startswith("clmpc_app."):
                raise                        # our own fault: keep the traceback
            self.done = True
            raise PlantError(f"plant {self.model.name} failed at t = {self.t:.2f} s: "
                             f"{type(exc).__name__}: {exc}") from None

    def _step(self) -> StepRecord:
        t0 = time.perf_counter()
        k, dt, plant, control = self.k, self.dt, self.plant, self.control
        t = self._times[k]
        events = self._pending
        self._pending = []
        self._plant_changes(t, k, events)
        phi, p = plant.phi, plant.p
        phi_m, p_m = plant.measure()
        r = self._r[k]
        self._observe(phi, p, phi_m, p_m)
        if not self._full_rank and self.stack.full_rank:
            self._full_rank = True
            events.append(Event(t, k, "full_rank", f"history stack full rank "
                                f"({self.stack.rank}): σ-modification off"))
        delta_cmd, nu_ad, prediction, qp_us = control.command(t, k, phi_m, p_m, r, events)
        cs = control.settings
        delta = cs.actuate(delta_cmd)
        stack, ref = self.stack, control.ref
        rec = StepRecord(
            k, t, phi * DEG, p * DEG, phi_m * DEG, p_m * DEG, ref.phi * DEG, ref.p * DEG,
            r * DEG, delta * DEG, delta_cmd * DEG, nu_ad * DEG, control.w,
            plant.settings.w_true, control.mode, stack.rank, stack.sigma_min,
            control.supervisor.rms, qp_us, cs.d_min * DEG, cs.d_max * DEG, cs.p_max * DEG,
            stack.count, tuple(events) if events else (), prediction,
            self._stack_view() if stack.version != self._stack_version else None,
        )
        control.learn()
        plant.advance(delta, dt)
        control.advance(r)
        self._integral += delta * dt
        self.k = k + 1
        if self.k >= self.n_samples:
            self.done = True
        self._check_divergence(rec, t, k)
        self.wall_s += time.perf_counter() - t0
        return rec

    def _stack_view(self) -> StackView:
        """The stack as recorded, after a change (deg)."""
        stack = self.stack
        self._stack_version = stack.version
        n = stack.count
        return StackView(tuple((stack.states[0, :n] * DEG).tolist()),
                         tuple((stack.states[1, :n] * DEG).tolist()),
                         stack.newest if n else -1, stack.replaced and n > 0,
                         stack.gram_lambda_min())

    def _plant_changes(self, t: float, k: int, events: list[Event]) -> None:
        """Apply the scheduled true-plant changes due at ``t``."""
        for w_new in self.plant.due_changes(t):
            events.append(Event(t, k, "plant_change",
                                f"plant change: W* -> {show(w_new)} (scheduled)"))
            self.params = self.params.with_validated({"plant.W": w_new})
            self.plant.set_true_weights(w_new)

    def _observe(self, phi: float, p: float, phi_m: float, p_m: float) -> None:
        """Derivative estimate Δ̂_j and smoothed state x̂_j of the lagged sample j; the switch
        residual Wᵀφ(x̂_j) − Δ̂_j and the stack offer (φ(x̂_j), Δ̂_j)."""
        est = self.estimator
        truth = ((phi, p, self._uncertainty(phi, p, self.plant.settings.w_true))
                 if est.needs_truth else _NO_TRUTH)
        sample = est.push(phi_m, p_m, p_m - self._integral, self.control.w, truth)
        if sample is None:
            return
        dhat, phj, pj = sample
        bj = self._basis(phj, pj)
        self.control.supervisor.push(self._dot(self.control.w, bj) - dhat,
                                     DEG * math.hypot(phj, pj))
        if self._records:
            self.stack.offer(bj, dhat, (phj, pj))

    def _check_divergence(self, rec: StepRecord, t: float, k: int) -> None:
        """Stop the run if the state or the weights left their bounds (or are NaN)."""
        phi_ok = abs(self.plant.phi) <= self._phi_limit and abs(self.plant.p) <= self._p_limit
        w = self.control.w
        if phi_ok and self._dot(w, w) <= W_LIMIT * W_LIMIT:  # NaN fails both
            return
        if not phi_ok and not (math.isfinite(self.plant.phi) and math.isfinite(self.plant.p)) \
                and not self.model.__module__.startswith("clmpc_app."):
            self.done = True                # a plugin's NaN is its fault, not a divergence
            raise PlantError(f"plant {self.model.name} returned a non-finite state after "
                             f"t = {t:.2f} s (basis or integrator gave NaN or inf)")
        self.diverged = True
        self.done = True
        what = (f"weights left their bounds (|W| <= {W_LIMIT:g})" if phi_ok
                else f"state left its bounds (|phi| <= {self._phi_limit * DEG:g} deg, "
                     f"|p| <= {self._p_limit * DEG:g} deg/s)")
        rec.events = rec.events + (Event(
            t + self.dt, k + 1, "divergence",
            f"divergence: {what} after t = {t:.2f} s; run stopped", "ERROR"),)


@dataclass(slots=True)
class RunResult:
    """A finished run: its parameters, trace (columns and events) and timing.

    ``qp_us`` holds the time of every QP solve, µs, when the trace keeps its columns (a
    streaming trace hands them to its sinks in the ``qp_us`` column instead).
    """

    params: Params
    trace: Trace
    diverged: bool
    wall_s: float
    qp_solves: int
    qp_failures: int
    qp_us: list[float] = field(default_factory=list)
    interrupted: bool = False

    @property
    def columns(self) -> dict[str, np.ndarray]:
        """The columns of a kept trace (:meth:`Trace.columns`)."""
        return self.trace.columns()


class SampleBudgetError(ParamError):
    """A run would keep more samples than its budget allows (``run(max_samples=...)``)."""

    def __init__(self, samples: int, budget: int) -> None:
        self.samples = samples
        self.budget = budget
        super().__init__(f"the run has {samples:,} samples (sim.duration / sim.dt + 1), more "
                         f"than the sample budget of {budget:,}; raise sim.dt or shorten "
                         "sim.duration")


def sample_count(params: Params) -> int:
    """Samples a run of ``params`` emits: sim.duration / sim.dt + 1 (t = 0 … T)."""
    return int(round(params["sim.duration"] / params["sim.dt"])) + 1


def run(params: Params, on_record: Callable[[StepRecord], None] | None = None,
        progress: Callable[[int, int], None] | None = None,
        stop_on_interrupt: bool = False, trace: Trace | None = None,
        max_samples: int | None = None) -> RunResult:
    """Run ``params`` to the end (or to divergence).

    Parameters
    ----------
    params
        Validated parameters.
    on_record
        Called with every record, e.g. a recorder.
    progress
        Called as ``progress(k, n_samples)`` about every 1 % of the run.
    stop_on_interrupt
        If True, a KeyboardInterrupt (Ctrl-C, or SIGTERM turned into one) ends the run
        early with ``interrupted = True`` instead of propagating.
    trace
        Where the samples go: by default a :class:`Trace` that keeps them; pass a streaming
        one (``Trace(keep=False, sinks=...)``) to hand them out in chunks instead. It is
        flushed before the result is returned, also when the run is interrupted.
    max_samples
        Refuse, before anything is set up, a run of more samples than this.

    Raises
    ------
    SampleBudgetError
        If the run has more than ``max_samples`` samples.
    """
    n = sample_count(params)
    if max_samples is not None and n > max_samples:
        raise SampleBudgetError(n, max_samples)
    sim = Simulation(params)
    if trace is None:
        trace = Trace()
    qp_us: list[float] = []
    keep_qp = trace.keep
    every = max(1, sim.n_samples // 100)
    interrupted = False
    try:
        while not sim.done:
            rec = sim.step()
            trace.append(rec)
            if keep_qp and rec.qp_us > 0.0:
                qp_us.append(rec.qp_us)
            if on_record is not None:
                on_record(rec)
            if progress is not None and rec.step % every == 0:
                progress(rec.step + 1, sim.n_samples)
    except KeyboardInterrupt:
        if not stop_on_interrupt:
            raise
        interrupted = True
    trace.flush()
    if progress is not None and not interrupted:
        progress(sim.n_samples if not sim.diverged else sim.k, sim.n_samples)
    return RunResult(sim.params, trace, sim.diverged, sim.wall_s, sim.qp_solves,
                     sim.qp_failures, qp_us, interrupted)
