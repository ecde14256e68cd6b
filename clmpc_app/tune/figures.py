"""The figures of a tune folder: the Pareto front and the hypervolume history (PNG + SVG).

Drawn on :class:`matplotlib.figure.Figure` objects (no pyplot state), so they can be drawn in
any thread and in a process that draws other figures.
"""

from __future__ import annotations

import io
from pathlib import Path

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.backends.backend_svg import FigureCanvasSVG
from matplotlib.figure import Figure

from ..support.atomic import write_bytes_atomic
from .results import StudyResults
from .spec import Tune

STYLE = {
    "pareto": {"color": "#d62728", "marker": "o", "s": 46, "label": "Pareto (feasible)"},
    "dominated": {"color": "#1f77b4", "marker": "o", "s": 22, "alpha": 0.6,
                  "label": "feasible, dominated"},
    "infeasible": {"color": "#7f7f7f", "marker": "x", "s": 22, "alpha": 0.7,
                   "label": "infeasible"},
}


def save(fig: Figure, stem: Path) -> list[Path]:
    """``stem.png`` and ``stem.svg``, each written atomically."""
    out = []
    for suffix, canvas in ((".png", FigureCanvasAgg), (".svg", FigureCanvasSVG)):
        buf = io.BytesIO()
        canvas(fig).print_figure(buf, format=suffix[1:], dpi=110)
        out.append(write_bytes_atomic(stem.with_suffix(suffix), buf.getvalue()))
    return out


def pareto_figure(tune: Tune, results: StudyResults) -> Figure:
    """The first two objectives of every trial: Pareto, dominated and infeasible apart
    (infeasible trials with an undefined objective are left out of the axes)."""
    fig = Figure(figsize=(6.4, 4.6))
    ax = fig.add_subplot()
    o = tune.objectives
    if len(o) == 1:
        for kind in ("infeasible", "dominated", "pareto"):
            pts = [(t.number, t.values[0]) for t in results.trials
                   if t.kind == kind and t.values[0] is not None]
            if pts:
                ax.scatter(*zip(*pts, strict=True), **STYLE[kind])
        ax.set_xlabel("trial")
        ax.set_ylabel(o[0].label())
    else:
        for kind in ("infeasible", "dominated", "pareto"):
            pts = [(t.values[0], t.values[1]) for t in results.trials if t.kind == kind
                   and t.values[0] is not None and t.values[1] is not None
                   and abs(t.values[0]) < 1e5 and abs(t.values[1]) < 1e5]
            if pts:
                ax.scatter(*zip(*pts, strict=True), **STYLE[kind])
        front = sorted((t.values[0], t.values[1]) for t in results.pareto)
        if len(front) > 1:
            ax.plot(*zip(*front, strict=True), color=STYLE["pareto"]["color"], lw=1, alpha=0.6)
        for i, t in enumerate(results.pareto):
            ax.annotate(f"{i:02d}", (t.values[0], t.values[1]), fontsize=7,
                        xytext=(3, 3), textcoords="offset points")
        ax.set_xlabel(o[0].label())
        ax.set_ylabel(o[1].label())
    ax.set_title(f"{tune.name}: {len(results.trials)} trials")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def hypervolume_figure(tune: Tune, results: StudyResults) -> Figure:
    fig = Figure(figsize=(6.4, 3.4))
    ax = fig.add_subplot()
    ax.plot(range(len(results.hypervolume)), results.hypervolume, drawstyle="steps-post")
    ax.set_xlabel("trial")
    ax.set_ylabel("hypervolume")
    ax.set_title(f"{tune.name}: hypervolume of the feasible Pareto front")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig
