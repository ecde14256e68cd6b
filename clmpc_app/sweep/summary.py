"""The summary of a sweep: a table per swept key, figures and ``summary/index.html``.

For every swept key the runs are grouped by its value — one group per grid value or
``choice`` value, or up to five equal-count bins of a continuous draw (a vector drawn by
``scale`` is placed by its mean factor over the base value, another vector by its norm) —
and each group gets:

- ``runs``, ``diverged`` and ``failed`` counts;
- the first switch time to MPC: median, 25th and 75th percentile over the runs that switched,
  and ``no_switch``, how many did not;
- the median tracking RMS(φ − r) after the first switch (``rms_cmd_post``, deg);
- the median final ‖W − W*‖ (``w_err_final``);
- ``p_violation``: the share of the runs that ran (not ``failed``) whose roll-rate excess in
  MPC (``p_excess_max_mpc``) exceeds :data:`P_EXCESS_DEG_S`; a run that never reached MPC
  has no excess there.
"""

from __future__ import annotations

import html
import io
import json
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..core.params import SPEC_BY_KEY
from ..core.text import MISSING, fixed, percent, show
from ..support.atomic import write_bytes_atomic, write_text_atomic
from .spec import SweepError
from .store import RESULTS, read_results

#: Roll-rate excess in MPC that counts as a violation, deg/s (1 % of the paper's p_max).
P_EXCESS_DEG_S = 0.8
MAX_BINS = 5
#: Most groups of a grid or ``choice`` key: with more values a numeric key is binned like a
#: draw, another keeps its MAX_LEVELS − 1 most frequent values and one "… and K more" group.
MAX_LEVELS = 20
STATS = ("runs", "t_switch_median", "t_switch_p25", "t_switch_p75", "no_switch",
         "rms_cmd_post_median", "w_err_final_median", "p_violation", "diverged", "failed")


@dataclass(frozen=True)
class Runs:
    """The columns the summary needs, as numpy arrays (NaN where a value is null)."""

    status: np.ndarray
    t_switch: np.ndarray
    rms_post: np.ndarray
    w_err: np.ndarray
    p_excess_mpc: np.ndarray

    @classmethod
    def of(cls, table: Any) -> Runs:
        names = set(table.column_names)

        def floats(name: str) -> np.ndarray:
            if name not in names:
                return np.full(table.num_rows, np.nan)
            return np.array([np.nan if v is None else v for v in table[name].to_pylist()],
                            dtype=float)

        switch = table["switch_times"].to_pylist() if "switch_times" in names else \
            [None] * table.num_rows
        return cls(np.array(table["status"].to_pylist(), dtype=object),
                   np.array([s[0] if s else np.nan for s in switch], dtype=float),
                   floats("rms_cmd_post"), floats("w_err_final"), floats("p_excess_max_mpc"))


def _median(a: np.ndarray) -> float | None:
    a = a[~np.isnan(a)]
    return float(np.median(a)) if a.size else None


def _pct(a: np.ndarray, q: float) -> float | None:
    a = a[~np.isnan(a)]
    return float(np.percentile(a, q)) if a.size else None


def stats(runs: Runs, mask: np.ndarray) -> dict[str, Any]:
    """The summary figures of the runs selected by ``mask`` (see the module docstring)."""
    status = runs.status[mask]
    ran = status != "failed"
    t = runs.t_switch[mask][ran]
    excess = runs.p_excess_mpc[mask][ran]
    n_ran = int(ran.sum())
    return {
        "runs": int(mask.sum()),
        "t_switch_median": _median(t),
        "t_switch_p25": _pct(t, 25),
        "t_switch_p75": _pct(t, 75),
        "no_switch": int(np.isnan(t).sum()),
        "rms_cmd_post_median": _median(runs.rms_post[mask]),
        "w_err_final_median": _median(runs.w_err[mask]),
        "p_violation": float(np.mean(np.nan_to_num(excess, nan=0.0) > P_EXCESS_DEG_S))
        if n_ran else None,
        "diverged": int((status == "diverged").sum()),
        "failed": int((status == "failed").sum()),
    }


@dataclass(frozen=True)
class Axis:
    """How one swept key groups the runs."""

    key: str
    label: str
    categorical: bool
    x: np.ndarray                 # per run: the group index (categorical) or a number
    groups: list[str]             # group labels
    members: list[np.ndarray]     # per group: a mask over the runs


def axis_of(key: str, table: Any, normalized: Mapping[str, Any]) -> Axis:
    """Group the runs by ``key`` (module docstring)."""
    values = table[key].to_pylist()
    if SPEC_BY_KEY[key].kind == "changes":
        values = [None if v is None else json.loads(v) for v in values]
    random = normalized["random"].get(key)
    if key in normalized["grid"] or (random and random["dist"] == "choice"):
        levels = normalized["grid"][key] if key in normalized["grid"] else random["values"]
        if len(levels) > MAX_LEVELS:
            return _many_levels(key, levels, values)
        labels = [show(v, digits=4) for v in levels]
        index = {json.dumps(v): i for i, v in enumerate(levels)}
        x = np.array([index.get(json.dumps(v), -1) for v in values], dtype=float)
        return Axis(key, key, True, x, labels, [x == i for i in range(len(levels))])
    base = normalized["base"].get(key)
    if isinstance(base, list) and random and random["dist"] == "scale":
        start = np.asarray(normalized["set"].get(key, base), dtype=float)
        nz = start != 0
        x = np.array([np.mean(np.asarray(v)[nz] / start[nz]) if v else np.nan for v in values])
        label = f"{key} scale (mean of value / base)"
    elif isinstance(base, list):
        x = np.array([np.linalg.norm(v) if v else np.nan for v in values])
        label = f"‖{key}‖"
    else:
        x = np.array([np.nan if v is None else float(v) for v in values])
        label = key
    return _binned(key, label, x)


def _many_levels(key: str, levels: Sequence[Any], values: Sequence[Any]) -> Axis:
    """More than :data:`MAX_LEVELS` values: bins of a number, else the most frequent values
    and one group for the rest (only the runs' values are looked at, not every level)."""
    if all(isinstance(v, int | float) and not isinstance(v, bool) for v in levels[:1000]):
        x = np.array([np.nan if v is None else float(v) for v in values])
        return _binned(key, key, x)
    seen: dict[str, int] = {}
    shown: dict[str, Any] = {}
    codes = []
    for v in values:
        code = json.dumps(v)
        seen[code] = seen.get(code, 0) + 1
        shown.setdefault(code, v)
        codes.append(code)
    top = sorted(seen, key=lambda c: -seen[c])[:MAX_LEVELS - 1]
    index = {c: i for i, c in enumerate(top)}
    x = np.array([index.get(c, len(top)) for c in codes], dtype=float)
    labels = [show(shown[c], digits=4) for c in top]
    members = [x == i for i in range(len(top))]
    rest = len(levels) - len(top)
    if rest:
        labels.append(f"… and {rest} more")
        members.append(x == len(top))
    return Axis(key, key, True, x, labels, members)


def _binned(key: str, label: str, x: np.ndarray) -> Axis:
    finite = x[~np.isnan(x)]
    n = min(MAX_BINS, len(np.unique(finite)))
    if n == 0:
        return Axis(key, label, False, x, [], [])
    edges = np.quantile(finite, np.linspace(0, 1, n + 1))
    groups, members = [], []
    for i in range(n):
        lo, hi = edges[i], edges[i + 1]
        last = i == n - 1
        mask = (x >= lo) & ((x <= hi) if last else (x < hi))
        if mask.any():
            groups.append(f"[{lo:.4g}, {hi:.4g}{']' if last else ')'}")
            members.append(mask)
    return Axis(key, label, False, x, groups, members)


def compute(table: Any, manifest: Mapping[str, Any]) -> dict[str, Any]:
    """The summary as a JSON-able dict: overall figures and one table per swept key."""
    runs = Runs.of(table)
    norm = manifest["normalized"]
    tables = {}
    for key in manifest["swept"]:
        ax = axis_of(key, table, norm)
        tables[key] = {"axis": ax.label, "categorical": ax.categorical,
                       "groups": [{"value": g, **stats(runs, m)}
                                  for g, m in zip(ax.groups, ax.members, strict=True)]}
    return {"name": manifest["name"], "runs": manifest["runs"], "rows": table.num_rows,
            "complete": table.num_rows == manifest["runs"], "p_excess_deg_s": P_EXCESS_DEG_S,
            "overall": stats(runs, np.ones(table.num_rows, dtype=bool)), "tables": tables}


# ---------------------------------------------------------------- text

_HEAD = ("runs", "switch t [s] median (p25-p75)", "no switch", "RMS after [deg]",
         "|W-W*| end", f"P(p excess > {P_EXCESS_DEG_S:g} deg/s in MPC)", "diverged", "failed")


def _cells(s: Mapping[str, Any]) -> list[str]:
    t = MISSING if s["t_switch_median"] is None else (
        f"{s['t_switch_median']:.2f} ({s['t_switch_p25']:.2f}-{s['t_switch_p75']:.2f})")
    viol = percent(s["p_violation"], 0)
    return [str(s["runs"]), t, str(s["no_switch"]), fixed(s["rms_cmd_post_median"]),
            fixed(s["w_err_final_median"], 3), viol, str(s["diverged"]), str(s["failed"])]


def _grid_text(title: str, rows: Sequence[tuple[str, Mapping[str, Any]]]) -> list[str]:
    body = [[label, *_cells(s)] for label, s in rows]
    head = [title, *_HEAD]
    widths = [max(len(r[i]) for r in [head, *body]) for i in range(len(head))]
    fmt = [f"{{:<{widths[0]}}}"] + [f"{{:>{w}}}" for w in widths[1:]]
    return ["  ".join(f.format(c) for f, c in zip(fmt, r, strict=True)) for r in [head, *body]]


def text(summary: Mapping[str, Any]) -> str:
    """The summary as printed by ``clmpc sweep summary``."""
    done = "" if summary["complete"] else f" (partial: {summary['rows']} of {summary['runs']})"
    lines = [f"sweep {summary['name']}: {summary['runs']} runs{done}"]
    lines += _grid_text("all runs", [("all", summary["overall"])])
    for tab in summary["tables"].values():
        lines.append("")
        lines += _grid_text(tab["axis"], [(g["value"], g) for g in tab["groups"]])
    return "\n".join(lines)


# ---------------------------------------------------------------- figures

def _safe(key: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]", "_", key)


def _save(fig: Any, path: Path) -> None:
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    write_bytes_atomic(path, buf.getvalue())


def _figure(ncols: int = 1, width: float = 5.0) -> Any:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width * ncols, 3.6))
    return fig, fig.subplots(1, ncols, squeeze=False)[0]


def _by_group(ax: Any, axis: Axis, y: np.ndarray, ylabel: str) -> None:
    if axis.categorical:
        data = [y[m][~np.isnan(y[m])] for m in axis.members]
        pos = np.arange(len(data))
        kept = [(p, d) for p, d in zip(pos, data, strict=True) if d.size]
        if kept:
            ax.boxplot([d for _, d in kept], positions=[p for p, _ in kept], widths=0.5)
        ax.set_xticks(pos, axis.groups, rotation=30 if len(pos) > 4 else 0)
    else:
        ok = ~np.isnan(y) & ~np.isnan(axis.x)
        ax.plot(axis.x[ok], y[ok], ".", alpha=0.5, color="tab:blue")
        mids = [(np.median(axis.x[m]), _median(y[m])) for m in axis.members]
        mids = [(a, b) for a, b in mids if b is not None]
        if mids:
            ax.plot(*zip(*mids, strict=True), "-o", color="tab:red", label="median per bin")
            ax.legend(fontsize=8)
    ax.set_xlabel(axis.label)
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)


def _violation(ax: Any, axis: Axis, runs: Runs) -> None:
    shares = [stats(runs, m)["p_violation"] for m in axis.members]
    x = np.arange(len(shares)) if axis.categorical else \
        np.array([np.median(axis.x[m]) for m in axis.members])
    y = [np.nan if s is None else 100 * s for s in shares]
    if axis.categorical:
        ax.bar(x, y, width=0.5, color="tab:orange")
        ax.set_xticks(x, axis.groups, rotation=30 if len(x) > 4 else 0)
    else:
        ax.plot(x, y, "-o", color="tab:orange")
    ax.set_ylim(0, 100)
    ax.set_xlabel(axis.label)
    ax.set_ylabel(f"runs with p excess > {P_EXCESS_DEG_S:g} deg/s in MPC [%]")
    ax.grid(alpha=0.3)


def figures(table: Any, manifest: Mapping[str, Any], out: Path) -> list[str]:
    """Write the PNGs into ``out``; return their file names."""
    runs = Runs.of(table)
    norm = manifest["normalized"]
    names = []
    for key in manifest["swept"]:
        axis = axis_of(key, table, norm)
        fig, axes = _figure(3, 4.6)
        _by_group(axes[0], axis, runs.t_switch, "first switch to MPC [s]")
        _by_group(axes[1], axis, runs.rms_post, "RMS(φ − r) after the switch [deg]")
        _violation(axes[2], axis, runs)
        fig.suptitle(f"{manifest['name']}: by {key}")
        name = f"by_{_safe(key)}.png"
        _save(fig, out / name)
        names.append(name)
    names.append(_tracking(table, runs, manifest, out))
    grid = list(norm["grid"])
    if len(grid) == 2:
        names.append(_heatmap(table, runs, manifest, grid, out))
    return names


def _tracking(table: Any, runs: Runs, manifest: Mapping[str, Any], out: Path) -> str:
    fig, (ax,) = _figure(1, 6.0)
    whole = np.array([np.nan if v is None else v for v in table["rms_cmd"].to_pylist()],
                     dtype=float) if "rms_cmd" in table.column_names else np.array([])
    for y, label in ((runs.rms_post, "after the first switch"), (whole, "whole run")):
        y = y[~np.isnan(y)]
        if y.size:
            ax.hist(y, bins=min(30, max(5, y.size // 3)), alpha=0.6, label=f"{label} ({y.size})")
    ax.set_xlabel("RMS(φ − r) [deg]")
    ax.set_ylabel("runs")
    ax.set_title(f"{manifest['name']}: tracking-error distribution")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)
    else:                   # no run has a tracking error (every one failed)
        ax.text(0.5, 0.5, "no run has a tracking error", ha="center", va="center",
                transform=ax.transAxes)
    ax.grid(alpha=0.3)
    _save(fig, out / "tracking_error.png")
    return "tracking_error.png"


def _heatmap(table: Any, runs: Runs, manifest: Mapping[str, Any], keys: list[str],
             out: Path) -> str:
    norm = manifest["normalized"]
    a, b = (axis_of(k, table, norm) for k in keys)
    grid = np.full((len(a.groups), len(b.groups)), np.nan)
    for i, ma in enumerate(a.members):
        for j, mb in enumerate(b.members):
            m = _median(runs.t_switch[ma & mb & (runs.status != "failed")])
            grid[i, j] = np.nan if m is None else m
    fig, (ax,) = _figure(1, 6.0)
    im = ax.imshow(grid, origin="lower", aspect="auto", cmap="viridis")
    for (i, j), v in np.ndenumerate(grid):
        ax.text(j, i, MISSING if math.isnan(v) else f"{v:.1f}", ha="center", va="center",
                color="white", fontsize=9)
    ax.set_xticks(range(len(b.groups)), b.groups)
    ax.set_yticks(range(len(a.groups)), a.groups)
    ax.set_xlabel(keys[1])
    ax.set_ylabel(keys[0])
    fig.colorbar(im, ax=ax, label="median first switch to MPC [s]")
    ax.set_title(f"{manifest['name']}: switch time")
    name = f"heatmap_{_safe(keys[0])}_{_safe(keys[1])}.png"
    _save(fig, out / name)
    return name


# ---------------------------------------------------------------- html and entry point

def _html_table(title: str, rows: Sequence[tuple[str, Mapping[str, Any]]]) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in (title, *_HEAD))
    body = "".join("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in (label, *_cells(s)))
                   + "</tr>" for label, s in rows)
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def page(summary: Mapping[str, Any], manifest: Mapping[str, Any], images: Sequence[str]) -> str:
    title = html.escape(f"sweep {summary['name']}")
    parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>{title}</title>",
             "<style>body{font-family:sans-serif;margin:2em;max-width:80em}"
             "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #ccc;"
             "padding:.2em .6em;text-align:right}td:first-child,th:first-child{text-align:left}"
             "img{max-width:100%;display:block;margin:1em 0}</style></head><body>",
             f"<h1>{title}</h1>",
             f"<p>{html.escape(manifest.get('description') or '')}</p>",
             f"<p>{summary['rows']} of {summary['runs']} runs; base preset "
             f"<code>{html.escape(str(manifest.get('base')))}</code>; swept: "
             + ", ".join(f"<code>{html.escape(k)}</code>" for k in manifest["swept"]) + "</p>",
             _html_table("all runs", [("all", summary["overall"])])]
    for key, tab in summary["tables"].items():
        parts.append(f"<h2>{html.escape(key)}</h2>")
        parts.append(_html_table(tab["axis"], [(g["value"], g) for g in tab["groups"]]))
    parts += [f"<img src='{html.escape(n)}' alt='{html.escape(n)}'>" for n in images]
    parts.append("<p>Rows: <code>../results.parquet</code>; these figures: "
                 "<code>summary.json</code>.</p></body></html>")
    return "\n".join(parts)


def write(folder: Path | str, reuse: bool = False) -> tuple[dict[str, Any], Path]:
    """Summarise a sweep folder into ``folder/summary/``; return the summary and the page.

    ``reuse``: keep a summary already written after the last ``results.parquet``.
    """
    folder = Path(folder)
    old, index, results = folder / "summary" / "summary.json", folder / "summary" / \
        "index.html", folder / RESULTS
    if reuse and index.exists() and old.exists() and results.exists() and \
            old.stat().st_mtime >= results.stat().st_mtime:
        try:
            kept = json.loads(old.read_text(encoding="utf-8"))
        except (OSError, ValueError):  # damaged: written anew below
            kept = None
        if isinstance(kept, dict) and {"name", "runs", "rows", "complete", "overall",
                                       "tables"} <= set(kept):
            return kept, index
    table, manifest, _complete = read_results(folder)
    summary = compute(table, manifest)
    out = folder / "summary"
    try:
        out.mkdir(exist_ok=True)
    except OSError as exc:  # a file in its place, no permission
        raise SweepError(f"{out}: cannot create the summary folder ({type(exc).__name__}: "
                         f"{exc.strerror or exc}); move what is there aside") from None
    images = figures(table, manifest, out) if table.num_rows else []
    write_text_atomic(out / "summary.json", json.dumps(summary, indent=1) + "\n")
    index = out / "index.html"
    write_text_atomic(index, page(summary, manifest, images))
    return summary, index
