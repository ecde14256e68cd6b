"""The runner's compared runs: other controllers beside the main run, in lockstep.

A :class:`ComparedRuns` holds one :class:`~clmpc_app.core.closed_loop.Simulation` per compared
controller, each built from the main run's parameters with only the controller replaced
(:func:`clmpc_app.analysis.compare.variant`): the same plant, command, x(0) and noise sequence (the
noise generator is seeded by ``sim.seed`` in every run alike). The
:class:`~clmpc_app.runner.Runner` steps them right after each step of the main run
(:meth:`ComparedRuns.step`) and hands them the live values that mean something for their
controller (:meth:`ComparedRuns.set_params`, :func:`clmpc_app.analysis.compare.applies_to`), so each
compared run gives exactly the records of its own single run.

Failure policy: a compared run never stops the main run. One that diverges stops on its own
(state ``"diverged"``); one whose simulation raises (when built, stepped or retuned) is
dropped (state ``"failed"``); either way a notice says so. The next rebuild (Reset, preset
load, a new comparison) builds every compared run afresh.

Like :mod:`clmpc_app.runner.staging` it holds no thread and no lock: the runner calls it
under its own lock.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

from ..analysis import compare
from ..core.closed_loop import Simulation
from ..core.params import ParamError, Params
from ..core.records import Event, StepRecord

#: What a compared run is doing.
ComparedState = Literal["running", "finished", "diverged", "failed"]

#: Turns a failure into its one-line message (and reports it, e.g. on stderr).
Reporter = Callable[[str, BaseException], str]


@dataclass(frozen=True, slots=True)
class ComparedStatus:
    """One compared run as the UI shows it.

    Attributes
    ----------
    controller
        Its controller.
    state
        ``"running"``, ``"finished"`` (reached the end with the main run), ``"diverged"``
        (stopped on its own) or ``"failed"`` (its simulation raised; dropped).
    t
        Time of its next sample, s (where it stopped, once stopped).
    message
        Why it stopped (empty while running or finished).
    """

    controller: str
    state: ComparedState
    t: float
    message: str = ""


class _Run:
    __slots__ = ("controller", "message", "sim", "state", "t")

    def __init__(self, controller: str, sim: Simulation | None) -> None:
        self.controller = controller
        self.sim = sim
        self.state: ComparedState = "running" if sim is not None else "failed"
        self.message = ""
        self.t = 0.0

    def fail(self, message: str, t: float) -> None:
        self.state, self.message, self.t, self.sim = "failed", message, t, None


class ComparedRuns:
    """The compared simulations of one run of the main simulation.

    Parameters
    ----------
    params
        The main run's parameters (the accepted ones at the rebuild).
    controllers
        Compared controllers, none of them the main one (validated by the caller with
        :func:`clmpc_app.analysis.compare.parse_controllers`).
    simulation
        Builds each simulation (``Simulation``, or a test's fault-injecting subclass).
    report
        Turns a failure into its message (the runner's: it prints the traceback on stderr).

    Attributes
    ----------
    notices
        Events about runs that could not be built; the runner publishes and clears them.
    """

    def __init__(self, params: Params, controllers: Sequence[str],
                 simulation: Callable[[Params], Simulation], report: Reporter) -> None:
        self._report = report
        self._runs: list[_Run] = []
        self.notices: list[Event] = []
        for ctrl in controllers:
            try:
                run = _Run(ctrl, simulation(compare.variant(params, ctrl)))
            except Exception as exc:
                run = _Run(ctrl, None)
                run.message = report(f"compared run {ctrl} cannot be built and was dropped",
                                     exc)
                self.notices.append(Event(0.0, 0, "error", run.message, "ERROR"))
            self._runs.append(run)

    @property
    def controllers(self) -> tuple[str, ...]:
        """Every compared controller of this run, in the order asked for (stopped ones too)."""
        return tuple(run.controller for run in self._runs)

    def __bool__(self) -> bool:
        return bool(self._runs)

    def simulation(self, controller: str) -> Simulation | None:
        """The compared run's simulation (None if it failed)."""
        return next((r.sim for r in self._runs if r.controller == controller), None)

    def statuses(self) -> tuple[ComparedStatus, ...]:
        return tuple(ComparedStatus(r.controller, r.state,
                                    r.sim.t if r.sim is not None else r.t, r.message)
                     for r in self._runs)

    def step(self) -> tuple[list[tuple[str, StepRecord]], list[Event]]:
        """One sample of every compared run still running.

        Returns
        -------
        records
            ``(controller, record)`` per run that took the sample, in the order asked for.
        notices
            One event per run that diverged or failed at this sample.
        """
        records: list[tuple[str, StepRecord]] = []
        notices: list[Event] = []
        for run in self._runs:
            sim = run.sim
            if sim is None or run.state != "running":
                continue
            t, k = sim.t, sim.k
            try:
                rec = sim.step()
            except Exception as exc:
                run.fail(self._report(f"compared run {run.controller} failed at t = {t:.2f} s "
                                      "and was dropped", exc), t)
                notices.append(Event(t, k, "error", run.message, "ERROR"))
                continue
            records.append((run.controller, rec))
            if sim.diverged:
                run.state = "diverged"
                run.message = (f"compared run {run.controller} diverged at t = {rec.t:.2f} s; "
                               "it stopped, the main run goes on")
                notices.append(Event(rec.t, rec.step, "divergence", run.message, "WARN"))
            elif sim.done:
                run.state = "finished"
        return records, notices

    def set_params(self, updates: Mapping[str, Any], source: str) -> list[Event]:
        """Hand each running compared run the live values that mean something for it.

        Returns
        -------
        list[Event]
            Notices: a run that refused its values keeps its old ones; one whose simulation
            raised otherwise is dropped.
        """
        notices: list[Event] = []
        for run in self._runs:
            sim = run.sim
            if sim is None or run.state != "running":
                continue
            mine = compare.live_updates(updates, run.controller)
            if not mine:
                continue
            t, k = sim.t, sim.k
            try:
                sim.set_params(mine, source)
            except ParamError as exc:
                notices.append(Event(t, k, "error", f"compared run {run.controller} refused "
                                     f"{', '.join(mine)}: {exc}", "WARN"))
            except Exception as exc:
                run.fail(self._report(f"compared run {run.controller} failed to take "
                                      f"{', '.join(mine)} and was dropped", exc), t)
                notices.append(Event(t, k, "error", run.message, "ERROR"))
        return notices
