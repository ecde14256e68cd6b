"""Controllers side by side: the paper's comparison of CL-MPC with CL-MRAC, MRAC and a baseline.

A comparison runs the preset's own controller (the *main* run) and each compared controller on
the same plant, command, initial state and noise sequence: every run is the preset with only
``controller`` replaced, so each compared run gives exactly the records of its own single run
(the noise generator is seeded by ``sim.seed`` in every run alike). The split time ``t_split``
is the main run's first switch to MPC (None if it never switches); the comparison table and
the ``*_after`` metrics are taken over t ≥ t_split.

:class:`Lockstep` advances several simulations one sample at a time, for the dashboard;
:func:`run_comparison` runs them to the end, for ``clmpc run --compare``.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..core.closed_loop import RunResult, Simulation, run
from ..core.params import CONTROLLERS, ParamError, Params, get_spec
from ..core.records import StepRecord
from ..core.text import fixed, percent
from . import metrics

#: Keys that mean something only for some controllers; every other key applies to all.
_ONLY_FOR: dict[str, tuple[str, ...]] = {
    "switch.": ("clmpc",),
    "mpc.": ("clmpc",),
    "adaptive.gamma_wb": ("clmpc", "clmrac"),
    "adaptive.stack_size": ("clmpc", "clmrac"),
    "adaptive.rank_tol": ("clmpc", "clmrac"),
    "adaptive.novelty_tol": ("clmpc", "clmrac"),
    "adaptive.normalize": ("clmpc", "clmrac"),
    "adaptive.derivative": ("clmpc", "clmrac"),
    "adaptive.": ("clmpc", "clmrac", "mrac"),
}
_ALWAYS = ("adaptive.K", "adaptive.w0")   # the feedback gain and W(0) shape every controller


def applies_to(key: str, controller: str) -> bool:
    """True if ``key`` changes what ``controller`` does (e.g. ``mpc.*`` only for clmpc)."""
    if key in _ALWAYS:
        return True
    for prefix, owners in _ONLY_FOR.items():
        if key == prefix or (prefix.endswith(".") and key.startswith(prefix)):
            return controller in owners
    return True


def live_updates(updates: Mapping[str, Any], controller: str) -> dict[str, Any]:
    """The part of ``updates`` that means something for ``controller`` (:func:`applies_to`)."""
    return {k: v for k, v in updates.items() if applies_to(k, controller)}


def ignored_by(key: str, controllers: Iterable[str]) -> tuple[str, ...]:
    """Those of ``controllers`` that ``key`` means nothing for (e.g. ``mpc.*`` for mrac)."""
    return tuple(c for c in controllers if not applies_to(key, c))


def parse_controllers(text: str | Iterable[str], main: str) -> tuple[str, ...]:
    """The compared controllers of ``--compare CTRL[,CTRL...]``, in the order given.

    Raises
    ------
    ParamError
        For an unknown, repeated or empty name, or the main controller itself.
    """
    names = [n.strip() for n in (text.split(",") if isinstance(text, str) else text)]
    if not names or any(not n for n in names):
        raise ParamError(f"--compare: expected a comma-separated list of controllers from "
                         f"{', '.join(CONTROLLERS)}")
    seen: list[str] = []
    for name in names:
        if name not in CONTROLLERS:
            raise ParamError(f"--compare: unknown controller {name!r}; allowed: "
                             f"{', '.join(c for c in CONTROLLERS if c != main)}")
        if name == main:
            raise ParamError(f"--compare: {name!r} is the preset's own controller (the main "
                             "run); list only the others")
        if name in seen:
            raise ParamError(f"--compare: {name!r} is listed twice")
        seen.append(name)
    return tuple(seen)


def compared_export(path: Path, controller: str) -> Path:
    """``F.npz`` → ``F.<controller>.npz``: where ``--export`` puts a compared run."""
    return path.with_name(f"{path.stem}.{controller}{path.suffix}")


def variant(params: Params, controller: str) -> Params:
    """The preset with only its controller replaced."""
    get_spec("controller")
    return params.replace({"controller": controller})


def t_split_of(result: RunResult) -> float | None:
    """The main run's first switch to MPC, s (None without one)."""
    return next((e.t for e in result.trace.events if e.kind == "switch_to_mpc"), None)


def after_split(columns: dict[str, np.ndarray], params: Params, t_split: float | None
                ) -> dict[str, Any]:
    """Table values over t ≥ ``t_split`` (the whole run when there is no split).

    Returns ``rms_cmd_after`` (deg) and ``frac_within_2deg_after`` (None without a split, the
    contract's convention), and for the table also the roll-rate and input excesses (deg/s,
    deg/s²) and the final ‖W − W*‖ over the same span.
    """
    t = columns["t"]
    mask = t >= t_split - 1e-9 if t_split is not None else np.ones(len(t), dtype=bool)
    err = (columns["phi"] - columns["r"])[mask]
    p_ex = np.maximum(np.abs(columns["p"][mask]) - params["limits.p_max"], 0.0)
    d_cmd = columns["delta_cmd"][mask]
    d_ex = np.maximum(np.maximum(d_cmd - params["limits.delta_max"],
                                 params["limits.delta_min"] - d_cmd), 0.0)
    m = params.plant.m
    w = np.stack([columns[f"W{i}"] for i in range(m)], axis=1)
    w_true = np.stack([columns[f"Wtrue{i}"] for i in range(m)], axis=1)
    defined = t_split is not None and err.size > 0
    return {
        "rms_cmd_after": float(np.sqrt(np.mean(err * err))) if defined else None,
        "frac_within_2deg_after": float(np.mean(np.abs(err) <= 2.0)) if defined else None,
        "p_excess_max_after": float(p_ex.max()) if p_ex.size else None,
        "delta_excess_max_after": float(d_ex.max()) if d_ex.size else None,
        "w_err_final": float(np.linalg.norm(w[-1] - w_true[-1])) if len(t) else None,
    }


@dataclass(slots=True)
class ComparedRun:
    """One controller's run in a comparison: its result and metrics (with ``*_after``)."""

    controller: str
    result: RunResult
    metrics: dict[str, Any]
    table: dict[str, Any]


@dataclass(slots=True)
class Comparison:
    """The main run first, then the compared ones in the order asked for."""

    t_split: float | None
    runs: list[ComparedRun]

    def document(self) -> dict[str, Any]:
        """The ``--metrics`` JSON of a comparison: ``{"t_split": …, "runs": [...]}``."""
        return {"t_split": self.t_split, "runs": [r.metrics for r in self.runs]}

    def table(self) -> str:
        """The comparison as a plain-text table (one row per controller)."""
        since = f"t >= {self.t_split:.2f} s" if self.t_split is not None else "whole run"
        head = ("controller", "RMS(phi-r) deg", "within 2 deg", "p excess deg/s",
                "delta excess", "|W-W*|", "")
        rows = [head]
        for run_ in self.runs:
            row = run_.table
            rows.append((
                run_.controller, fixed(row["rms"]), percent(row["within"]),
                fixed(row["p_excess_max_after"]), fixed(row["delta_excess_max_after"]),
                fixed(row["w_err_final"], 3),
                f"diverged at {run_.metrics['duration_s']:.2f} s" if run_.result.diverged
                else ""))
        widths = [max(len(r[i]) for r in rows) for i in range(len(head))]
        lines = [f"comparison since the split ({since}, the main run's first switch to MPC)"
                 if self.t_split is not None else
                 "comparison over the whole run (the main run never switches to MPC)"]
        for i, row in enumerate(rows):
            lines.append("  ".join(c.ljust(w) if j in (0, len(row) - 1) else c.rjust(w)
                                   for j, (c, w) in enumerate(zip(row, widths, strict=True)))
                         .rstrip())
            if i == 0:
                lines.append("  ".join("-" * w for w in widths))
        return "\n".join(lines)


def run_comparison(params: Params, others: Sequence[str],
                   on_record: Callable[[str, StepRecord], None] | None = None,
                   stop_on_interrupt: bool = False) -> Comparison:
    """Run the preset's controller, then each of ``others``, to the end.

    Parameters
    ----------
    params
        The preset (its ``controller`` is the main run).
    others
        Compared controllers, validated by :func:`parse_controllers`.
    on_record
        Called as ``on_record(controller, record)`` for every record of every run.
    """
    main = params["controller"]
    results: list[tuple[str, RunResult]] = []
    for ctrl in (main, *others):
        p = params if ctrl == main else variant(params, ctrl)
        hook = None if on_record is None else (lambda rec, c=ctrl: on_record(c, rec))
        results.append((ctrl, run(p, on_record=hook, stop_on_interrupt=stop_on_interrupt)))
        if results[-1][1].interrupted:
            break
    t_split = t_split_of(results[0][1])
    runs = []
    for ctrl, result in results:
        extra = after_split(result.columns, result.params, t_split)
        m = metrics.compute(result)
        m["rms_cmd_after"] = extra["rms_cmd_after"]
        m["frac_within_2deg_after"] = extra["frac_within_2deg_after"]
        table = {**extra, "rms": extra["rms_cmd_after"] if t_split is not None else m["rms_cmd"],
                 "within": extra["frac_within_2deg_after"] if t_split is not None
                 else float(np.mean(np.abs(result.columns["phi"] - result.columns["r"]) <= 2.0))}
        runs.append(ComparedRun(ctrl, result, m, table))
    return Comparison(t_split, runs)


class Lockstep:
    """The main simulation and compared ones, advanced one sample at a time together.

    Parameters
    ----------
    params
        The main run's parameters.
    others
        Compared controllers.
    """

    def __init__(self, params: Params, others: Sequence[str] = ()) -> None:
        self.main = params["controller"]
        self.sims: dict[str, Simulation] = {self.main: Simulation(params)}
        for ctrl in parse_controllers(others, self.main) if others else ():
            self.sims[ctrl] = Simulation(variant(params, ctrl))

    @property
    def done(self) -> bool:
        """True once the main run is done (compared runs that diverge stop on their own)."""
        return self.sims[self.main].done

    def step(self) -> dict[str, StepRecord]:
        """One sample of every run that has not finished."""
        return {c: sim.step() for c, sim in self.sims.items() if not sim.done}

    def set_params(self, updates: dict[str, Any], source: str = "user") -> dict[str, list[str]]:
        """Apply live values to every run they mean something for; return, per controller,
        the keys it ignored."""
        ignored: dict[str, list[str]] = {}
        for ctrl, sim in self.sims.items():
            mine = live_updates(updates, ctrl)
            ignored[ctrl] = [k for k in updates if k not in mine]
            if mine:
                sim.set_params(mine, source)
        return ignored
