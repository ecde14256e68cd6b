"""The paper's Figs. 2–5 from any run: ``clmpc figures PRESET|RUN.npz [--out DIR]``.

Four figures, each as PNG and SVG, plus ``index.html`` (the four figures and a metrics table)
for a handout (docs/figures.md):

=====================  =====================================================================
``fig2_performance``   roll angle φ against r and φ_rm; roll rate p against p_rm and ±p_max;
                       switches to MPC (and back) marked, the MPC phase shaded (Fig. 2)
``fig3_weights``       the weights W against W* (Fig. 3)
``fig4_phase``         the phase portrait (φ, p) with the roll-rate bounds, the MPC part in
                       its own colour (Fig. 4)
``fig5_input``         the applied input δ with its limits (Fig. 5)
=====================  =====================================================================

The source is a preset (run here, headless; a lesson plays its steps and the figures show
its last run) or an ``--export``-ed ``.npz`` (columns of ``core.records.COLUMNS``). With
``--compare CTRL,...`` the other controllers fly the same plant, command, initial state and
noise (:mod:`clmpc_app.analysis.compare`) and are overlaid; for an ``.npz`` they are read from the
sibling exports ``RUN.<ctrl>.npz`` that ``clmpc run --compare ... --export RUN.npz`` writes.

Figures are drawn on :class:`matplotlib.figure.Figure` objects with no pyplot state, so the
dashboard can draw them from any thread.
"""

from __future__ import annotations

import html
import io
import math
import zipfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..core.closed_loop import RunResult
from ..core.params import ParamError, Params
from ..core.plant_model import PlantModel, subscript
from ..core.records import COLUMNS, PLANT_MEMBER, Event, Trace, basis_length, columns
from ..support.atomic import write_bytes_atomic
from . import metrics as metrics_mod

#: The four figures, in the paper's order.
FIGURES = ("fig2_performance", "fig3_weights", "fig4_phase", "fig5_input")
#: Resolution of the PNGs, dots per inch.
DPI = 120
#: Figure sizes, inches; the PNGs are ``size × DPI`` pixels (:func:`png_size`).
SIZES: dict[str, tuple[float, float]] = {
    "fig2_performance": (10.0, 7.0),
    "fig3_weights": (10.0, 5.0),
    "fig4_phase": (8.0, 6.5),
    "fig5_input": (10.0, 4.5),
}
#: Largest export (samples) ``clmpc figures`` reads.
MAX_NPZ_SAMPLES = 20_000_000

_C_MAIN, _C_RM, _C_CMD, _C_BOUND, _C_MPC = "#1f77b4", "#2ca02c", "#ff7f0e", "#d62728", "#9467bd"
_C_COMPARE = ("#8c564b", "#e377c2", "#7f7f7f", "#17becf")
_W_COLORS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2",
             "#7f7f7f", "#bcbd22", "#17becf")


def png_size(name: str) -> tuple[int, int]:
    """Width and height in pixels of figure ``name``'s PNG."""
    w, h = SIZES[name]
    return int(round(w * DPI)), int(round(h * DPI))


@dataclass(slots=True)
class FigureRun:
    """One run as the figures need it.

    Attributes
    ----------
    label
        Preset name (or file name) shown in titles.
    controller
        The run's controller, or None if unknown (an export does not say).
    columns
        One array per export column of the plant
        (:func:`~clmpc_app.core.records.columns`, user units).
    p_max, delta_min, delta_max
        The limits drawn, deg/s and deg/s².
    metrics
        The metrics object (docs/contracts.md) of the run.
    terms
        The plant's basis terms (labels of the weights), or () if unknown (an export).
    plant
        The plant (state symbols and units, time unit), or None: the wing rock's labels.
    """

    label: str
    controller: str | None
    columns: Mapping[str, np.ndarray]
    p_max: float
    delta_min: float
    delta_max: float
    metrics: dict[str, Any] = field(default_factory=dict)
    terms: tuple[str, ...] = ()
    plant: PlantModel | None = None

    def state(self, i: int) -> tuple[str, str]:
        """(symbol, unit) of state ``i`` (0: x₁, 1: x₂): the plant's, or the wing rock's."""
        # an export whose plant is not known: the interface's default, the wing rock's states
        states = self.plant.states if self.plant is not None else PlantModel.states
        return states[i].symbol, states[i].unit

    @property
    def time_unit(self) -> str:
        return self.plant.time_unit if self.plant is not None else "s"

    @property
    def m(self) -> int:
        """The basis length: the number of ``W<i>`` columns."""
        return basis_length(list(self.columns))

    def weight_label(self, i: int) -> str:
        """``W₂ · p``, or ``W₂`` without the terms."""
        return f"W{subscript(i)} · {self.terms[i]}" if len(self.terms) > i \
            else f"W{subscript(i)}"

    @property
    def name(self) -> str:
        return self.controller or self.label


# ---------------------------------------------------------------------- sources
def from_result(result: Any, metrics: dict[str, Any] | None = None) -> FigureRun:
    """A finished :class:`~clmpc_app.core.closed_loop.RunResult` whose trace kept its columns."""
    p = result.params
    return FigureRun(p["name"], p["controller"], result.columns, p["limits.p_max"],
                     p["limits.delta_min"], p["limits.delta_max"],
                     metrics if metrics is not None else metrics_mod.compute(result),
                     tuple(p.plant.terms), p.plant)


def mode_events(columns: Mapping[str, np.ndarray]) -> list[Event]:
    """Switch events recovered from the ``mode`` column (the sample where the mode changes)."""
    mode = np.asarray(columns["mode"]) > 0.5
    t = np.asarray(columns["t"])
    out = []
    for i in np.flatnonzero(np.diff(mode.astype(np.int8)) != 0) + 1:
        kind = "switch_to_mpc" if mode[i] else "switch_back"
        out.append(Event(float(t[i]), int(i), kind, kind.replace("_", " ")))  # type: ignore[arg-type]
    return out


def read_npz(path: Path) -> tuple[dict[str, np.ndarray], bool]:
    """The columns of an ``--export`` ``.npz`` and its ``complete`` flag.

    Raises
    ------
    ParamError
        If the file is missing, unreadable, lacks a column or its columns differ in length.
    """
    if not path.is_file():
        raise ParamError(f"{path}: no such file")
    try:
        with np.load(path, allow_pickle=False) as data:
            names = columns(basis_length(data.files) or basis_length(COLUMNS))
            missing = [c for c in names if c not in data.files]
            if missing:
                raise ParamError(f"{path}: not a clmpc export: columns {', '.join(missing[:4])}"
                                 f"{' …' if len(missing) > 4 else ''} missing (write one with "
                                 "'clmpc run PRESET --export RUN.npz')")
            cols = {}
            for c in names:
                a = data[c]
                if a.ndim != 1 or a.size > MAX_NPZ_SAMPLES or a.dtype.kind not in "fiu":
                    raise ParamError(f"{path}: column {c!r} is not a 1-D numeric array of at "
                                     f"most {MAX_NPZ_SAMPLES:,} samples")
                cols[c] = a.astype(np.float64)
            complete = bool(int(data["complete"])) if "complete" in data.files else True
    except ParamError:
        raise                       # already says what is wrong (a ValueError: not wrapped)
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise ParamError(f"{path}: cannot read it as an .npz export ({exc})") from None
    lengths = {len(a) for a in cols.values()}
    if len(lengths) != 1:
        raise ParamError(f"{path}: the columns differ in length")
    if not lengths.pop():
        raise ParamError(f"{path}: the export has no samples")
    return cols, complete


def npz_plant(path: Path) -> str | None:
    """The ``plant.model`` an ``--export`` ``.npz`` names (its ``plant_model`` member), or
    None (an export written before exports named their plant, or not a string)."""
    try:
        with np.load(path, allow_pickle=False) as data:
            if PLANT_MEMBER not in data.files:
                return None
            value = data[PLANT_MEMBER]
    except (OSError, ValueError, zipfile.BadZipFile, EOFError):
        return None
    if value.ndim != 0 or value.dtype.kind != "U" or len(str(value)) > 500:
        return None
    return str(value)


def from_columns(columns: Mapping[str, np.ndarray], params: Params, label: str,
                 controller: str | None, events: Sequence[Event] | None = None,
                 complete: bool = True) -> FigureRun:
    """A run given by its columns (an export, or what the dashboard collected).

    The metrics come from the columns (:class:`clmpc_app.analysis.metrics.Online`), with the switch
    events of ``events`` or, if None, recovered from the ``mode`` column; limits and
    ``sim.dt`` from ``params``.
    """
    online = metrics_mod.Online(params)
    online.add(columns, mode_events(columns) if events is None else events)
    qp = columns["qp_us"]
    result = RunResult(params.replace({"name": label}), Trace(), False, 0.0,
                       int(np.count_nonzero(qp > 0)), 0, interrupted=not complete)
    m = online.finish(result)
    m["controller"] = controller
    # the weights' labels: the plant of params, if the columns have its m (an export does not
    # name its plant)
    known = basis_length(list(columns)) == params.plant.m
    return FigureRun(label, controller, columns, params["limits.p_max"],
                     params["limits.delta_min"], params["limits.delta_max"], m,
                     tuple(params.plant.terms) if known else (),
                     params.plant if known else None)


def from_npz(path: Path, params: Params, controller: str | None = None) -> FigureRun:
    """An exported run; limits (and ``sim.dt`` for the metrics) come from ``params``."""
    cols, complete = read_npz(path)
    t = cols["t"]
    dt = float(np.median(np.diff(t))) if len(t) > 1 else params["sim.dt"]
    if math.isfinite(dt) and dt > 0 and not math.isclose(dt, params["sim.dt"], rel_tol=1e-6):
        params = params.replace({"sim.dt": round(dt, 9)})
    return from_columns(cols, params, path.stem, controller, complete=complete)


# ---------------------------------------------------------------------- drawing
def _figure(name: str) -> Any:
    from matplotlib.figure import Figure

    return Figure(figsize=SIZES[name], dpi=DPI, layout="constrained")


def _switches(ax: Any, run: FigureRun, legend: bool = True) -> None:
    """Mark the switches of ``run`` and shade its MPC phases."""
    c = run.columns
    t, mode = c["t"], c["mode"] > 0.5
    edges = np.flatnonzero(np.diff(np.r_[0, mode.astype(np.int8), 0]))
    first = True
    for a, b in zip(edges[::2], edges[1::2], strict=True):
        ax.axvspan(t[a], t[min(b, len(t) - 1)], color=_C_MPC, alpha=0.07, lw=0)
        ax.axvline(t[a], color="k", ls="--", lw=1.0,
                   label="switch to MPC" if first and legend else None)
        first = False
    back = [e.t for e in mode_events(c) if e.kind == "switch_back"]
    for i, tb in enumerate(back):
        ax.axvline(tb, color="k", ls=":", lw=1.0,
                   label="switch back" if i == 0 and legend else None)


def _title(run: FigureRun, what: str) -> str:
    ctrl = f" ({run.controller})" if run.controller else ""
    return f"{what}: {run.label}{ctrl}"


def fig2_performance(run: FigureRun, compared: Sequence[FigureRun] = ()) -> Any:
    """Fig. 2: roll angle and rate against command, reference model and bounds."""
    fig = _figure("fig2_performance")
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    c = run.columns
    t = c["t"]
    (x1, u1), (x2, u2) = run.state(0), run.state(1)
    ax1.plot(t, c["phi"], color=_C_MAIN, lw=1.6, label=f"{x1} plant")
    ax1.plot(t, c["phi_rm"], color=_C_RM, ls="--", lw=1.2, label=f"{x1}_rm reference model")
    ax1.plot(t, c["r"], color=_C_CMD, lw=1.0, label="r command")
    ax2.plot(t, c["p"], color=_C_MAIN, lw=1.6, label=f"{x2} plant")
    ax2.plot(t, c["p_rm"], color=_C_RM, ls="--", lw=1.2, label=f"{x2}_rm reference model")
    ax2.axhline(run.p_max, color=_C_BOUND, ls="-.", lw=1.0, label="±p_max constraint")
    ax2.axhline(-run.p_max, color=_C_BOUND, ls="-.", lw=1.0)
    for i, other in enumerate(compared):
        col = _C_COMPARE[i % len(_C_COMPARE)]
        oc = other.columns
        ax1.plot(oc["t"], oc["phi"], color=col, lw=0.9, alpha=0.9, label=f"{x1} {other.name}")
        ax2.plot(oc["t"], oc["p"], color=col, lw=0.9, alpha=0.9, label=f"{x2} {other.name}")
    _switches(ax1, run)
    _switches(ax2, run, legend=False)
    ax1.set_ylabel(f"{x1} [{u1}]")
    ax2.set_ylabel(f"{x2} [{u2}]")
    ax2.set_xlabel(f"t [{run.time_unit}]")
    ax1.set_title(_title(run, "Performance"))
    ax1.legend(loc="upper left", fontsize=8, ncol=3, framealpha=0.9)
    ax2.legend(loc="upper left", fontsize=8, ncol=3, framealpha=0.9)
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
        ax.set_xlim(t[0], t[-1])
    return fig


def fig3_weights(run: FigureRun, compared: Sequence[FigureRun] = ()) -> Any:
    """Fig. 3: the weights W against W* (dashed, the true plant's, including changes)."""
    fig = _figure("fig3_weights")
    ax = fig.subplots()
    c = run.columns
    t = c["t"]
    for i in range(run.m):
        color = _W_COLORS[i % len(_W_COLORS)]
        ax.plot(t, c[f"W{i}"], color=color, lw=1.5, label=run.weight_label(i))
        ax.plot(t, c[f"Wtrue{i}"], color=color, ls="--", lw=1.0,
                label="W* optimal weights" if i == 0 else None)
    for j, other in enumerate(compared):
        oc = other.columns
        for i in range(other.m):
            ax.plot(oc["t"], oc[f"W{i}"], color=_W_COLORS[i % len(_W_COLORS)], lw=0.7, alpha=0.6,
                    ls=(0, (1, 1 + j)), label=f"W ({other.name})" if i == 0 else None)
    _switches(ax, run)
    ax.set_xlabel(f"t [{run.time_unit}]")
    ax.set_ylabel("W")
    ax.set_title(_title(run, "Evolution of the adaptive weights"))
    ax.legend(loc="upper left", fontsize=8, ncol=5)
    ax.grid(alpha=0.3)
    ax.set_xlim(t[0], t[-1])
    return fig


def fig4_phase(run: FigureRun, compared: Sequence[FigureRun] = ()) -> Any:
    """Fig. 4: phase portrait (φ, p), the MPC part distinguished, with ±p_max."""
    fig = _figure("fig4_phase")
    ax = fig.subplots()
    c = run.columns
    mpc = c["mode"] > 0.5
    for i, other in enumerate(compared):
        oc = other.columns
        ax.plot(oc["phi"], oc["p"], color=_C_COMPARE[i % len(_C_COMPARE)], lw=0.8, alpha=0.8,
                label=f"{other.name}")
    adaptive_phi = np.where(mpc, np.nan, c["phi"])
    mpc_phi = np.where(mpc, c["phi"], np.nan)
    ax.plot(adaptive_phi, c["p"], color=_C_MAIN, lw=1.2, label="adaptive controller only")
    if mpc.any():
        ax.plot(mpc_phi, c["p"], color=_C_MPC, lw=1.2, label="adaptive controller and MPC")
    ax.axhline(run.p_max, color=_C_BOUND, ls="-.", lw=1.0, label="state constraint ±p_max")
    ax.axhline(-run.p_max, color=_C_BOUND, ls="-.", lw=1.0)
    (x1, u1), (x2, u2) = run.state(0), run.state(1)
    ax.set_xlabel(f"{x1} [{u1}]")
    ax.set_ylabel(f"{x2} [{u2}]")
    ax.set_title(_title(run, "Phase plane"))
    ax.legend(loc="upper left", fontsize=8)
    ax.grid(alpha=0.3)
    return fig


def fig5_input(run: FigureRun, compared: Sequence[FigureRun] = ()) -> Any:
    """Fig. 5: the applied input δ with its limits."""
    fig = _figure("fig5_input")
    ax = fig.subplots()
    c = run.columns
    t = c["t"]
    for i, other in enumerate(compared):
        oc = other.columns
        ax.plot(oc["t"], oc["delta"], color=_C_COMPARE[i % len(_C_COMPARE)], lw=0.8,
                alpha=0.8, label=f"δ {other.name}")
    ax.plot(t, c["delta"], color=_C_MAIN, lw=1.2, label="δ plant input")
    ax.axhline(run.delta_max, color=_C_BOUND, ls="-.", lw=1.0, label="input constraint")
    ax.axhline(run.delta_min, color=_C_BOUND, ls="-.", lw=1.0)
    _switches(ax, run)
    ax.set_xlabel(f"t [{run.time_unit}]")
    ax.set_ylabel(f"δ [deg/{run.time_unit}²]")
    ax.set_title(_title(run, "Control input"))
    ax.legend(loc="upper left", fontsize=8, ncol=4)
    ax.grid(alpha=0.3)
    ax.set_xlim(t[0], t[-1])
    return fig


_DRAW = {"fig2_performance": fig2_performance, "fig3_weights": fig3_weights,
         "fig4_phase": fig4_phase, "fig5_input": fig5_input}


# ---------------------------------------------------------------------- files
_TABLE_KEYS: tuple[tuple[str, str, str], ...] = (
    ("duration_s", "simulated time", "{:.2f} s"),
    ("t_full_rank", "full rank of the history stack", "{:.2f} s"),
    ("switch_times", "switches to MPC", "times"),
    ("switch_back_times", "switches back to adaptive", "times"),
    ("w_err_at_switch", "‖W − W*‖ at the first switch", "{:.3f}"),
    ("w_err_final", "‖W − W*‖ at the end", "{:.3f}"),
    ("rms_cmd_pre", "RMS(φ − r) before the switch", "{:.2f} deg"),
    ("rms_cmd_post", "RMS(φ − r) after the switch", "{:.2f} deg"),
    ("rms_cmd", "RMS(φ − r), whole run", "{:.2f} deg"),
    ("frac_within_2deg_post", "|φ − r| ≤ 2° after the switch", "pct"),
    ("max_abs_p", "max |p|", "{:.1f} deg/s"),
    ("p_excess_max", "roll-rate excess over p_max", "{:.2f} deg/s"),
    ("qp_solves", "QP solves", "{}"),
    ("diverged", "diverged", "{}"),
)


def _cell(value: Any, fmt: str) -> str:
    if value is None:
        return "—"
    if fmt == "times":
        return ", ".join(f"{t:.2f} s" for t in value) if value else "never"
    if fmt == "pct":
        return f"{100.0 * value:.1f} %"
    return fmt.format(value)


def index_html(run: FigureRun, compared: Sequence[FigureRun] = (), note: str = "") -> str:
    """The handout page: the four figures (PNG, linked to their SVG) and the metrics table."""
    runs = [run, *compared]
    head = "".join(f"<th>{html.escape(r.name)}</th>" for r in runs)
    rows = "\n".join(
        f"<tr><td>{html.escape(label)}</td>"
        + "".join(f"<td>{html.escape(_cell(r.metrics.get(key), fmt))}</td>" for r in runs)
        + "</tr>" for key, label, fmt in _TABLE_KEYS)
    captions = {
        "fig2_performance": "Fig. 2 — roll angle and rate against command, reference model and "
                            "the roll-rate bound; dashed vertical line: switch to MPC.",
        "fig3_weights": "Fig. 3 — the adaptive weights W against W* (dashed).",
        "fig4_phase": "Fig. 4 — phase portrait; the MPC part in its own colour, ±p_max.",
        "fig5_input": "Fig. 5 — the plant input δ with its limits.",
    }
    figs = "\n".join(
        f'<figure><a href="{n}.svg"><img src="{n}.png" alt="{n}" width="{png_size(n)[0] // 2 * 2}">'
        f'</a><figcaption>{html.escape(captions[n])} (<a href="{n}.svg">SVG</a>)</figcaption>'
        "</figure>" for n in FIGURES)
    title = html.escape(_title(run, "clmpc figures"))
    extra = f"<p>{html.escape(note)}</p>" if note else ""
    return f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>{title}</title>
<style>body{{font-family:sans-serif;max-width:1240px;margin:2em auto;padding:0 1em}}
img{{max-width:100%;height:auto}}table{{border-collapse:collapse}}
td,th{{border:1px solid #ccc;padding:.25em .6em;text-align:right}}td:first-child{{text-align:left}}
</style></head><body>
<h1>{title}</h1>{extra}
<h2>Metrics</h2>
<table><tr><th></th>{head}</tr>
{rows}
</table>
<h2>Figures</h2>
{figs}
</body></html>
"""


def render(run: FigureRun, compared: Sequence[FigureRun] = (), note: str = ""
           ) -> dict[str, bytes]:
    """Every file of a figures folder: ``NAME.png`` and ``NAME.svg`` per figure, index.html."""
    import matplotlib

    files: dict[str, bytes] = {}
    # A fixed salt for the SVG element ids: the same run gives byte-identical files.
    with matplotlib.rc_context({"svg.hashsalt": "clmpc"}):
        for name in FIGURES:
            fig = _DRAW[name](run, compared)
            for fmt in ("png", "svg"):
                buf = io.BytesIO()
                fig.savefig(buf, format=fmt, dpi=DPI, metadata=_metadata(fmt))
                files[f"{name}.{fmt}"] = buf.getvalue()
    files["index.html"] = index_html(run, compared, note).encode("utf-8")
    return files


def _metadata(fmt: str) -> dict[str, Any]:
    """No creation dates, so the same run gives the same files."""
    return {"Software": "clmpc"} if fmt == "png" else {"Date": None}


def write(files: Mapping[str, bytes], out: Path) -> list[Path]:
    """Write ``files`` into the folder ``out`` (created if missing), each atomically."""
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, data in files.items():
        path = out / name
        write_bytes_atomic(path, data)
        paths.append(path)
    return paths


def zip_bytes(files: Mapping[str, bytes], folder: str = "figures") -> bytes:
    """``files`` as one zip archive (the dashboard's download), inside ``folder/``."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
        for name, data in files.items():
            zf.writestr(f"{folder}/{name}", data)
    return buf.getvalue()


# ---------------------------------------------------------------------- clmpc figures
