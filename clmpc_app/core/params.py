"""The one declarative parameter spec.

Every tunable value of clmpc is declared once, in :data:`SPECS`: its default (the paper's
value, as read in docs/paper-reading.md), bounds, step, unit, the paper's symbol, a help text,
the dashboard folder it belongs to and whether it may change while a simulation runs.
Preset validation, ``--set`` overrides and the dashboard's controls all derive from it.

Units are the user's (degrees); each block's ``from_params`` converts to radians. Weights
``W`` are in their native, radian-based units.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, replace
from typing import Any, Literal

from .plant_loader import DEFAULT_PLANT, resolve
from .plant_model import PlantError, PlantModel, subscript
from .text import shorten, show
from .wing_rock import PAPER_W, SHIPPED

Kind = Literal["float", "int", "bool", "choice", "text", "vector", "segments", "changes"]

CONTROLLERS = ("clmpc", "clmrac", "mrac", "baseline")

#: Dashboard folders, in display order.
GROUPS = (
    "Feedback & reference model",
    "Learning",
    "Switch",
    "MPC",
    "Limits",
    "Plant & command",
    "Simulation",
)

PAPER_SEGMENTS = (
    (5.0, 10.0, 30.0),
    (15.0, 20.0, 30.0),
    (25.0, 30.0, 45.0),
    (35.0, 40.0, 45.0),
    (50.0, 53.0, -45.0),
    (53.0, 56.0, 45.0),
    (56.0, 59.0, -45.0),
    (59.0, 60.0, 45.0),
)


#: Blocks of the core that a live change can retune (``ParamSpec.retunes``).
BLOCKS = ("plant", "reference_model", "adaptive_law", "history_stack", "supervisor", "control",
          "mpc")


class ParamError(ValueError):
    """A user-supplied value is not acceptable; the message is one readable line."""


@dataclass(frozen=True, slots=True)
class ParamSpec:
    """Declaration of one tunable value.

    Attributes
    ----------
    key
        Dotted key as written in a preset (``"switch.eps_tol"``); top-level keys have no dot.
    default
        The paper's value (docs/paper-reading.md), in the user's units.
    kind
        Value type: scalars, ``vector`` (fixed ``length``), ``segments`` (command steps),
        ``changes`` (scheduled true-plant changes).
    lo, hi
        Inclusive bounds of a number or of every vector element.
    step
        Slider step in the dashboard.
    unit
        Unit shown to the user ("" for dimensionless).
    symbol
        The paper's symbol, used as the dashboard label.
    help
        One sentence shown as a hint.
    live
        True if the value may change while a simulation runs (applied at the next step);
        False if it needs a rebuild (applied on Reset).
    retunes
        For a live value, the blocks of the core (names in :data:`BLOCKS`) whose settings a
        change replaces; ``"mpc"`` sets the QP up anew.
    group
        Dashboard folder, one of :data:`GROUPS`.
    length
        Number of elements of a ``vector``.
    choices
        Allowed strings of a ``choice``.
    slider
        The practical range ``(lo, hi)`` of the dashboard's slider for a number, narrower
        than the bounds ``lo … hi`` that validation allows (the number box next to it takes
        any valid value); None: no separate practical range.
    log
        The practical range spans decades: the slider moves on log₁₀ of the value.
    """

    key: str
    default: Any
    kind: Kind
    unit: str
    symbol: str
    help: str
    group: str
    live: bool = False
    retunes: tuple[str, ...] = ()
    lo: float | None = None
    hi: float | None = None
    step: float | None = None
    length: int | None = None
    choices: tuple[str, ...] | None = None
    slider: tuple[float, float] | None = None
    log: bool = False

    @property
    def section(self) -> str | None:
        return self.key.split(".", 1)[0] if "." in self.key else None

    @property
    def name(self) -> str:
        return self.key.rsplit(".", 1)[-1]

    @property
    def label(self) -> str:
        return f"{self.symbol} [{self.unit}]" if self.unit else self.symbol

    def allowed(self) -> str:
        """Human description of what the value may be, for error messages."""
        if self.kind == "choice":
            return "one of " + ", ".join(self.choices or ())
        if self.kind == "bool":
            return "true or false"
        if self.kind == "text":
            return "a string"
        rng = f"{_bound(self.lo)} … {_bound(self.hi)}"
        if self.kind == "vector":
            return f"a list of {self.length} numbers in {rng}"
        if self.kind == "int":
            return f"an integer in {rng}"
        if self.kind == "segments":
            return "a list of [t0 s, t1 s, deg] with 0 <= t0 < t1"
        if self.kind == "changes":
            return f"a list of tables {{ t = s, W = [{self.length} numbers] }}"
        return f"a number in {rng}"


def _bound(x: float | None) -> str:
    return "-inf" if x is None else show(x)


def _p(key: str, default: Any, kind: Kind, unit: str, symbol: str, help: str, group: str,
       **kw: Any) -> ParamSpec:
    return ParamSpec(key, default, kind, unit, symbol, help, group, **kw)


_FB, _LE, _SW, _MPC, _LIM, _PC, _SIM = GROUPS

SPECS: tuple[ParamSpec, ...] = (
    _p("name", "custom", "text", "", "name", "Preset name.", _SIM),
    _p("description", "", "text", "", "description", "What this preset demonstrates.", _SIM),
    _p("controller", "clmpc", "choice", "", "controller",
       "clmpc: CL-MRAC with switch to MPC; clmrac: CL-MRAC only; mrac: eq. 9 only; "
       "baseline: PD + inversion, fixed W(0).", _SIM, choices=CONTROLLERS),
    # --- simulation
    _p("sim.duration", 60.0, "float", "s", "T", "Simulated time.", _SIM,
       lo=0.01, hi=3600.0, step=1.0, slider=(10.0, 300.0)),
    _p("sim.dt", 0.01, "float", "s", "Δt", "Simulation step; the plant is integrated with RK4.",
       _SIM, lo=1e-4, hi=0.1, step=0.001),
    _p("sim.x0", (0.0, 0.0), "vector", "deg, deg/s", "x(0)", "Initial roll angle and rate.",
       _SIM, lo=-90.0, hi=90.0, step=1.0, length=2),
    _p("sim.seed", 0, "int", "", "seed", "Seed of the measurement-noise generator.", _SIM,
       lo=0, hi=2**31 - 1, step=1),
    _p("sim.phi_limit", 720.0, "float", "deg", "|φ|_div",
       "The run is declared diverged when |φ| exceeds this.", _SIM, lo=10.0, hi=1e5, step=10.0),
    _p("sim.p_limit", 5000.0, "float", "deg/s", "|p|_div",
       "The run is declared diverged when |p| exceeds this.", _SIM, lo=10.0, hi=1e6, step=10.0),
    # --- plant and command
    _p("plant.model", DEFAULT_PLANT, "text", "", "plant",
       "The plant: a shipped model, 'file.py:Class' or an installed 'clmpc.plants' entry "
       "point (docs/plants.md).", _PC),
    _p("plant.W", PAPER_W, "vector", "", "W*",
       "True wing-rock weights on [1, φ, p, |φ|p, |p|p, φ³] (radian units, eq. 39).", _PC,
       live=True, retunes=("plant",), lo=-100.0, hi=100.0, step=0.01, length=len(PAPER_W)),
    _p("plant.noise", (0.0, 0.0), "vector", "deg, deg/s", "σ_noise",
       "Std of the white measurement noise on the controller's φ and p.", _PC,
       live=True, retunes=("plant",), lo=0.0, hi=20.0, step=0.05, length=2),
    _p("plant.changes", (), "changes", "", "W* changes",
       "Scheduled true-plant changes: at time t the true weights become W.", _PC,
       length=len(PAPER_W)),
    _p("command.kind", "segments", "choice", "", "r(t)",
       "segments: piecewise-constant steps; chirp: swept sine (segments override it).", _PC,
       choices=("segments", "chirp")),
    _p("command.segments", PAPER_SEGMENTS, "segments", "s, s, deg", "r segments",
       "Command steps [t0, t1, value]; r = 0 outside them.", _PC),
    _p("command.amplitude", 30.0, "float", "deg", "A_chirp", "Chirp amplitude.", _PC,
       lo=0.0, hi=90.0, step=1.0),
    _p("command.f0", 0.05, "float", "Hz", "f₀", "Chirp start frequency.", _PC,
       lo=0.0, hi=10.0, step=0.01),
    _p("command.f1", 0.5, "float", "Hz", "f₁", "Chirp end frequency.", _PC,
       lo=0.0, hi=10.0, step=0.01),
    _p("command.t_start", 0.0, "float", "s", "t_start", "Chirp start time.", _PC,
       lo=0.0, hi=3600.0, step=1.0),
    _p("command.t_end", 60.0, "float", "s", "t_end", "Chirp end time.", _PC,
       lo=0.0, hi=3600.0, step=1.0),
    # --- limits
    _p("limits.p_max", 80.0, "float", "deg/s", "p_max", "Roll-rate bound enforced by the MPC.",
       _LIM, live=True, retunes=("control",), lo=1.0, hi=1000.0, step=1.0, slider=(10.0, 200.0)),
    _p("limits.delta_min", -600.0, "float", "deg/s²", "δ_min", "Lower actuator limit.", _LIM,
       live=True, retunes=("control",), lo=-10000.0, hi=0.0, step=10.0, slider=(-1500.0, 0.0)),
    _p("limits.delta_max", 600.0, "float", "deg/s²", "δ_max", "Upper actuator limit.", _LIM,
       live=True, retunes=("control",), lo=0.0, hi=10000.0, step=10.0, slider=(0.0, 1500.0)),
    _p("limits.saturate", True, "bool", "", "saturate",
       "Clip the commanded δ to its limits before it reaches the plant.", _LIM,
       live=True, retunes=("control",)),
    # --- feedback and reference model
    _p("reference_model.wn", 2.0, "float", "rad/s", "ω_n", "Reference-model natural frequency.",
       _FB, live=True, retunes=("reference_model",), lo=0.1, hi=20.0, step=0.1, slider=(0.2, 10.0)),
    _p("reference_model.zeta", 0.5, "float", "", "ζ", "Reference-model damping ratio.", _FB,
       live=True, retunes=("reference_model",), lo=0.05, hi=5.0, step=0.05, slider=(0.1, 2.0)),
    _p("adaptive.K", (4.0, 2.0), "vector", "1/s², 1/s", "K",
       "Linear feedback ν_pd = K e on [φ error, p error] (eq. 6).", _FB,
       live=True, retunes=("control", "adaptive_law"), lo=0.01, hi=100.0, step=0.1, length=2),
    _p("adaptive.Q", (1.0, 1.0), "vector", "", "Q",
       "Diagonal of Q in AᵀP + PA + Q = 0 (eq. 8).", _FB,
       live=True, retunes=("adaptive_law",), lo=1e-3, hi=1e3, step=0.1, length=2),
    # --- learning
    _p("adaptive.gamma_w", 6.0, "float", "", "Γ_W", "Learning rate on the current state (eq. 9).",
       _LE, live=True, retunes=("adaptive_law",), lo=0.0, hi=100.0, step=0.1),
    _p("adaptive.gamma_wb", 6.0, "float", "", "Γ_Wb",
       "Learning rate on stored data (eq. 10).", _LE,
       live=True, retunes=("adaptive_law",), lo=0.0, hi=100.0, step=0.1),
    _p("adaptive.kappa", 0.01, "float", "", "κ",
       "σ-modification gain, active until the history stack has full rank.", _LE,
       live=True, retunes=("adaptive_law",), lo=0.0, hi=10.0, step=0.001,
       slider=(0.001, 1.0), log=True),
    _p("adaptive.w0", (0.0,) * len(PAPER_W), "vector", "", "W(0)", "Initial weight estimate.",
       _LE, lo=-100.0, hi=100.0, step=0.01, length=len(PAPER_W)),
    _p("adaptive.stack_size", 10, "int", "", "p̄",
       "Capacity of the history stack (at least the basis length m).", _LE,
       lo=1, hi=200, step=1, slider=(float(len(PAPER_W)), 50.0)),
    _p("adaptive.rank_tol", 0.1, "float", "", "tol_rank",
       "Before full rank, store a point only if this fraction of its norm is new.", _LE,
       live=True, retunes=("history_stack",), lo=1e-4, hi=0.5, step=0.01),
    _p("adaptive.novelty_tol", 0.08, "float", "", "ε_novel",
       "After full rank, consider a point only if ‖φ − φ_last‖/‖φ‖ reaches this.", _LE,
       live=True, retunes=("history_stack",), lo=0.0, hi=1.0, step=0.01),
    _p("adaptive.normalize", True, "bool", "", "normalize",
       "Judge rank and σ_min on unit-norm columns of Z (the recording test only; the "
       "adaptive law always uses the raw columns).", _LE),
    _p("adaptive.stack_average", True, "bool", "", "1/p",
       "true: the stored-data term of eqs. 10 and 18 is averaged over the p stored points; "
       "false: summed, as in Chowdhary & Johnson's CL-MRAC.", _LE,
       live=True, retunes=("adaptive_law",)),
    _p("adaptive.derivative", "kalman", "choice", "", "ẋ̂",
       "How Δ̂ and the smoothed state of stored points are estimated: kalman: fixed-lag "
       "Kalman smoother; smoother: fixed-lag Savitzky–Golay fit; exact: noise-free truth.",
       _LE, choices=("kalman", "smoother", "exact")),
    _p("adaptive.smoother_half_width", 10, "int", "samples", "h",
       "Half-width of the Savitzky–Golay window; stored points enter h samples late.", _LE,
       lo=2, hi=100, step=1),
    _p("adaptive.smoother_order", 3, "int", "", "n_SG",
       "Degree of the Savitzky–Golay polynomial (1: least-squares slope).", _LE,
       lo=1, hi=4, step=1),
    _p("adaptive.kalman_lag", 10, "int", "samples", "L",
       "Lag of the Kalman smoother; stored points enter L samples late.", _LE,
       lo=1, hi=200, step=1, slider=(1.0, 50.0)),
    _p("adaptive.kalman_sigma_phi", 0.1, "float", "deg", "σ_φ,KF",
       "Measurement-noise std on φ that the Kalman smoother assumes (the sensor's spec).",
       _LE, lo=1e-4, hi=20.0, step=0.01),
    _p("adaptive.kalman_sigma_p", 0.5, "float", "deg/s", "σ_p,KF",
       "Measurement-noise std on p that the Kalman smoother assumes (the sensor's spec).",
       _LE, lo=1e-4, hi=100.0, step=0.05),
    _p("adaptive.kalman_q", 15.0, "float", "rad²/s⁷", "q_Δ",
       "Spectral density of the white noise driving d²Δ/dt² in the Kalman model: how fast "
       "the model error may change.", _LE, lo=1e-6, hi=1e9, step=1.0, slider=(0.1, 1e4), log=True),
    _p("adaptive.kalman_input_gain", True, "bool", "", "β̂δ",
       "Kalman model: δ enters dΔ/dt with the gain ∂(Wᵀφ)/∂p of the current W, so that Δ̂ "
       "follows the kinks of Δ where δ jumps.", _LE),
    # --- switch
    _p("switch.enabled", True, "bool", "", "switch", "Allow the switch to MPC (eq. 11).", _SW,
       live=True, retunes=("supervisor",)),
    _p("switch.eps_tol", 0.03, "float", "rad/s²", "ε_tol",
       "Switch to MPC when the window RMS of Δ̂ − ν_ad is at most this (eq. 11).", _SW,
       live=True, retunes=("supervisor",), lo=0.0, hi=10.0, step=0.005,
       slider=(0.005, 0.2), log=True),
    _p("switch.window", 1.0, "float", "s", "T_w", "Window of the switch test.", _SW,
       lo=0.05, hi=10.0, step=0.05),
    _p("switch.x_min", 5.0, "float", "deg", "‖x‖_min",
       "Excitation gate: every sample in the window needs ‖x‖ at least this.", _SW,
       live=True, retunes=("supervisor",), lo=0.0, hi=90.0, step=0.5, slider=(0.0, 30.0)),
    _p("switch.dwell", 2.0, "float", "s", "T_dwell", "Minimum time between two switches.", _SW,
       live=True, retunes=("supervisor",), lo=0.0, hi=60.0, step=0.1, slider=(0.0, 10.0)),
    _p("switch.switch_back", True, "bool", "", "switch back",
       "Return to adaptive control when the residual exceeds ε_back.", _SW,
       live=True, retunes=("supervisor",)),
    _p("switch.eps_back", 0.5, "float", "rad/s²", "ε_back",
       "Residual above which the plant is taken to have changed.", _SW,
       live=True, retunes=("supervisor",), lo=0.0, hi=100.0, step=0.05,
       slider=(0.1, 2.0), log=True),
    _p("switch.purge_on_back", True, "bool", "", "purge",
       "Empty the history stack when switching back.", _SW, live=True, retunes=("control",)),
    _p("switch.qp_fallback", 5, "int", "", "n_QP",
       "Switch back to adaptive control after this many failed QPs in a row (0: never); "
       "the stack is kept.", _SW, live=True, retunes=("control",), lo=0, hi=1000, step=1,
       slider=(0, 20)),
    _p("switch.bumpless_tau", 0.2, "float", "s", "τ_bump",
       "Time constant of the decaying offset that makes δ continuous at a switch.", _SW,
       live=True, retunes=("control",), lo=0.0, hi=5.0, step=0.05),
    # --- MPC
    _p("mpc.dt", 0.05, "float", "s", "Δt_MPC", "MPC sample time (a multiple of sim.dt).", _MPC,
       lo=1e-3, hi=1.0, step=0.01),
    _p("mpc.horizon", 30, "int", "", "N_p", "Prediction horizon (samples of Δt_MPC).", _MPC,
       lo=2, hi=200, step=1, slider=(5.0, 100.0)),
    _p("mpc.control_horizon", 10, "int", "", "N_c", "Control horizon, N_c ≤ N_p.", _MPC,
       lo=1, hi=200, step=1, slider=(1.0, 50.0)),
    _p("mpc.q_phi", 1.0, "float", "", "q_φ", "Weight on (r − φ)² (eq. 35).", _MPC,
       live=True, retunes=("mpc",), lo=1e-6, hi=1e4, step=0.1, slider=(0.01, 100.0), log=True),
    _p("mpc.r_du", 0.01, "float", "", "r_Δu", "Weight on Δν_avail² (eq. 35).", _MPC,
       live=True, retunes=("mpc",), lo=1e-6, hi=1e3, step=0.001, slider=(1e-4, 1.0), log=True),
    _p("mpc.slack_quadratic", 1e4, "float", "", "ρ", "Quadratic weight on the roll-rate slack.",
       _MPC, live=True, retunes=("mpc",), lo=0.0, hi=1e8, step=100.0, slider=(10.0, 1e6), log=True),
    _p("mpc.slack_linear", 1e3, "float", "", "ρ_lin", "Linear weight on the roll-rate slack.",
       _MPC, live=True, retunes=("mpc",), lo=0.0, hi=1e8, step=100.0, slider=(1.0, 1e5), log=True),
    _p("mpc.K_M", (-4.0, -2.0), "vector", "1/s², 1/s", "K_M", "MPC feedback ν_fb = K_M x (eq. 12).",
       _MPC, lo=-100.0, hi=0.0, step=0.1, length=2),
    _p("mpc.K_B", 4.0, "float", "1/s²", "K_B", "MPC feed-forward gain (eq. 12).", _MPC,
       lo=0.01, hi=100.0, step=0.1),
    _p("mpc.p_margin", 0.02, "float", "", "back-off",
       "The MPC plans against (1 − back-off)·p_max.", _MPC,
       live=True, retunes=("control",), lo=0.0, hi=0.5, step=0.01),
    _p("mpc.gamma", 6.0, "float", "", "Γ", "Learning rate on stored data in MPC (Lemma 1, eq. 18).",
       _MPC, live=True, retunes=("adaptive_law",), lo=0.0, hi=100.0, step=0.1, slider=(0.0, 20.0)),
    _p("mpc.eps", 1e-5, "float", "", "ε_OSQP", "OSQP absolute and relative tolerance.", _MPC,
       lo=1e-10, hi=1e-2, step=1e-6),
    _p("mpc.max_iter", 4000, "int", "", "max_iter",
       "OSQP iteration limit (a failed solve is retried cold with 10×).", _MPC,
       lo=10, hi=1_000_000, step=100),
)

SPEC_BY_KEY: dict[str, ParamSpec] = {s.key: s for s in SPECS}
SECTIONS: tuple[str, ...] = tuple(dict.fromkeys(s.section for s in SPECS if s.section))
TOP_LEVEL: tuple[str, ...] = tuple(s.key for s in SPECS if s.section is None)

#: Keys whose length, labels or defaults come from the plant (:func:`plant_specs`).
PLANT_KEYS = ("plant.W", "plant.changes", "adaptive.w0", "sim.x0", "plant.noise",
              "limits.p_max", "limits.delta_min", "limits.delta_max")

_PLANT_SPECS: dict[int, tuple[PlantModel, dict[str, ParamSpec]]] = {}


def plant_specs(model: PlantModel) -> dict[str, ParamSpec]:
    """The spec of every key for ``model``: :data:`SPEC_BY_KEY` with the per-weight keys of
    the plant's length and term names, and the plant's defaults of x(0) and the limits.

    For the default plant it is :data:`SPEC_BY_KEY` itself.
    """
    if model.name == DEFAULT_PLANT and model is SHIPPED[DEFAULT_PLANT]:
        return SPEC_BY_KEY
    cached = _PLANT_SPECS.get(id(model))
    if cached is not None and cached[0] is model:
        return cached[1]
    m = model.m
    terms = ", ".join(model.terms)
    s1, s2 = model.states
    tu = model.time_unit
    accel = f"deg/{tu}²"
    rate = s2.unit
    by_key = dict(SPEC_BY_KEY)
    by_key["plant.W"] = replace(
        SPEC_BY_KEY["plant.W"], default=tuple(float(w) for w in model.w_true), length=m,
        help=f"True weights W* of {model.name} on [{terms}] (native units).")
    by_key["plant.changes"] = replace(SPEC_BY_KEY["plant.changes"], length=m)
    by_key["adaptive.w0"] = replace(SPEC_BY_KEY["adaptive.w0"], default=(0.0,) * m, length=m)
    by_key["adaptive.stack_size"] = replace(
        SPEC_BY_KEY["adaptive.stack_size"], slider=(float(m), 50.0))
    by_key["sim.x0"] = replace(SPEC_BY_KEY["sim.x0"], default=tuple(map(float, model.x0)),
                               unit=f"{s1.unit}, {rate}",
                               help=f"Initial {s1.label} and {s2.label}.")
    by_key["plant.noise"] = replace(SPEC_BY_KEY["plant.noise"], unit=f"{s1.unit}, {rate}")
    by_key["limits.p_max"] = replace(SPEC_BY_KEY["limits.p_max"],
                                     default=float(model.rate_bound), unit=rate,
                                     help=f"Bound on the {s2.label} enforced by the MPC.")
    lo, hi = model.delta_limits
    by_key["limits.delta_min"] = replace(SPEC_BY_KEY["limits.delta_min"], default=float(lo),
                                         unit=accel)
    by_key["limits.delta_max"] = replace(SPEC_BY_KEY["limits.delta_max"], default=float(hi),
                                         unit=accel)
    _PLANT_SPECS[id(model)] = (model, by_key)
    return by_key


def weight_labels(model: PlantModel) -> tuple[str, ...]:
    """``W₀ · 1``, ``W₁ · φ``, …: one label per weight of ``model``."""
    return tuple(f"W{subscript(i)} · {t}" for i, t in enumerate(model.terms))


def plant_of(reference: Any) -> PlantModel:
    """The plant model ``plant.model = reference`` names, or :class:`ParamError`."""
    if not isinstance(reference, str):
        raise ParamError(f"plant.model: expected a string, got {_show(reference)}")
    try:
        return resolve(reference)
    except PlantError as exc:
        raise ParamError(str(exc)) from None


def get_spec(key: str) -> ParamSpec:
    """Return the spec of ``key`` or raise :class:`ParamError` with a suggestion."""
    try:
        return SPEC_BY_KEY[key]
    except KeyError:
        raise ParamError(f"unknown key '{key}'{suggest(key, SPEC_BY_KEY)}") from None


def suggest(word: str, candidates: Iterable[str]) -> str:
    close = difflib.get_close_matches(word, list(candidates), n=1, cutoff=0.6)
    return f" (did you mean '{close[0]}'?)" if close else ""


def _number(spec: ParamSpec, value: Any, what: str, integer: bool = False) -> float | int:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ParamError(f"{what}: expected a number, got {_show(value)}")
    if integer:
        if isinstance(value, float) and not value.is_integer():
            raise ParamError(f"{what}: expected an integer, got {_show(value)}")
        value = int(value)
    elif not math.isfinite(value):
        raise ParamError(f"{what}: expected a finite number, got {_show(value)}")
    lo, hi = spec.lo, spec.hi
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        raise ParamError(f"{what} = {_show(value)} is out of range; allowed: {spec.allowed()}")
    return value if integer else float(value)


def _show(value: Any) -> str:
    return shorten(show(value, digits=None, quote=True), 60)


def coerce(key: str, value: Any, plant: PlantModel | None = None) -> Any:
    """Validate one value against its spec and return it in canonical, immutable form.

    Parameters
    ----------
    plant
        The plant the value is for (the length of ``plant.W``, ``adaptive.w0`` and the W of
        ``plant.changes``); None: a value for any plant (those keys' elements are checked,
        their number is left to :class:`Params`, which knows the plant).

    Raises
    ------
    ParamError
        With a one-line message naming the key, the value and what is allowed.
    """
    spec = _spec_for(key, value, plant)
    k = spec.kind
    if key == "plant.model":
        return _model_reference(value)
    if k == "float":
        return _number(spec, value, key)
    if k == "int":
        return _number(spec, value, key, integer=True)
    if k == "bool":
        if not isinstance(value, bool):
            raise ParamError(f"{key}: expected true or false, got {_show(value)}")
        return value
    if k in ("text", "choice"):
        if not isinstance(value, str):
            raise ParamError(f"{key}: expected a string, got {_show(value)}")
        if k == "choice" and value not in (spec.choices or ()):
            raise ParamError(f"{key} = {value!r} is not allowed; allowed: {spec.allowed()}"
                             f"{suggest(value, spec.choices or ())}")
        return value
    if k == "vector":
        _check_weight_count(spec, value, plant)
        if not isinstance(value, list | tuple) or len(value) != spec.length:
            raise ParamError(f"{key}: expected {spec.allowed()}, got {_show(value)}")
        return tuple(_number(spec, v, f"{key}[{i}]") for i, v in enumerate(value))
    if k == "segments":
        return _segments(spec, value)
    return _changes(spec, value)


#: Keys with one element per weight of the plant.
WEIGHT_KEYS = ("plant.W", "adaptive.w0", "plant.changes")


def _spec_for(key: str, value: Any, plant: PlantModel | None) -> ParamSpec:
    """The spec ``value`` is checked against: the plant's, or for no plant one that takes a
    per-weight value of any length (:func:`_any_plant`)."""
    if plant is not None:
        return plant_specs(plant).get(key) or get_spec(key)
    spec = get_spec(key)
    return _any_plant(spec, value) if key in WEIGHT_KEYS else spec


def _any_plant(spec: ParamSpec, value: Any) -> ParamSpec:
    """``spec`` with the length ``value`` has (a per-weight key checked without its plant:
    ``--set``, sweep and tune files; the length is checked when the plant is known)."""
    if spec.kind == "vector" and isinstance(value, list | tuple) and len(value) >= 2:
        return replace(spec, length=len(value))
    if spec.kind == "changes" and isinstance(value, list | tuple) and value:
        first = value[0]
        w = first.get("W") if isinstance(first, Mapping) else \
            first[1] if isinstance(first, list | tuple) and len(first) == 2 else None
        if isinstance(w, list | tuple) and len(w) >= 2:
            return replace(spec, length=len(w))
    return spec


def _model_reference(value: Any) -> str:
    """``plant.model``'s value, once the plant it names has loaded."""
    plant_of(value)
    return str(value).strip()


def _check_weight_count(spec: ParamSpec, value: Any, plant: PlantModel | None) -> None:
    """A per-weight vector of the wrong length: say which plant wants how many."""
    if isinstance(value, list | tuple) and len(value) != spec.length \
            and spec.key in ("plant.W", "adaptive.w0"):
        model = plant or SHIPPED[DEFAULT_PLANT]
        n = len(value)
        raise ParamError(f"{spec.key} has {n} entr{'y' if n == 1 else 'ies'} for {model.name}, "
                         f"which has {spec.length} weights on [{', '.join(model.terms)}]")


def _segments(spec: ParamSpec, value: Any) -> tuple[tuple[float, float, float], ...]:
    if not isinstance(value, list | tuple):
        raise ParamError(f"{spec.key}: expected {spec.allowed()}, got {_show(value)}")
    out = []
    for i, seg in enumerate(value):
        where = f"{spec.key}[{i}]"
        if not isinstance(seg, list | tuple) or len(seg) != 3:
            raise ParamError(f"{where}: expected [t0, t1, deg], got {_show(seg)}")
        nums = []
        for v in seg:
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise ParamError(f"{where}: expected three finite numbers, got {_show(seg)}")
            nums.append(float(v))
        t0, t1, deg = nums
        if not 0.0 <= t0 < t1:
            raise ParamError(f"{where} = {_show(seg)}: need 0 <= t0 < t1")
        if abs(deg) > 180.0:
            raise ParamError(f"{where}: command {deg:g} deg is out of range; allowed: -180 … 180")
        out.append((t0, t1, deg))
    return tuple(out)


def _changes(spec: ParamSpec, value: Any) -> tuple[tuple[float, tuple[float, ...]], ...]:
    if not isinstance(value, list | tuple):
        raise ParamError(f"{spec.key}: expected {spec.allowed()}, got {_show(value)}")
    w_spec = SPEC_BY_KEY["plant.W"]
    m = spec.length
    out = []
    for i, ch in enumerate(value):
        where = f"{spec.key}[{i}]"
        if isinstance(ch, Mapping):
            extra = set(ch) - {"t", "W"}
            if extra or set(ch) != {"t", "W"}:
                raise ParamError(f"{where}: expected keys t and W, got {sorted(ch)}")
            t, w = ch["t"], ch["W"]
        elif isinstance(ch, list | tuple) and len(ch) == 2:
            t, w = ch
        else:
            raise ParamError(f"{where}: expected {{ t = s, W = [...] }}, got {_show(ch)}")
        if isinstance(t, bool) or not isinstance(t, int | float) or not math.isfinite(t) or t < 0:
            raise ParamError(f"{where}.t: expected a time >= 0 s, got {_show(t)}")
        if not isinstance(w, list | tuple) or len(w) != m:
            raise ParamError(f"{where}.W: expected a list of {m} numbers, got {_show(w)}")
        out.append((float(t), tuple(_number(w_spec, v, f"{where}.W[{j}]") for j, v in
                                    enumerate(w))))
    return tuple(sorted(out, key=lambda c: c[0]))


class Params(Mapping[str, Any]):
    """An immutable, validated set of values for every key of :data:`SPECS`.

    Missing keys take their defaults, which for the per-weight keys, x(0) and the limits are
    the plant's (``plant.model``, :func:`plant_specs`). Build with :meth:`from_mapping`
    (flat dotted keys) and derive variants with :meth:`replace`; both validate every value
    and the cross-field rules of :func:`check_consistency`.
    """

    __slots__ = ("_plant", "_values")

    def __init__(self, values: Mapping[str, Any] | None = None) -> None:
        values = values or {}
        model = plant_of(coerce("plant.model", values.get("plant.model", DEFAULT_PLANT)))
        specs = plant_specs(model)
        merged = {k: s.default for k, s in specs.items()}
        for key, value in values.items():
            merged[key] = coerce(key, value, model)
        check_consistency(merged, model)
        self._values = merged
        self._plant = model

    @classmethod
    def defaults(cls) -> Params:
        return cls()

    @property
    def plant(self) -> PlantModel:
        """The plant model ``plant.model`` names."""
        return self._plant

    @property
    def specs(self) -> dict[str, ParamSpec]:
        """The spec of every key for this plant (:func:`plant_specs`)."""
        return plant_specs(self._plant)

    def spec(self, key: str) -> ParamSpec:
        """The spec of ``key`` for this plant."""
        return self.specs.get(key) or get_spec(key)

    def __getitem__(self, key: str) -> Any:
        return self._values[key]

    def __iter__(self):  # type: ignore[override]
        return iter(self._values)

    def __len__(self) -> int:
        return len(self._values)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Params) and self._values == other._values

    def __hash__(self) -> int:
        return hash(tuple(sorted((k, repr(v)) for k, v in self._values.items())))

    def __repr__(self) -> str:
        return f"Params(name={self['name']!r}, controller={self['controller']!r})"

    def __getstate__(self) -> dict[str, Any]:
        return dict(self._values)            # a plugin's class may not pickle: its name does

    def __setstate__(self, state: dict[str, Any]) -> None:
        self._values = state
        self._plant = plant_of(state["plant.model"])

    def replace(self, updates: Mapping[str, Any]) -> Params:
        """Return a copy with ``updates`` (dotted keys) applied and validated.

        When ``plant.model`` changes, the plant's keys (:data:`PLANT_KEYS`) that still hold
        the old plant's defaults take the new plant's.
        """
        values = {**self._values, **updates}
        new_ref = updates.get("plant.model")
        if new_ref is not None and new_ref != self._values["plant.model"]:
            old = self.specs
            for key in PLANT_KEYS:
                if key not in updates and values[key] == old[key].default:
                    del values[key]
        return Params(values)

    def with_validated(self, updates: Mapping[str, Any]) -> Params:
        """A copy with ``updates`` whose values come from an already validated set (e.g. a
        scheduled plant change): no re-validation, so that applying n of them costs O(n)."""
        new = Params.__new__(Params)
        new._values = {**self._values, **updates}
        new._plant = self._plant
        return new

    def changed(self) -> dict[str, Any]:
        """Keys whose value differs from the default (the plant's, for the plant's keys)."""
        specs = self.specs
        return {k: v for k, v in self._values.items() if v != specs[k].default}

    def as_dict(self) -> dict[str, Any]:
        return dict(self._values)


def check_consistency(v: Mapping[str, Any], plant: PlantModel | None = None) -> None:
    """Rules that span several keys; raise :class:`ParamError` on the first broken one."""
    model = plant or SHIPPED[DEFAULT_PLANT]
    if v["adaptive.stack_size"] < model.m:
        raise ParamError(f"adaptive.stack_size = {v['adaptive.stack_size']} is below the basis "
                         f"length m = {model.m} of {model.name}")
    dt, duration = v["sim.dt"], v["sim.duration"]
    if duration < dt:
        raise ParamError(f"sim.duration = {duration:g} s is shorter than sim.dt = {dt:g} s")
    ratio = v["mpc.dt"] / dt
    if abs(ratio - round(ratio)) > 1e-6 or round(ratio) < 1:
        raise ParamError(f"mpc.dt = {v['mpc.dt']:g} s must be a whole multiple of "
                         f"sim.dt = {dt:g} s")
    if v["mpc.control_horizon"] > v["mpc.horizon"]:
        raise ParamError(f"mpc.control_horizon = {v['mpc.control_horizon']} must not exceed "
                         f"mpc.horizon = {v['mpc.horizon']}")
    if v["limits.delta_min"] >= v["limits.delta_max"]:
        raise ParamError(f"limits.delta_min = {v['limits.delta_min']:g} must be below "
                         f"limits.delta_max = {v['limits.delta_max']:g}")
    if v["command.t_start"] >= v["command.t_end"]:
        raise ParamError(f"command.t_start = {v['command.t_start']:g} must be below "
                         f"command.t_end = {v['command.t_end']:g}")
    if v["command.f1"] < v["command.f0"]:
        raise ParamError(f"command.f1 = {v['command.f1']:g} Hz must not be below "
                         f"command.f0 = {v['command.f0']:g} Hz")
    window = v["switch.window"]
    if window < 2 * dt:
        raise ParamError(f"switch.window = {window:g} s must cover at least two steps "
                         f"(sim.dt = {dt:g} s)")
    if v["switch.eps_back"] <= v["switch.eps_tol"]:
        raise ParamError(f"switch.eps_back = {v['switch.eps_back']:g} must exceed "
                         f"switch.eps_tol = {v['switch.eps_tol']:g}")


def check_inside_run(v: Mapping[str, Any]) -> None:
    """A preset file's own segments and plant changes must start inside its own run.

    Applied when a preset is loaded, not to later ``--duration`` overrides, which may
    legitimately cut a run short.
    """
    duration = v["sim.duration"]
    for i, (t0, _t1, _r) in enumerate(v["command.segments"]):
        if t0 >= duration:
            raise ParamError(f"command.segments[{i}] starts at {t0:g} s, not inside the run "
                             f"(sim.duration = {duration:g} s)")
    for i, (t, _w) in enumerate(v["plant.changes"]):
        if t >= duration:
            raise ParamError(f"plant.changes[{i}].t = {t:g} s is not inside the run "
                             f"(sim.duration = {duration:g} s)")
