"""What a reviewer sees first in a recording: the state lanes and the run summary.

One :class:`RunReview` per recorded run (the main run, each compared run) follows the
batches from one flush to the next:

- the **state lanes** (``rr.StateChange``, shown by a ``StateTimelineView``): the mode on
  :data:`LANE_MODE` ("adaptive" / "MPC"), the history stack's rank on :data:`LANE_RANK`
  ("rank k of m" until "full rank") and the plant on :data:`LANE_PLANT` ("plant 1", then
  "plant 2 (W* changed)", …). A lane gets a row at the run's first sample and one at each
  sample where its state changed, so ``/state/mode`` has one row per switch (plus the first);
  a compared run has its mode lane on ``/state/compare/<controller>/mode``;
- the per-sample **rolls** of its 3D entities (:mod:`.scene`): columns of the batch;
- the **metrics** of the main run, streamed into :class:`~clmpc_app.analysis.metrics.Online`,
  for the :func:`summary_document` on :data:`SUMMARY` that the recorder logs when the run's
  recording closes (a placeholder with the parameters until then). ``clmpc run`` hands the
  metrics it writes to ``--metrics`` instead (:meth:`RunReview.set_metrics`), so both agree.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pyarrow as pa
import rerun as rr

from ...analysis.metrics import Online
from ...core.plant_loader import DEFAULT_PLANT, resolve
from ...core.records import MODE_NAMES, StepRecord, columns
from ...core.text import show
from .layout import LANE_MODE, LANE_PLANT, LANE_RANK, STATE_COMPARE, TIMELINE_STEP, TIMELINE_TIME
from .scene import ROLLS, compared_path, plant_model3d, transform_fields

FULL_RANK = "full rank"



def compared_lane(controller: str) -> str:
    """The mode lane of a compared run."""
    return f"{STATE_COMPARE}/{controller}/mode"


def _rgba(colors: list[int]) -> np.ndarray:
    """0xRRGGBBAA colours as rerun reads them unambiguously (a list of four ints could be
    one colour's four channels: the pendulum's three weights give four rank states)."""
    return np.asarray(colors, dtype=np.uint32)


def lane_static(m: int) -> tuple[tuple[str, Any], ...]:
    """The static ``rr.StateConfiguration`` s (labels and colours of the known states) of a
    plant with m weights."""
    ranks = [f"rank {k} of {m}" for k in range(m)]
    return (
        (LANE_MODE, rr.StateConfiguration(
            values=list(MODE_NAMES.values()), labels=["adaptive (CL-MRAC)", "MPC"],
            colors=_rgba([0x1F77B4FF, 0xFF7F0EFF]))),
        (LANE_RANK, rr.StateConfiguration(
            values=[*ranks, FULL_RANK], labels=[*ranks, f"full rank ({m} of {m})"],
            colors=_rgba([0xBBBBBBFF] * m + [0x2CA02CFF]))),
    )


def compared_lane_static(controller: str, color: str) -> tuple[tuple[str, Any], ...]:
    """The compared run's mode lane: the MPC state in the controller's colour."""
    rgba = int(color[1:7], 16) << 8 | 0xFF
    return ((compared_lane(controller), rr.StateConfiguration(
        values=list(MODE_NAMES.values()), labels=["adaptive", "MPC"],
        colors=_rgba([0xBBBBBBFF, rgba]))),)


@dataclass(frozen=True, slots=True)
class _Outcome:
    """What :meth:`~clmpc_app.analysis.metrics.Online.finish` reads of a run's result."""

    params: Mapping[str, Any]
    diverged: bool
    interrupted: bool
    qp_solves: int
    qp_failures: int
    wall_s: float


class RunReview:
    """Per-run state of the lanes, the 3D rolls and the summary of one recorded run.

    Parameters
    ----------
    params
        The run's parameters.
    controller
        None for the main run; the controller of a compared run (its ghost and mode lane only;
        no summary).
    """

    def __init__(self, params: Mapping[str, Any], controller: str | None = None) -> None:
        self.params = params
        self.controller = controller
        self.m = m = len(params["plant.W"])
        self._columns = columns(m)
        self.axis = plant_model3d(params).axis     # the 3D rolls turn about it
        if controller is None:
            self.rolls: tuple[tuple[str, str], ...] = ROLLS
            self.lanes: tuple[str, ...] = (LANE_MODE, LANE_RANK, LANE_PLANT)
            self.online: Online | None = Online(params)  # type: ignore[arg-type]
        else:
            self.rolls = ((compared_path(controller), "phi"),)
            self.lanes = (compared_lane(controller),)
            self.online = None
        self._last: dict[str, Any] = {}
        self._state: dict[str, str] = {}           # the last state of each lane
        self.comparison: list[str] = []            # the comparison table, at the end
        self._plants = 0
        self._pending: dict[str, list[tuple[int, float, str]]] = {e: [] for e in self.lanes}
        self._diverged = False
        self._qp_failures = 0
        self._qp_solves = 0
        self._t0: float | None = None
        self._metrics: Mapping[str, Any] | None = None

    # ------------------------------------------------------------------ per batch
    def push(self, records: Sequence[StepRecord], src: np.ndarray,
             index: Mapping[str, int]) -> list[tuple[pa.Field, pa.ListArray]]:
        """The batch's transform columns; queues its lane rows and feeds the metrics.

        ``src`` is the batch's source matrix, ``index`` its column of each field name (the
        export columns :func:`~clmpc_app.core.records.columns`, ``step``, …).
        """
        if self._t0 is None:
            self._t0 = time.perf_counter()
        out = [transform_fields(path, src[:, index[name]], self.axis)
               for path, name in self.rolls]
        steps, times = src[:, index["step"]], src[:, index["t"]]
        mode = src[:, index["mode"]]
        self._queue(self.lanes[0], steps, times, mode,
                    lambda v: MODE_NAMES.get(int(v), str(int(v))))
        if self.online is None:
            return out
        rank = src[:, index["rank"]]
        m = self.m
        self._queue(LANE_RANK, steps, times, np.minimum(rank, m),
                    lambda v: FULL_RANK if v >= m else f"rank {int(v)} of {m}")
        self._queue_plant(steps, times, src[:, [index[f"Wtrue{i}"] for i in range(m)]])
        events = [e for r in records if r.events for e in r.events]
        for e in events:
            self._diverged |= e.kind == "divergence"
            self._qp_failures += e.kind == "qp_failure"
        self._qp_solves += int(np.count_nonzero(src[:, index["qp_us"]] > 0.0))
        self.online.add({name: src[:, index[name]] for name in self._columns}, events)
        return out

    def _queue(self, lane: str, steps: np.ndarray, times: np.ndarray, values: np.ndarray,
               label: Any) -> None:
        last = self._last.get(lane, np.nan)
        before = np.concatenate(([last], values[:-1]))
        changed = np.flatnonzero(values != before)   # NaN != NaN: the first row always
        rows = self._pending[lane]
        for i in changed.tolist():
            rows.append((int(steps[i]), float(times[i]), label(values[i])))
        if rows:
            self._state[lane] = rows[-1][2]
        if len(values):
            self._last[lane] = values[-1]

    def _queue_plant(self, steps: np.ndarray, times: np.ndarray, w_true: np.ndarray) -> None:
        last = self._last.get(LANE_PLANT)
        prev = np.vstack((np.full((1, self.m), np.nan) if last is None else last[None, :],
                          w_true[:-1]))
        changed = np.flatnonzero(np.any(w_true != prev, axis=1))
        rows = self._pending[LANE_PLANT]
        for i in changed.tolist():
            self._plants += 1
            text = "plant 1" if self._plants == 1 else f"plant {self._plants} (W* changed)"
            rows.append((int(steps[i]), float(times[i]), text))
        if rows:
            self._state[LANE_PLANT] = rows[-1][2]
        if len(w_true):
            self._last[LANE_PLANT] = w_true[-1].copy()

    def send_snapshot(self, stream: rr.RecordingStream, step: int, t: float) -> None:
        """Send each lane's current state to ``stream`` at sample ``step`` (``t`` s): a file
        started mid-run opens with them (the batch's own rows follow)."""
        for lane, state in self._state.items():
            stream.send_columns(lane, indexes=[
                rr.TimeColumn(TIMELINE_STEP, sequence=[step]),
                rr.TimeColumn(TIMELINE_TIME, duration=np.array(
                    [round(t * 1e9)], dtype="timedelta64[ns]"))],
                columns=rr.StateChange.columns(state=[state]))

    def send(self, streams: Sequence[rr.RecordingStream]) -> None:
        """Send the queued lane rows to every stream and forget them."""
        for lane, rows in self._pending.items():
            if not rows:
                continue
            self._pending[lane] = []
            indexes = [
                rr.TimeColumn(TIMELINE_STEP, sequence=np.array([r[0] for r in rows], np.int64)),
                rr.TimeColumn(TIMELINE_TIME, duration=np.rint(
                    np.array([r[1] for r in rows]) * 1e9).astype("timedelta64[ns]")),
            ]
            columns = rr.StateChange.columns(state=[r[2] for r in rows])
            for stream in streams:
                stream.send_columns(lane, indexes=indexes, columns=columns)

    # ------------------------------------------------------------------ summary
    def set_metrics(self, metrics: Mapping[str, Any]) -> None:
        """Use ``metrics`` (the run's metrics JSON) in the summary instead of the streamed
        ones."""
        self._metrics = metrics

    def metrics(self, interrupted: bool = False) -> Mapping[str, Any] | None:
        """The run's metrics: those set, else the streamed ones (None before any sample)."""
        if self._metrics is not None:
            return self._metrics
        if self.online is None or self.online.n == 0:
            return None
        wall = time.perf_counter() - (self._t0 or time.perf_counter())
        return self.online.finish(_Outcome(  # type: ignore[arg-type]
            self.params, self._diverged, interrupted, self._qp_solves, self._qp_failures,
            wall))


def _f(value: Any, spec: str = ".2f", unit: str = "") -> str:
    return "—" if value is None else f"{value:{spec}}{unit}"


def _times(ts: Sequence[float], unit: str = "s") -> str:
    return ", ".join(f"{t:.2f} {unit}" for t in ts) if ts else "never"


#: Metrics rows of the summary: (label, key, format, unit); ``{x1}``, ``{x2}``, ``{u1}``,
#: ``{u2}``, ``{ud}`` are the plant's symbols and units (:func:`_metric_rows`).
_METRICS: tuple[tuple[str, str, str, str], ...] = (
    ("full rank at", "t_full_rank", ".2f", " {tu}"),
    ("RMS({x1} − r)", "rms_cmd", ".3f", " {u1}"),
    ("RMS before the switch", "rms_cmd_pre", ".3f", " {u1}"),
    ("RMS after it", "rms_cmd_post", ".3f", " {u1}"),
    ("within 2° after it", "frac_within_2deg_post", ".1%", ""),
    ("‖W − W*‖ at the switch", "w_err_at_switch", ".3f", ""),
    ("‖W − W*‖ at the end", "w_err_final", ".3f", ""),
    ("max \\|{x2}\\|", "max_abs_p", ".1f", " {u2}"),
    ("{x2} excess in MPC", "p_excess_max_mpc", ".2f", " {u2}"),
    ("δ excess in MPC", "delta_excess_max_mpc", ".2f", " {ud}"),
    ("time in MPC", "mpc_fraction", ".1%", ""),
    ("QP median / p99", "qp_us_p50", ".0f", " µs"),
)


def _words(plant: Any) -> dict[str, str]:
    """The plant's symbols and units for the summary's templates, markdown-escaped (the
    wing rock's if None)."""
    plant = plant if plant is not None else resolve(DEFAULT_PLANT)
    s1, s2 = plant.states
    words = {"x1": s1.symbol, "x2": s2.symbol, "u1": s1.unit, "u2": s2.unit,
             "ud": plant.input_unit, "tu": plant.time_unit}
    return {k: v.replace("|", "\\|") for k, v in words.items()}


def _metric_rows(plant: Any) -> list[tuple[str, str, str, str]]:
    """:data:`_METRICS` in ``plant``'s symbols and units."""
    md = _words(plant)
    return [(label.format(**md), key, spec, unit.format(**md))
            for label, key, spec, unit in _METRICS]


#: Parameters of the summary (the whole preset is the ``/params`` document).
_PARAMS: tuple[tuple[str, str], ...] = (
    ("duration", "sim.duration"), ("Δt", "sim.dt"), ("command", "command.kind"),
    ("{x2}_max ({u2})", "limits.p_max"), ("δ ({ud})", "limits.delta_min"),
    ("Γ_W, Γ_Wb", "adaptive.gamma_w"), ("stack", "adaptive.stack_size"),
    ("ε_tol, ε_back (rad/s²)", "switch.eps_tol"), ("window", "switch.window"),
    ("MPC", "mpc.horizon"), ("noise", "plant.noise"), ("plant changes", "plant.changes"),
)


def _param(params: Mapping[str, Any], key: str, tu: str = "s") -> str:
    p = params.get
    if key == "limits.delta_min":
        return f"{show(p(key))} … {show(p('limits.delta_max'))}"
    if key == "adaptive.gamma_w":
        return f"{show(p(key))}, {show(p('adaptive.gamma_wb'))}"
    if key == "switch.eps_tol":
        back = show(p("switch.eps_back")) if p("switch.switch_back") else "off"
        return f"{show(p(key))}, {back}"
    if key == "mpc.horizon":
        return f"N_p {show(p(key))} × {show(p('mpc.dt'))} {tu}"
    if key in ("sim.duration", "sim.dt", "switch.window"):
        return f"{show(p(key))} {tu}"
    if key == "plant.changes":
        return str(len(p(key) or ()))
    return show(p(key))


def _params_line(params: Mapping[str, Any], plant: Any = None) -> str:
    md = _words(plant)
    return " · ".join(f"{label.format(**md)} {_param(params, key, md['tu'])}"
                      for label, key in _PARAMS
                      if key in params)


def summary_document(params: Mapping[str, Any], metrics: Mapping[str, Any] | None,
                     run: int = 1, final: bool = True,
                     comparison: Sequence[str] = ()) -> rr.TextDocument:
    """The run summary (markdown): what the run was (preset, description, the headline
    parameters in one line), how it did (the verdict and the metrics table), and the
    comparison table of ``clmpc run --compare``. ``metrics`` None (or ``final`` False): the
    run is still being recorded."""
    name = params.get("name", "?")
    lines = [f"# {name} · {params.get('controller', '?')} · run {run}", ""]
    desc = params.get("description")
    if desc:
        lines += [f"*{desc}*", ""]
    plant = getattr(params, "plant", None)
    tu = _words(plant)["tu"]
    if plant is not None and params.get("plant.model") != DEFAULT_PLANT:
        lines += [f"**Plant:** `{plant.name}`, {plant.m} weights W on "
                  f"[{', '.join(plant.terms)}] (series W0 … W{plant.m - 1}; the *Parameters* "
                  f"tab says which is which; time in {plant.time_unit}).", ""]
    if metrics is None or not final:
        lines += ["**Metrics:** the run is being recorded; its metrics are written here when "
                  "the recording closes.", ""]
    else:
        m = metrics
        state = "DIVERGED" if m.get("diverged") else \
            "interrupted" if m.get("interrupted") else "complete"
        lines += [
            f"**{state}**: {m['duration_s']:.2f} {tu} simulated, {m['steps']} samples; switches "
            f"to MPC at {_times(m['switch_times'], tu)}; back to adaptive: "
            f"{_times(m['switch_back_times'], tu)}; QP {m['qp_solves']} solves, "
            f"{m['qp_failures']} failures.", ""]
        cells = []
        for label, key, spec, unit in _metric_rows(plant):
            value = _f(m.get(key), spec, unit)
            if key == "qp_us_p50":
                value += f" / {_f(m.get('qp_us_p99'), spec, unit)}"
            cells.append(f"{label} | {value}")
        half = (len(cells) + 1) // 2      # two metrics a row: the table fits the view
        left, right = cells[:half], cells[half:] + [" | "]
        lines += ["| metric | value | metric | value |", "| --- | --- | --- | --- |"]
        lines += [f"| {a} | {b} |" for a, b in zip(left, right, strict=False)]
        lines.append("")
    lines += [f"**Parameters:** {_params_line(params, plant)}. The whole preset (TOML) is the "
              "`/params` document (tab *Parameters*).", ""]
    if comparison:
        lines += ["**Compared on the same plant, command and noise:**", "", "```",
                  *comparison, "```", ""]
    return rr.TextDocument("\n".join(lines) + "\n", media_type=rr.MediaType.MARKDOWN)
