"""What a clmpc recording contains and how it is laid out in the rerun viewer.

Entity paths and timelines are the contract of docs/contracts.md; this module adds extra
entities (constraint lines, measured state, thresholds, the MPC plan) and never renames or
drops a contracted one. Every per-sample entity is one multi-scalar ``rr.Scalars`` whose
series are named (``rr.SeriesLines``, logged once as static) with the export column names,
so a column of ``--export`` and a series of the recording correspond one to one.

============================  ====================================  =====================
entity                        series (names)                        unit
============================  ====================================  =====================
``/roll/angle``               phi, phi_rm, r                        deg
``/roll/rate``                p, p_rm                               deg/s
``/roll/rate_limits``         p_max, -p_max                         deg/s
``/roll/measured``            phi_meas, p_meas                      deg, deg/s
``/control/delta``            delta (applied)                       deg/s²
``/control/delta_cmd``        delta_cmd (before saturation)         deg/s²
``/control/delta_limits``     delta_min, delta_max                  deg/s²
``/control/nu_ad``            nu_ad                                 deg/s²
``/weights/W``                W0 … W{m-1} (m: the plant's weights)      native
``/weights/W_true``           Wtrue0 … Wtrue{m-1} (W*)              native
``/mode``                     mode (0 adaptive, 1 MPC)              –
``/learning/sigma_min``       sigma_min                             –
``/learning/rank``            rank                                  –
``/learning/stack_points``    stack_points                          –
``/learning/rate/predicted``  predicted (Γ λ_min(Σφφᵀ)/p)           1/s
``/learning/rate/observed``   observed (−d/dt ln‖W − W*‖, 1 s fit)  1/s
``/switch/residual``          residual (window RMS)                 rad/s²
``/switch/thresholds``        eps_tol, eps_back                     rad/s²
``/mpc/qp_us``                qp_us (0 where no QP ran)             µs
``/events``                   rr.TextLog                            –
``/mpc/prediction``           rr.LineStrips2D: φ, p, ν_avail plans  see below
``/mpc/prediction/guides``    rr.LineStrips2D: r, ±p_max            see below
``/learning/stack``           rr.Points2D: stored (φ, p)            deg, deg/s; see below
``/learning/stack/replaced``  rr.Points2D: the last point replaced  deg, deg/s
``/learning/stack/bounds``    rr.LineStrips2D: ±p_max               deg/s
``/params``                   rr.TextDocument (static): the preset  –
``/plant``                    rr.TextDocument (static): the plant   –
============================  ====================================  =====================

The stored series names are the export columns for every plant; the blueprint shows them in
the plant's words (view titles, ``SeriesLines:names`` overrides: :mod:`.plant_names`).

The MPC plan is drawn in a 2D view: x is the time ahead of the solve in hundredths of a
second (:data:`PLAN_X_PER_S` units per second; the first point is the measured state at the
solve), y is the value in deg, deg/s or deg. Rerun's 2D views point y down, so the strips store
``-value`` (:data:`PLAN_Y_SIGN`) and the plot reads the right way up;
:meth:`~clmpc_app.outputs.recording.reader.LoadedRecording.plans` undoes it. In the viewer, scrub
the timeline and the view shows the latest plan.

The history stack is drawn in a 2D phase plane (x = φ in deg, y = −p in deg/s, the same
y sign as the plan), logged only on the samples where the stack changed (a point stored or
replaced, a purge) and once at step 0: ``/learning/stack`` holds every stored point, the
newest one marked by its class id (:data:`STACK_CLASSES`), colour and radius;
``/learning/stack/replaced`` the point that the last replacement removed from the stack (no
longer stored; empty after a purge); ``/learning/stack/bounds`` the lines ±p_max (logged
when p_max changes). Controllers without a history stack (mrac, baseline) log none of the
three. :meth:`~clmpc_app.outputs.recording.reader.LoadedRecording.stack_frames` reads them back.
The rates on ``/learning/rate/*`` are :class:`~clmpc_app.analysis.inspector.RateTracker` 's, every
sample (observed is NaN while its window fills and after a plant change).
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import rerun as rr
import rerun.blueprint as rrb

from ...config.presets import to_toml
from ...core.plant_loader import DEFAULT_PLANT, resolve
from ...core.plant_model import PlantModel
from ...core.records import COLUMNS, basis_length, columns
from .plant_names import PLANT_DOC, PlantWords, display_names

TIMELINE_TIME = "sim_time"
TIMELINE_STEP = "step"
APPLICATION_ID = "clmpc"

EVENTS = "/events"
#: Compared runs (``clmpc run --compare``) live below ``/compare/<controller>``.
COMPARE = "/compare"
PARAMS_DOC = "/params"
PLAN = "/mpc/prediction"
PLAN_GUIDES = "/mpc/prediction/guides"
STACK = "/learning/stack"
STACK_REPLACED = "/learning/stack/replaced"
STACK_BOUNDS = "/learning/stack/bounds"
RATE_PREDICTED = "/learning/rate/predicted"
RATE_OBSERVED = "/learning/rate/observed"
PLAN_LEGEND = "/mpc/prediction/legend"
STACK_LEGEND = "/learning/stack/legend"
#: The run summary (markdown, static): logged as a placeholder when a stream opens and with
#: the metrics when the run's recording closes (:mod:`.review`).
SUMMARY = "/summary"
#: The state lanes (``rr.StateChange``): mode, history-stack rank, plant (:mod:`.review`).
STATE = "/state"
LANE_MODE = "/state/mode"
LANE_RANK = "/state/rank"
LANE_PLANT = "/state/plant"
STATE_COMPARE = "/state/compare"
#: The 3D scene (:mod:`.scene`).
SCENE = "/scene"
#: Tabs of the default blueprint's lower half, in order.
TABS = ("Tracking", "Learning", "MPC and switch", "Parameters")

#: x units per second of time ahead in the plan view.
PLAN_X_PER_S = 100.0
#: The plan stores ``PLAN_Y_SIGN * value`` as y (rerun 2D views point y down).
PLAN_Y_SIGN = -1.0
#: Instances of :data:`PLAN` in order, and of :data:`PLAN_GUIDES`.
PLAN_SERIES = ("phi", "p", "nu_avail")
PLAN_GUIDE_SERIES = ("r", "p_max", "-p_max")
#: The stack's 2D view stores ``STACK_Y_SIGN * p`` as y (y points down in rerun).
STACK_Y_SIGN = -1.0
#: Half the length of the ±p_max lines in the stack view, deg of φ.
STACK_BOUNDS_HALF_WIDTH = 180.0

Color = tuple[int, int, int]
BLUE: Color = (31, 119, 180)
ORANGE: Color = (255, 127, 14)
GREEN: Color = (44, 160, 44)
RED: Color = (214, 39, 40)
PURPLE: Color = (148, 103, 189)
GRAY: Color = (127, 127, 127)
DARK: Color = (60, 60, 60)
LIGHT_BLUE: Color = (120, 180, 230)
WEIGHT_COLORS: tuple[Color, ...] = (BLUE, ORANGE, GREEN, RED, PURPLE, (140, 86, 75),
                                     (227, 119, 194), (127, 127, 127), (188, 189, 34),
                                     (23, 190, 207))
#: W* is drawn as a wide translucent band in its weight's colour behind the thin W line.
W_TRUE_ALPHA = 70
W_TRUE_COLORS: tuple[tuple[int, ...], ...] = tuple((*c, W_TRUE_ALPHA) for c in WEIGHT_COLORS)

#: Per-sample fields kept by the recorder's buffer (export columns plus a few extras).
FIELDS: tuple[str, ...] = (
    "step", "t", "phi", "p", "phi_meas", "p_meas", "phi_rm", "p_rm", "r", "delta",
    "delta_cmd", "nu_ad", "mode", "rank", "sigma_min", "residual", "qp_us", "delta_min",
    "delta_max", "p_max", "stack_points",
)
#: Fields computed at flush time from other fields or from the parameters.
DERIVED: tuple[str, ...] = ("-p_max", "eps_tol", "eps_back", "predicted", "observed")


@dataclass(frozen=True, slots=True)
class Series:
    """One per-sample entity: a multi-scalar ``rr.Scalars`` and its static styling.

    Attributes
    ----------
    path
        Entity path.
    names
        Series names; each is a :data:`FIELDS` or :data:`DERIVED` name, or ``W<i>`` /
        ``Wtrue<i>``.
    colors
        One RGB color per series.
    widths
        One line width (UI points) per series.
    step
        Draw as a staircase (discrete signals such as the mode).
    """

    path: str
    names: tuple[str, ...]
    colors: tuple[tuple[int, ...], ...]
    widths: tuple[float, ...]
    step: bool = False

    def styling(self) -> rr.SeriesLines:
        """The static ``rr.SeriesLines`` of this entity."""
        mode = rr.components.InterpolationMode.StepAfter if self.step else None
        return rr.SeriesLines(names=list(self.names), colors=list(self.colors),
                              widths=list(self.widths), interpolation_mode=mode)


def _s(path: str, names: tuple[str, ...], colors: tuple[tuple[int, ...], ...],
       widths: tuple[float, ...] | None = None, step: bool = False) -> Series:
    return Series(path, names, colors, widths or (2.0,) * len(names), step)


def _weight_colors(m: int, alpha: int | None = None) -> tuple[tuple[int, ...], ...]:
    cs = tuple(WEIGHT_COLORS[i % len(WEIGHT_COLORS)] for i in range(m))
    return cs if alpha is None else tuple((*c, alpha) for c in cs)


@functools.cache
def series_for(m: int) -> tuple[Series, ...]:
    """The per-sample entities of a run whose plant has m weights (``W0`` … ``W{m-1}``)."""
    return (
        _s("/roll/angle", ("phi", "phi_rm", "r"), (BLUE, ORANGE, DARK), (2.0, 1.5, 1.0)),
        _s("/roll/rate", ("p", "p_rm"), (BLUE, ORANGE), (2.0, 1.5)),
        _s("/roll/rate_limits", ("p_max", "-p_max"), (RED, RED), (1.0, 1.0)),
        _s("/roll/measured", ("phi_meas", "p_meas"), (LIGHT_BLUE, GRAY), (1.0, 1.0)),
        _s("/control/delta", ("delta",), (BLUE,)),
        _s("/control/delta_cmd", ("delta_cmd",), (LIGHT_BLUE,), (1.0,)),
        _s("/control/delta_limits", ("delta_min", "delta_max"), (RED, RED), (1.0, 1.0)),
        _s("/control/nu_ad", ("nu_ad",), (GREEN,), (1.0,)),
        _s("/weights/W", tuple(f"W{i}" for i in range(m)), _weight_colors(m), (1.5,) * m),
        _s("/weights/W_true", tuple(f"Wtrue{i}" for i in range(m)),
           _weight_colors(m, W_TRUE_ALPHA), (7.0,) * m),
        _s("/mode", ("mode",), (PURPLE,), step=True),
        _s("/learning/sigma_min", ("sigma_min",), (GREEN,)),
        _s("/learning/rank", ("rank",), (GRAY,), (1.0,), step=True),
        _s("/learning/stack_points", ("stack_points",), (DARK,), (1.0,), step=True),
        _s(RATE_PREDICTED, ("predicted",), (GREEN,), (2.0,)),
        _s(RATE_OBSERVED, ("observed",), (BLUE,), (1.5,)),
        _s("/switch/residual", ("residual",), (BLUE,)),
        _s("/switch/thresholds", ("eps_tol", "eps_back"), (GREEN, RED), (1.0, 1.0)),
        _s("/mpc/qp_us", ("qp_us",), (GRAY,), (1.0,)),
    )


#: The default plant's basis length.
DEFAULT_M = basis_length(COLUMNS)
SERIES: tuple[Series, ...] = series_for(DEFAULT_M)
SERIES_BY_PATH: dict[str, Series] = {s.path: s for s in SERIES}


@functools.cache
def column_entity(m: int) -> dict[str, tuple[str, int]]:
    """Export column -> (entity path, series index): where each ``--export`` column of a
    plant with m weights is recorded."""
    names = columns(m)
    out = {name: (s.path, i) for s in series_for(m) for i, name in enumerate(s.names)
           if name in names}
    assert set(out) == set(names) - {"t"}, "every export column is recorded"
    return out


#: Export column -> (entity path, series index) for the default plant.
COLUMN_ENTITY: dict[str, tuple[str, int]] = column_entity(DEFAULT_M)

PLAN_COLORS: tuple[Color, ...] = (BLUE, ORANGE, GREEN)
GUIDE_COLORS: tuple[Color, ...] = (DARK, RED, RED)


def plan_labels(plant: PlantModel | None = None) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """The labels of the plan's strips and of its guides in ``plant``'s symbols and units
    (the default plant's if None: ``φ plan (deg)`` …, ``r (deg)``, ``+p_max (deg/s)`` …)."""
    w = PlantWords.of(plant if plant is not None else resolve(DEFAULT_PLANT))
    return ((f"{w.x1} plan ({w.x1_unit})", f"{w.x2} plan ({w.x2_unit})",
             f"ν_avail plan ({w.x1_unit})"),
            (f"r ({w.x1_unit})", f"+{w.x2}_max ({w.x2_unit})", f"-{w.x2}_max ({w.x2_unit})"))


#: Class ids of the ``/learning/stack`` points: (id, label, colour, radius in UI points).
STACK_STORED, STACK_NEWEST, STACK_NEWEST_REPLACING = 0, 1, 2
STACK_CLASSES: tuple[tuple[int, str, Color, float], ...] = (
    (STACK_STORED, "stored point", BLUE, 4.0),
    (STACK_NEWEST, "newest point (appended)", ORANGE, 7.0),
    (STACK_NEWEST_REPLACING, "newest point (replaced an older one)", RED, 7.0),
)
REPLACED_LABEL = "last replaced (removed)"
REPLACED_COLOR, REPLACED_RADIUS = GRAY, 6.0


@functools.cache
def static_styling(m: int = DEFAULT_M, plant: PlantModel | None = None
                   ) -> tuple[tuple[str, Any], ...]:
    """Every static (entity, archetype) pair: series styling and plan legends (cached).

    The stack's points and the plan's strips carry no labels of their own (ten "stored
    point" labels on top of each other); each view has a legend entity instead
    (:func:`legends`), one entry per class.
    """
    items: list[tuple[str, Any]] = [(s.path, s.styling()) for s in series_for(m)]
    radius = rr.Radius.ui_points(1.5)
    plan, guides = plan_labels(plant)
    items.append((PLAN, rr.LineStrips2D.from_fields(
        colors=list(PLAN_COLORS), labels=list(plan), radii=radius, show_labels=False)))
    items.append((PLAN_GUIDES, rr.LineStrips2D.from_fields(
        colors=list(GUIDE_COLORS), labels=list(guides), radii=rr.Radius.ui_points(0.75),
        show_labels=False)))
    items.append((STACK, rr.AnnotationContext(
        [rr.AnnotationInfo(id=i, label=label, color=color)
         for i, label, color, _ in STACK_CLASSES])))
    items.append((STACK, rr.Points2D.from_fields(show_labels=False)))
    items.append((STACK_REPLACED, rr.Points2D.from_fields(
        colors=[REPLACED_COLOR], radii=rr.Radius.ui_points(REPLACED_RADIUS),
        labels=[REPLACED_LABEL], show_labels=False)))
    items.append((STACK_BOUNDS, rr.LineStrips2D.from_fields(
        colors=[RED, RED], labels=[guides[1].split(" ")[0], guides[2].split(" ")[0]],
        radii=rr.Radius.ui_points(0.75),
        show_labels=False)))
    return tuple(items)


def _plan_bounds(horizon_s: float) -> tuple[list[float], list[float]]:
    """x and y range of the plan view; the left 30 % (before the solve) holds the legend."""
    x_end = horizon_s * PLAN_X_PER_S
    return [-0.45 * x_end, 1.05 * x_end], [-100.0, 100.0]


def _stack_bounds(p_max: float) -> tuple[list[float], list[float]]:
    """x and y range of the stack view; φ < -100° (beyond the stored states) holds the
    legend."""
    y_end = 1.25 * abs(p_max)
    return [-230.0, 95.0], [-y_end, y_end]


def legends(horizon_s: float = 1.5, p_max: float = 80.0, plant: PlantModel | None = None
            ) -> tuple[tuple[str, Any], ...]:
    """The static legends of the plan and stack views: one labelled marker per class, in the
    views' top-left corner (:data:`PLAN_LEGEND`, :data:`STACK_LEGEND`), in ``plant``'s
    symbols and units."""
    (x0, x1), (y0, y1) = _plan_bounds(horizon_s)
    dx, dy = (x1 - x0), (y1 - y0)
    plan, guides = plan_labels(plant)
    plan_entries = [*zip(plan, PLAN_COLORS, strict=True), (guides[0], DARK),
                    ("±" + guides[1][1:], RED)]
    strips = [[[x0 + 0.10 * dx, y0 + (0.06 + 0.07 * k) * dy],
               [x0 + 0.16 * dx, y0 + (0.06 + 0.07 * k) * dy]] for k in range(len(plan_entries))]
    plan = rr.LineStrips2D(strips, colors=[c for _, c in plan_entries],
                           labels=[label for label, _ in plan_entries],
                           radii=rr.Radius.ui_points(2.0), show_labels=True)
    (sx0, sx1), (sy0, sy1) = _stack_bounds(p_max)
    stack_entries = [(label, color, radius) for _, label, color, radius in STACK_CLASSES]
    stack_entries.append((REPLACED_LABEL, REPLACED_COLOR, REPLACED_RADIUS))
    pts = [[sx0 + 0.2 * (sx1 - sx0), sy0 + (0.06 + 0.07 * k) * (sy1 - sy0)]
           for k in range(len(stack_entries))]
    stack = rr.Points2D(pts, colors=[c for _, c, _ in stack_entries],
                        radii=[-r for _, _, r in stack_entries],
                        labels=[label for label, _, _ in stack_entries], show_labels=True)
    return ((PLAN_LEGEND, plan), (STACK_LEGEND, stack))


def params_document(params: Mapping[str, Any]) -> rr.TextDocument:
    """The run's parameters as a static TOML document (the preset that reproduces the run)."""
    text = f"# parameters of this run\n\n```toml\n{to_toml(params)}```\n"  # type: ignore[arg-type]
    return rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN)


def _plot(name: str, *paths: str, y_range: tuple[float, float] | None = None,
          names: Mapping[str, tuple[str, ...]] | None = None) -> rrb.TimeSeriesView:
    """A time-series view whose series are named in its title (the legend, which would sit
    on the curves, is hidden; hovering a curve names it too, with ``names``: entity ->
    the series names to show instead of the stored ones)."""
    axis = rrb.ScalarAxis(range=y_range) if y_range is not None else None
    overrides = {path: rr.SeriesLines.from_fields(names=list(names[path]))
                 for path in paths if names is not None and path in names}
    return rrb.TimeSeriesView(
        name=name, origin="/", contents=list(paths), axis_y=axis,
        plot_legend=rrb.PlotLegend(rrb.Corner2D.RightTop, visible=False),
        overrides=overrides or None)


def blueprint(horizon_s: float = 1.5, p_max: float = 80.0,
              active_tab: int | str = 0, plant: PlantModel | None = None) -> rrb.Blueprint:
    """The default layout (1600 × 1000 in mind): on top the run summary, the aircraft in 3D,
    the state lanes and the events; below, in tabs (:data:`TABS`), the tracking plots, the
    learning diagnostics with the stack's phase plane, the MPC plan with the switch residual,
    and the parameters with the plant.

    Parameters
    ----------
    horizon_s
        MPC prediction horizon (N_p · Δt_MPC), s; sets the plan view's x range.
    p_max
        Roll-rate bound, deg/s; sets the stack view's y range.
    active_tab
        The tab shown first (index into :data:`TABS` or its name).
    plant
        The run's plant (the default plant if None): the view titles and the series names
        the views show are in its symbols, units and terms (:mod:`.plant_names`).
    """
    plant = plant if plant is not None else resolve(DEFAULT_PLANT)
    w, names = PlantWords.of(plant), display_names(plant)
    (px, py), (sx, sy) = _plan_bounds(horizon_s), _stack_bounds(p_max)
    plan = rrb.Spatial2DView(
        name="MPC plan at the last solve (x: time ahead in 1/100 s)", origin=PLAN,
        contents=["$origin/**"], visual_bounds=rrb.VisualBounds2D(x_range=px, y_range=py))
    stack = rrb.Spatial2DView(
        name=f"History stack: {w.x1} ({w.x1_unit}) →, {w.x2} ({w.x2_unit}) ↑, ±{w.x2}_max red",
        origin=STACK, contents=["$origin/**"],
        visual_bounds=rrb.VisualBounds2D(x_range=sx, y_range=sy))
    top = rrb.Horizontal(
        rrb.TextDocumentView(name="Run summary", origin=SUMMARY),
        rrb.Spatial3DView(
            name=f"{w.mesh_title.capitalize()}: {w.x1} (grey), reference {w.x1}_rm (blue ghost), "
                 "command r (orange)",
            origin=SCENE, contents=["$origin/**"], line_grid=rrb.LineGrid3D(visible=False),
            eye_controls=rrb.EyeControls3D(position=[-4.2, -1.2, 1.4],
                                           look_target=[0.4, 0.0, 0.0], eye_up=[0, 0, 1])),
        rrb.Vertical(
            rrb.StateTimelineView(name="Mode · history-stack rank · plant", origin=STATE,
                                  contents=["$origin/**"]),
            rrb.TextLogView(name="Events", origin=EVENTS),
            row_shares=[1.0, 1.0]),
        column_shares=[1.25, 1.0, 1.35],
    )
    tracking = rrb.Vertical(
        _plot(f"{w.x1_label.capitalize()} ({w.x1_unit}): {w.x1} blue, {w.x1}_rm orange, "
              "command r black", "/roll/angle", names=names),
        _plot(f"{w.x2_label.capitalize()} ({w.x2_unit}): {w.x2} blue, {w.x2}_rm orange, "
              f"±{w.x2}_max red", "/roll/rate", "/roll/rate_limits", names=names),
        _plot(f"Input ({w.input_unit}): δ applied blue, δ_cmd light blue, adaptive ν_ad green, "
              "limits red", "/control/delta", "/control/delta_cmd", "/control/nu_ad",
              "/control/delta_limits"),
        name=TABS[0])
    learning = rrb.Horizontal(
        rrb.Vertical(
            _plot(f"Weights {w.w_range} on [{', '.join(w.terms)}] (thin lines) and W* "
                  "(wide pale bands, same colour)", "/weights/W", "/weights/W_true",
                  names=names),
            rrb.Horizontal(
                _plot("σ_min(Z) of the history stack", "/learning/sigma_min"),
                _plot("Rank (grey) and points stored (black)", "/learning/rank",
                      "/learning/stack_points"),
            ),
            _plot(f"Convergence rate (1/{w.time_unit}): predicted Γ λ_min/p green, observed blue",
                  RATE_PREDICTED, RATE_OBSERVED),
            row_shares=[1.3, 1.0, 1.0]),
        stack,
        column_shares=[1.4, 1.0], name=TABS[1])
    mpc = rrb.Horizontal(
        plan,
        rrb.Vertical(
            _plot(f"Switch residual (blue) against ε_tol green, ε_back red (rad/{w.time_unit}²)",
                  "/switch/residual", "/switch/thresholds"),
            _plot("QP solve time (µs; 0: no QP)", "/mpc/qp_us"),
            _plot(f"{w.x2_label.capitalize()} {w.x2} (blue) against the MPC's bound "
                  f"±{w.x2}_max (red), {w.x2_unit}", "/roll/rate", "/roll/rate_limits",
                  names=names),
        ),
        column_shares=[1.3, 1.0], name=TABS[2])
    params = rrb.Horizontal(
        rrb.TextDocumentView(name="Parameters (TOML)", origin=PARAMS_DOC),
        rrb.TextDocumentView(name=f"Plant {plant.name}", origin=PLANT_DOC),
        column_shares=[1.0, 1.0], name=TABS[3])
    return rrb.Blueprint(
        rrb.Vertical(top, rrb.Tabs(tracking, learning, mpc, params, active_tab=active_tab),
                     row_shares=[1.2, 1.8]),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(timeline=TIMELINE_TIME, state="collapsed"),
    )
