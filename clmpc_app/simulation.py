"""The closed loop of Fig. 1: plant, CL-MRAC, switch supervisor and MPC, one sample a step.

:class:`Simulation` owns all state and advances one sample per :meth:`Simulation.step`,
returning a :class:`~clmpc_app.records.StepRecord`; a background thread can drive it, and
:func:`run` drives it to the end. Internally everything is in radians; records are in the
user's units (DESIGN.md section 1).

Per step k (t = k·dt):

1. scheduled true-plant changes; measurement x̃ = x + noise;
2. derivative estimate Δ̂ for the sample h steps back (fixed-lag smoother) or now (exact);
   the switch residual Wᵀφ − Δ̂ and the history-stack offer of that sample;
3. supervisor decision (eq. 11, switch back), with bumpless transfer;
4. control: adaptive δ = ν_rm + K e − ν_ad (eq. 6), or MPC δ = ν_fb + K_B ν_avail − ν_ad
   (eq. 12) with ν_avail from the QP every Δt_MPC and clipped to eq. (14) every step;
5. the record; then the weight update (eq. 9/10 in adaptive mode, eq. 18 in MPC mode,
   explicit Euler) and the plant (RK4, δ held), reference model and input integral.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .command import Chirp, ReferenceModel, command_signal
from .learning import FixedLagSmoother, HistoryStack, lyapunov_p
from .mpc import IncrementalMPC, MPCSettings
from .params import SPEC_BY_KEY, ParamError, Params
from .plant import N_BASIS, basis_tuple, dot6, rk4_step, uncertainty
from .records import (
    MODE_ADAPTIVE,
    MODE_MPC,
    Event,
    EventKind,
    Prediction,
    StepRecord,
    Trace,
)
from .supervisor import Supervisor, SwitchSettings

DEG = 180.0 / math.pi
RAD = math.pi / 180.0

#: Weights beyond this magnitude mean the learning law itself diverged (explicit Euler is
#: unstable once dt·Γ·λ_max(Σ z zᵀ)/p > 2, e.g. far outside the flight envelope).
W_LIMIT = 1e6

#: Controllers that learn on stored data (and so keep a history stack).
_USES_STACK = ("clmpc", "clmrac")


class SimulationError(Exception):
    """The simulation cannot continue (already finished, or an internal fault)."""


@dataclass(slots=True)
class _Live:
    """Live-tunable values in internal units, refreshed by :meth:`Simulation.set_params`."""

    k: tuple[float, float] = (4.0, 2.0)
    pb: tuple[float, float] = (0.0, 0.0)
    gamma_w: float = 6.0
    gamma_wb: float = 6.0
    kappa: float = 0.01
    gamma_mpc: float = 6.0
    w_true: tuple[float, ...] = ()
    noise: tuple[float, float] = (0.0, 0.0)
    p_max: float = 0.0
    p_plan: float = 0.0
    d_min: float = 0.0
    d_max: float = 0.0
    saturate: bool = True
    bump_decay: float = 0.0
    version: int = 0


class Simulation:
    """One closed-loop run of the wing-rock problem.

    Parameters
    ----------
    params
        Validated parameters; see :mod:`clmpc_app.params`.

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
    """

    def __init__(self, params: Params) -> None:
        self.params = params
        v = params
        self.controller: str = v["controller"]
        self.dt = dt = v["sim.dt"]
        self.n_samples = int(round(v["sim.duration"] / dt)) + 1
        self.k = 0
        self.done = False
        self.diverged = False
        self.qp_solves = 0
        self.qp_failures = 0
        self._rng = np.random.default_rng(v["sim.seed"])
        x0 = v["sim.x0"]
        self.phi, self.p = x0[0] * RAD, x0[1] * RAD
        self.w: tuple[float, ...] = tuple(map(float, v["adaptive.w0"]))  # W, native units
        self.mode = MODE_ADAPTIVE
        self._changes = list(v["plant.changes"])
        self._pending: list[Event] = []
        self._live = _Live()
        self._refresh_live(v)
        self._phi_limit = v["sim.phi_limit"] * RAD
        self._p_limit = v["sim.p_limit"] * RAD

        times = np.arange(self.n_samples) * dt
        chirp = None
        if v["command.kind"] == "chirp":
            chirp = Chirp(v["command.amplitude"] * RAD, v["command.f0"], v["command.f1"],
                          v["command.t_start"], v["command.t_end"])
        segments = [(a, b, c * RAD) for a, b, c in v["command.segments"]]
        self._r = command_signal(times, segments, chirp).tolist()
        self._times = [round(k * dt, 9) for k in range(self.n_samples)]

        self.ref = ReferenceModel(v["reference_model.wn"], v["reference_model.zeta"], dt)
        self.ref.reset(self.phi, self.p)

        self.stack = HistoryStack(v["adaptive.stack_size"], N_BASIS, v["adaptive.rank_tol"],
                                  v["adaptive.novelty_tol"], v["adaptive.normalize"])
        self._exact = v["adaptive.derivative"] == "exact"
        self.smoother = FixedLagSmoother(v["adaptive.smoother_half_width"], dt)
        lag = 0 if self._exact else self.smoother.lag
        # measured states of the last lag+1 samples; [0] is sample k − lag
        self._hist_phi: deque[float] = deque([0.0] * (lag + 1), maxlen=lag + 1)
        self._hist_p: deque[float] = deque([0.0] * (lag + 1), maxlen=lag + 1)
        self._integral = 0.0                 # ∫δ dt of the applied input, rad/s

        self.supervisor = Supervisor(int(round(v["switch.window"] / dt)), SwitchSettings(
            v["switch.enabled"] and self.controller == "clmpc", v["switch.eps_tol"],
            v["switch.x_min"], v["switch.dwell"], v["switch.switch_back"],
            v["switch.eps_back"]))
        self._purge_on_back = v["switch.purge_on_back"]

        km = v["mpc.K_M"]
        self._km = (float(km[0]), float(km[1]))
        self._kb = float(v["mpc.K_B"])
        self._mpc_every = int(round(v["mpc.dt"] / dt))
        self.mpc: IncrementalMPC | None = None
        self._planner: _Planner | None = None
        if self.controller == "clmpc":
            self._install_mpc(v)
        self._nu_avail = 0.0
        self._mpc_phase = 0
        self._learns = self.controller != "baseline"
        self._records = self.controller in _USES_STACK
        self._map_key: tuple[int, int, int] | None = None
        self._map_rows: tuple[float, ...] = ()
        self._bump = 0.0          # decaying offset added to δ after a switch, rad/s²
        self.wall_s = 0.0

    # ------------------------------------------------------------------ configuration
    def _install_mpc(self, v: Mapping[str, Any]) -> None:
        """Build the MPC (one OSQP setup) and the planner that turns its solves into plans."""
        km, kb = self._km, self._kb
        a_m = np.array([[0.0, 1.0], [km[0], km[1]]])
        b_m = np.array([[0.0], [kb]])
        self.mpc = IncrementalMPC(a_m, b_m, MPCSettings(
            v["mpc.dt"], v["mpc.horizon"], v["mpc.control_horizon"], v["mpc.q_phi"],
            v["mpc.r_du"], v["mpc.slack_quadratic"], v["mpc.slack_linear"], v["mpc.eps"],
            v["mpc.max_iter"]))
        self._planner = _Planner(self.mpc)

    def _refresh_live(self, v: Mapping[str, Any]) -> None:
        lv = self._live
        k0, k1 = v["adaptive.K"]
        lv.k = (float(k0), float(k1))
        pb = lyapunov_p(lv.k, tuple(v["adaptive.Q"]))[:, 1]  # P B with B = [0, 1]ᵀ
        lv.pb = (float(pb[0]), float(pb[1]))
        lv.gamma_w = v["adaptive.gamma_w"]
        lv.gamma_wb = v["adaptive.gamma_wb"]
        lv.kappa = v["adaptive.kappa"]
        lv.gamma_mpc = v["mpc.gamma"]
        # Python floats throughout: one numpy scalar here would slow every later operation
        lv.w_true = tuple(map(float, v["plant.W"]))
        lv.noise = (v["plant.noise"][0] * RAD, v["plant.noise"][1] * RAD)
        lv.p_max = v["limits.p_max"] * RAD
        lv.p_plan = lv.p_max * (1.0 - v["mpc.p_margin"])
        lv.d_min = v["limits.delta_min"] * RAD
        lv.d_max = v["limits.delta_max"] * RAD
        lv.saturate = v["limits.saturate"]
        tau = v["switch.bumpless_tau"]
        lv.bump_decay = math.exp(-self.dt / tau) if tau > 0 else 0.0
        lv.version += 1

    def set_params(self, updates: Mapping[str, Any], source: str = "user") -> list[Event]:
        """Apply live-tunable values at the next step; return one event per changed value.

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
        for key in updates:
            old, val = self.params[key], new[key]
            if old != val:
                kind: EventKind = "plant_change" if key == "plant.W" else "param_change"
                events.append(Event(t, self.k, kind, f"{key}: {_fmt(old)} -> {_fmt(val)}"
                                    f" ({source})"))
        self.params = new
        self._refresh_live(new)
        ref = self.ref
        if (ref.wn, ref.zeta) != (new["reference_model.wn"], new["reference_model.zeta"]):
            ref.set_dynamics(new["reference_model.wn"], new["reference_model.zeta"])
        st = self.stack
        st.rank_tol, st.novelty_tol = new["adaptive.rank_tol"], new["adaptive.novelty_tol"]
        ss = self.supervisor.settings
        ss.enabled = new["switch.enabled"] and self.controller == "clmpc"
        ss.eps_tol, ss.x_min = new["switch.eps_tol"], new["switch.x_min"]
        ss.dwell, ss.switch_back = new["switch.dwell"], new["switch.switch_back"]
        ss.eps_back = new["switch.eps_back"]
        self._purge_on_back = new["switch.purge_on_back"]
        if self.mpc is not None and any(k.startswith("mpc.") and k != "mpc.gamma"
                                        and k != "mpc.p_margin" for k in updates):
            self._install_mpc(new)
        self._pending.extend(events)
        return events

    def note(self, event_text: str, kind: str = "info", level: str = "INFO") -> Event:
        """Attach an external event (e.g. a preset load) to the next record."""
        ev = Event(self.k * self.dt, self.k, kind, event_text, level)  # type: ignore[arg-type]
        self._pending.append(ev)
        return ev

    @property
    def mpc_every(self) -> int:
        """Simulation steps per MPC interval (Δt_MPC / Δt)."""
        return self._mpc_every

    @property
    def t(self) -> float:
        """Time of the next sample, s."""
        return self.k * self.dt

    # ------------------------------------------------------------------ the loop
    def step(self) -> StepRecord:
        """Emit the sample at t = k·dt and advance the closed loop to t + dt."""
        if self.done:
            raise SimulationError("the simulation has finished; reset it to run again")
        t0 = time.perf_counter()
        k, dt, lv = self.k, self.dt, self._live
        t = self._times[k]
        events = self._pending
        self._pending = []
        while self._changes and self._changes[0][0] <= t + 1e-9:
            _, w_new = self._changes.pop(0)
            events.append(Event(t, k, "plant_change",
                                f"plant change: W* -> {_fmt(w_new)} (scheduled)"))
            self.params = self.params.replace({"plant.W": w_new})
            lv.w_true = tuple(map(float, w_new))

        phi, p = self.phi, self.p
        if lv.noise[0] > 0.0 or lv.noise[1] > 0.0:
            n0, n1 = self._rng.standard_normal(2)
            phi_m, p_m = phi + lv.noise[0] * n0, p + lv.noise[1] * n1
        else:
            phi_m, p_m = phi, p
        r = self._r[k]
        w = self.w

        # --- derivative estimate, residual, history stack (sample j = k − lag)
        hp, hq = self._hist_phi, self._hist_p
        hp.append(phi_m)
        hq.append(p_m)
        if self._exact:
            dhat: float | None = uncertainty(phi, p, lv.w_true)
        else:
            dhat = self.smoother.push(p_m - self._integral)
        if dhat is not None:
            phj, pj = hp[0], hq[0]
            bj = basis_tuple(phj, pj)
            resid = dot6(w, bj) - dhat
            self.supervisor.push(resid, DEG * math.hypot(phj, pj))
            if self._records:
                self.stack.offer(bj, dhat)

        # --- supervisor
        decision = self.supervisor.decide(t, self.stack.rank >= N_BASIS)
        bx = basis_tuple(phi_m, p_m)
        nu_ad = dot6(w, bx)
        ref = self.ref
        kk = lv.k
        delta_adapt = ref.accel(r) + kk[0] * (ref.phi - phi_m) + kk[1] * (ref.p - p_m) - nu_ad
        nu_fb = self._km[0] * phi_m + self._km[1] * p_m
        prediction = None
        qp_us = 0.0
        if decision == "to_mpc":
            self.supervisor.commit(decision, t)
            self.mode = MODE_MPC
            self._nu_avail = (delta_adapt + self._bump - nu_fb + nu_ad) / self._kb
            self._mpc_phase = 0
            events.append(Event(t, k, "switch_to_mpc",
                                f"switch to MPC: residual RMS {self.supervisor.rms:.4f} <= "
                                f"eps_tol {self.supervisor.settings.eps_tol:g} rad/s^2, rank "
                                f"{self.stack.rank}, sigma_min {self.stack.sigma_min:.3f}"))
        elif decision == "back":
            self.supervisor.commit(decision, t)
            self.mode = MODE_ADAPTIVE
            delta_prev = nu_fb + self._kb * self._nu_avail - nu_ad  # eq. (12)
            text = (f"switch back to adaptive: residual RMS {self.supervisor.rms:.4f} > "
                    f"eps_back {self.supervisor.settings.eps_back:g} rad/s^2")
            ref.reset(phi_m, p_m)
            delta_adapt = ref.accel(r) - nu_ad
            self._bump = delta_prev + self._bump - delta_adapt
            if self._purge_on_back:
                self.stack.purge()
                text += "; history stack purged"
            events.append(Event(t, k, "switch_back", text, "WARN"))

        if self.mode == MODE_MPC:
            delta_mpc, prediction, qp_us = self._mpc_input(t, k, phi_m, p_m, r, nu_fb, nu_ad,
                                                           events)
            if decision == "to_mpc":  # bumpless: start from the adaptive law's δ
                self._bump = delta_adapt + self._bump - delta_mpc
            delta_cmd = delta_mpc + self._bump
        else:
            delta_cmd = delta_adapt + self._bump
        delta = min(max(delta_cmd, lv.d_min), lv.d_max) if lv.saturate else delta_cmd

        stack = self.stack
        rec = StepRecord(
            k, t, phi * DEG, p * DEG, phi_m * DEG, p_m * DEG, ref.phi * DEG, ref.p * DEG,
            r * DEG, delta * DEG, delta_cmd * DEG, nu_ad * DEG, w, lv.w_true, self.mode,
            stack.rank, stack.sigma_min,
            self.supervisor.rms, qp_us, lv.d_min * DEG, lv.d_max * DEG, lv.p_max * DEG,
            stack.count, tuple(events) if events else (), prediction,
        )

        if self._learns:
            self._learn(bx, ref.phi - phi_m, ref.p - p_m)

        # --- plant, reference model, input integral
        self.phi, self.p = rk4_step(phi, p, delta, lv.w_true, dt)
        ref.step(r)
        self._integral += delta * dt
        self._bump *= lv.bump_decay
        self.k = k + 1
        if self.k >= self.n_samples:
            self.done = True
        w = self.w
        if not (abs(self.phi) <= self._phi_limit and abs(self.p) <= self._p_limit  # NaN fails
                and dot6(w, w) <= W_LIMIT * W_LIMIT):
            self.diverged = True
            self.done = True
            what = (f"weights left their bounds (|W| <= {W_LIMIT:g})"
                    if abs(self.phi) <= self._phi_limit and abs(self.p) <= self._p_limit
                    else f"state left its bounds (|phi| <= {self._phi_limit * DEG:g} deg, "
                         f"|p| <= {self._p_limit * DEG:g} deg/s)")
            rec.events = rec.events + (Event(
                t + dt, k + 1, "divergence",
                f"divergence: {what} after t = {t:.2f} s; run stopped", "ERROR"),)
        self.wall_s += time.perf_counter() - t0
        return rec

    def _mpc_input(self, t: float, k: int, phi_m: float, p_m: float, r: float, nu_fb: float,
                   nu_ad: float, events: list[Event]) -> tuple[float, Prediction | None, float]:
        """δ of eq. (12) in MPC mode: a QP every Δt_MPC, ν_avail held and clipped to (14)."""
        lv, kb = self._live, self._kb
        lo = (lv.d_min + nu_ad - nu_fb - self._bump) / kb
        hi = (lv.d_max + nu_ad - nu_fb - self._bump) / kb
        prediction = None
        qp_us = 0.0
        if self._mpc_phase == 0:
            mpc, planner = self.mpc, self._planner
            assert mpc is not None and planner is not None
            x = (phi_m, p_m)
            sol = mpc.solve(x, self._nu_avail, r, lo, hi, lv.p_plan)
            qp_us = sol.solve_us
            self.qp_solves += 1
            if sol.ok:
                self._nu_avail = float(sol.nu_plan[0])
                prediction = Prediction.deferred(planner, t, x, sol.nu_plan)
            else:
                self.qp_failures += 1
                events.append(Event(t, k, "qp_failure",
                                    f"QP failure ({sol.status}, {sol.iterations} iterations): "
                                    "holding the last feasible input", "WARN"))
        self._mpc_phase = (self._mpc_phase + 1) % self._mpc_every
        self._nu_avail = nu_avail = min(max(self._nu_avail, lo), hi)
        return nu_fb + kb * nu_avail - nu_ad, prediction, qp_us  # eq. (12), ν = δ

    def _learn(self, bx: tuple[float, ...], e_phi: float, e_p: float) -> None:
        """One explicit-Euler step of eq. (9)+(10) (adaptive) or eq. (18) (MPC).

        W(k+1) = M W(k) + c − g φ(x) with g = dt Γ_W eᵀPB in adaptive mode (0 in MPC mode);
        [M | c] from :meth:`_learning_map`, flat. The six rows are written out on floats: at
        6 × 7 this is several times cheaper than a numpy product or a loop.
        """
        lv = self._live
        key = (self.stack.version, self.mode, lv.version)
        m = self._map_rows if key == self._map_key else self._learning_map(key)
        w0, w1, w2, w3, w4, w5 = self.w
        b0, b1, b2, b3, b4, b5 = bx
        g = 0.0
        if self.mode != MODE_MPC:
            g = self.dt * lv.gamma_w * (e_phi * lv.pb[0] + e_p * lv.pb[1])
        self.w = (  # row i of [M | c] is m[7i : 7i+7]
            m[0] * w0 + m[1] * w1 + m[2] * w2 + m[3] * w3 + m[4] * w4 + m[5] * w5 + m[6] - g * b0,
            m[7] * w0 + m[8] * w1 + m[9] * w2 + m[10] * w3 + m[11] * w4 + m[12] * w5 + m[13]
            - g * b1,
            m[14] * w0 + m[15] * w1 + m[16] * w2 + m[17] * w3 + m[18] * w4 + m[19] * w5 + m[20]
            - g * b2,
            m[21] * w0 + m[22] * w1 + m[23] * w2 + m[24] * w3 + m[25] * w4 + m[26] * w5 + m[27]
            - g * b3,
            m[28] * w0 + m[29] * w1 + m[30] * w2 + m[31] * w3 + m[32] * w4 + m[33] * w5 + m[34]
            - g * b4,
            m[35] * w0 + m[36] * w1 + m[37] * w2 + m[38] * w3 + m[39] * w4 + m[40] * w5 + m[41]
            - g * b5,
        )

    def _learning_map(self, key: tuple[int, int, int]) -> tuple[float, ...]:
        """[M | c] of :meth:`_learn` row by row (42 floats), rebuilt when ``key`` (the stack's,
        the mode's and the live gains' versions) changes.

        Adaptive mode (eq. 10 with σ-modification until full rank):
        M = I − dt Γ_Wb/p Σ z_j z_jᵀ − dt Γ_W κ I, c = dt Γ_Wb/p Σ z_j Δ̂_j.
        MPC mode (Lemma 1, eq. 18 with 1/p): M = I − dt Γ/p Σ z_j z_jᵀ, c = dt Γ/p Σ z_j Δ̂_j.
        """
        stack, lv = self.stack, self._live
        dt, p = self.dt, stack.count
        mat = np.zeros((N_BASIS, N_BASIS + 1))
        mat[:, :N_BASIS] = np.eye(N_BASIS)
        gain = lv.gamma_mpc if self.mode == MODE_MPC else lv.gamma_wb
        if self.controller in _USES_STACK and p:
            mat[:, :N_BASIS] -= (dt * gain / p) * stack.gram
            mat[:, N_BASIS] = (dt * gain / p) * stack.zd
        if self.mode != MODE_MPC and not stack.full_rank:
            mat[:, :N_BASIS] -= (dt * lv.gamma_w * lv.kappa) * np.eye(N_BASIS)
        self._map_rows = rows = tuple(mat.ravel().tolist())
        self._map_key = key
        return rows


class _Planner:
    """The :class:`~clmpc_app.records.Planner` of one :class:`IncrementalMPC`: its plans
    in record units (deg)."""

    def __init__(self, mpc: IncrementalMPC) -> None:
        self.mpc = mpc

    def plans(self, t: np.ndarray, x: np.ndarray, nu_plan: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        mpc = self.mpc
        pred = mpc.predict_plan(x, nu_plan, DEG)
        return t[:, None] + mpc.t_ahead, pred[..., 0], pred[..., 1], nu_plan * DEG


def _fmt(value: Any) -> str:
    if isinstance(value, tuple):
        return "[" + ", ".join(_fmt(v) for v in value) + "]"
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


@dataclass(slots=True)
class RunResult:
    """A finished run: its parameters, columns, events and timing."""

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
        return self.trace.columns()


def run(params: Params, on_record: Callable[[StepRecord], None] | None = None,
        progress: Callable[[int, int], None] | None = None,
        stop_on_interrupt: bool = False) -> RunResult:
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
    """
    sim = Simulation(params)
    trace = Trace()
    qp_us: list[float] = []
    every = max(1, sim.n_samples // 100)
    interrupted = False
    try:
        while not sim.done:
            rec = sim.step()
            trace.append(rec)
            if rec.qp_us > 0.0:
                qp_us.append(rec.qp_us)
            if on_record is not None:
                on_record(rec)
            if progress is not None and rec.step % every == 0:
                progress(rec.step + 1, sim.n_samples)
    except KeyboardInterrupt:
        if not stop_on_interrupt:
            raise
        interrupted = True
    if progress is not None and not interrupted:
        progress(sim.n_samples if not sim.diverged else sim.k, sim.n_samples)
    return RunResult(sim.params, trace, sim.diverged, sim.wall_s, sim.qp_solves,
                     sim.qp_failures, qp_us, interrupted)
