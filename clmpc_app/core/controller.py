"""The controller block of Fig. 1: reference model, supervisor, the two control laws, the
adaptive element and the bumpless transfer between the laws.

Per sample the closed loop calls :meth:`Controller.command` with the measurement; it

1. asks the supervisor (eq. 11, switch back) for a mode change and applies it with a bumpless
   transfer (a decaying offset on δ, so that δ is continuous at the switch); after
   ``switch.qp_fallback`` failed QPs in a row it switches back to the adaptive law itself;
2. computes δ_cmd by the adaptive law of eq. (6), δ = ν_rm + K e − ν_ad, or by the MPC law of
   eq. (12), δ = ν_fb + K_B ν_avail − ν_ad, with ν_avail from a QP every Δt_MPC, held in
   between and clipped every step to the input bounds of eq. (14).

After the record, :meth:`Controller.learn` takes one step of the adaptive law (eqs. 9, 10 or
18) and :meth:`Controller.advance` moves the reference model and the transfer offset on.
Internal units: rad, rad/s, rad/s².
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from .adaptive_law import AdaptiveGains, AdaptiveLaw
from .history_stack import HistoryStack
from .mpc import IncrementalMPC, MPCSettings
from .params import Params
from .plant import dot_kernel
from .records import MODE_ADAPTIVE, MODE_MPC, Event, Prediction
from .reference_model import ReferenceModel, ReferenceModelSettings
from .supervisor import Decision, Supervisor, SwitchSettings

DEG = 180.0 / math.pi
RAD = math.pi / 180.0


@dataclass(frozen=True, slots=True)
class ControlSettings:
    """Gains and limits of the two control laws, in internal units.

    Attributes
    ----------
    k
        K of eq. (6), ν_pd = K e (1/s², 1/s).
    km, kb
        K_M and K_B of eq. (12).
    p_max
        Roll-rate bound, rad/s; the MPC plans against ``p_plan`` = (1 − back-off) p_max.
    d_min, d_max
        Actuator limits on δ, rad/s² (eq. 14, and the saturation when ``saturate``).
    saturate
        Clip δ_cmd to its limits before it reaches the plant.
    bump_decay
        Per-step factor of the bumpless-transfer offset, exp(−Δt/τ) (0: no transfer).
    purge_on_back
        Empty the history stack when switching back to adaptive control.
    qp_fallback
        Switch back to adaptive control after this many failed QPs in a row (0: never).
    """

    k: tuple[float, float]
    km: tuple[float, float]
    kb: float
    p_max: float
    p_plan: float
    d_min: float
    d_max: float
    saturate: bool
    bump_decay: float
    purge_on_back: bool
    qp_fallback: int

    @classmethod
    def from_params(cls, params: Params) -> ControlSettings:
        k0, k1 = params["adaptive.K"]
        km0, km1 = params["mpc.K_M"]
        p_max = params["limits.p_max"] * RAD
        tau = params["switch.bumpless_tau"]
        return cls(k=(float(k0), float(k1)), km=(float(km0), float(km1)),
                   kb=float(params["mpc.K_B"]), p_max=p_max,
                   p_plan=p_max * (1.0 - params["mpc.p_margin"]),
                   d_min=params["limits.delta_min"] * RAD,
                   d_max=params["limits.delta_max"] * RAD, saturate=params["limits.saturate"],
                   bump_decay=math.exp(-params["sim.dt"] / tau) if tau > 0 else 0.0,
                   purge_on_back=params["switch.purge_on_back"],
                   qp_fallback=int(params["switch.qp_fallback"]))

    def actuate(self, delta_cmd: float) -> float:
        """The δ that reaches the plant: δ_cmd, saturated if ``saturate``."""
        if self.saturate:
            return min(max(delta_cmd, self.d_min), self.d_max)
        return delta_cmd


class MPCPlanner:
    """The :class:`~clmpc_app.core.records.Planner` of one :class:`IncrementalMPC`: its plans
    in record units (deg)."""

    def __init__(self, mpc: IncrementalMPC) -> None:
        self.mpc = mpc

    def plans(self, t: np.ndarray, x: np.ndarray, nu_plan: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        mpc = self.mpc
        pred = mpc.predict_plan(x, nu_plan, DEG)
        return t[:, None] + mpc.t_ahead, pred[..., 0], pred[..., 1], nu_plan * DEG


class Controller:
    """CL-MRAC with the switch to MPC (``clmpc``), or one of the comparison controllers.

    Parameters
    ----------
    params
        Validated parameters; ``controller`` picks the kind: ``clmpc`` (both laws and the
        supervisor), ``clmrac`` (eq. 6 with eqs. 9 + 10), ``mrac`` (eq. 6 with eq. 9 alone) or
        ``baseline`` (eq. 6 with W(0) fixed).
    stack
        The history stack the closed loop records into (purged on a switch back).
    x0
        Initial state, rad and rad/s (the reference model starts there).

    Attributes
    ----------
    w
        Weight estimate W (m floats, native units; m is the plant's basis length).
    mode
        ``MODE_ADAPTIVE`` or ``MODE_MPC``.
    mpc
        The MPC (``clmpc`` only), else None.
    qp_solves, qp_failures
        QPs solved and failed so far.
    """

    def __init__(self, params: Params, stack: HistoryStack, x0: tuple[float, float]) -> None:
        self.kind: str = params["controller"]
        self.dt = dt = params["sim.dt"]
        self.settings = ControlSettings.from_params(params)
        rm = ReferenceModelSettings.from_params(params)
        self.ref = ReferenceModel(rm.wn, rm.zeta, dt)
        self.ref.reset(*x0)
        self.supervisor = Supervisor(int(round(params["switch.window"] / dt)),
                                     SwitchSettings.from_params(params))
        self.law = AdaptiveLaw(AdaptiveGains.from_params(params))
        self.learns = self.kind != "baseline"
        self.stack = stack
        model = params.plant
        self.m = m = model.m
        self._basis = model.basis
        self._dot = dot_kernel(m)
        self.w: tuple[float, ...] = tuple(map(float, params["adaptive.w0"]))
        self.mode = MODE_ADAPTIVE
        self.mpc_every = int(round(params["mpc.dt"] / dt))
        self.mpc: IncrementalMPC | None = None
        self._planner: MPCPlanner | None = None
        if self.kind == "clmpc":
            self.install_mpc(MPCSettings.from_params(params))
        self.qp_solves = 0
        self.qp_failures = 0
        self._failed_in_row = 0   # QP failures since the last solved QP or switch
        self._nu_avail = 0.0
        self._mpc_phase = 0
        self._bump = 0.0          # decaying offset added to δ after a switch, rad/s²
        self._bx: tuple[float, ...] = (0.0,) * m
        self._e = (0.0, 0.0)

    # ------------------------------------------------------------------ configuration
    def install_mpc(self, settings: MPCSettings) -> None:
        """Build the MPC (one OSQP setup) on the ideal system (17) and its planner."""
        km, kb = self.settings.km, self.settings.kb
        a_m = np.array([[0.0, 1.0], [km[0], km[1]]])
        b_m = np.array([[0.0], [kb]])
        self.mpc = IncrementalMPC(a_m, b_m, settings)
        self._planner = MPCPlanner(self.mpc)

    def retune(self, params: Params, blocks: frozenset[str]) -> None:
        """Adopt the live values of ``params`` for the named ``blocks`` (see
        :data:`~clmpc_app.core.params.BLOCKS`)."""
        if "control" in blocks:
            self.settings = ControlSettings.from_params(params)
        if "reference_model" in blocks:
            self.ref.retune(ReferenceModelSettings.from_params(params))
        if "supervisor" in blocks:
            self.supervisor.settings = SwitchSettings.from_params(params)
        if "adaptive_law" in blocks:
            self.law.retune(AdaptiveGains.from_params(params))
        if "mpc" in blocks and self.mpc is not None:
            self.install_mpc(MPCSettings.from_params(params))

    # ------------------------------------------------------------------ per sample
    def command(self, t: float, k: int, phi_m: float, p_m: float, r: float,
                events: list[Event]) -> tuple[float, float, Prediction | None, float]:
        """δ_cmd for the measurement (φ̃, p̃) and command ``r`` at sample ``k``, time ``t``.

        Returns
        -------
        tuple
            (δ_cmd rad/s², ν_ad rad/s², the MPC's plan or None, QP time µs or 0); switch
            and QP-failure events are appended to ``events``.
        """
        s, ref = self.settings, self.ref
        decision: Decision | Literal["fallback"] = self.supervisor.decide(
            t, self.stack.rank >= self.m)
        if self.mode == MODE_MPC and 0 < s.qp_fallback <= self._failed_in_row:
            decision = "fallback"  # the QP failed n_QP times in a row: back to the law
        self._bx = bx = self._basis(phi_m, p_m)
        nu_ad = self._dot(self.w, bx)
        k0, k1 = s.k
        delta_adapt = ref.accel(r) + k0 * (ref.phi - phi_m) + k1 * (ref.p - p_m) - nu_ad
        nu_fb = s.km[0] * phi_m + s.km[1] * p_m
        if decision is not None:
            delta_adapt = self._switch(decision, t, k, phi_m, p_m, r, delta_adapt, nu_fb,
                                       nu_ad, events)
        prediction = None
        qp_us = 0.0
        if self.mode == MODE_MPC:
            delta_mpc, prediction, qp_us = self._mpc_input(t, k, phi_m, p_m, r, nu_fb, nu_ad,
                                                           events)
            if decision == "to_mpc":  # bumpless: start from the adaptive law's δ
                self._bump = delta_adapt + self._bump - delta_mpc
            delta_cmd = delta_mpc + self._bump
        else:
            delta_cmd = delta_adapt + self._bump
        self._e = (ref.phi - phi_m, ref.p - p_m)
        return delta_cmd, nu_ad, prediction, qp_us

    def _switch(self, decision: Decision | Literal["fallback"], t: float, k: int,
                phi_m: float, p_m: float, r: float, delta_adapt: float, nu_fb: float,
                nu_ad: float, events: list[Event]) -> float:
        """Apply the supervisor's ``decision`` or the QP-failure ``"fallback"`` (a switch
        back that keeps the stack: the model is not in doubt); return the adaptive law's δ
        afterwards."""
        sup, stack, s = self.supervisor, self.stack, self.settings
        sup.commit("back" if decision == "fallback" else decision, t)
        failed, self._failed_in_row = self._failed_in_row, 0
        if decision == "to_mpc":
            self.mode = MODE_MPC
            self._nu_avail = (delta_adapt + self._bump - nu_fb + nu_ad) / s.kb
            self._mpc_phase = 0
            events.append(Event(t, k, "switch_to_mpc",
                                f"switch to MPC: residual RMS {sup.rms:.4f} <= "
                                f"eps_tol {sup.settings.eps_tol:g} rad/s^2, rank "
                                f"{stack.rank}, sigma_min {stack.sigma_min:.3f}"))
            return delta_adapt
        self.mode = MODE_ADAPTIVE
        delta_prev = nu_fb + s.kb * self._nu_avail - nu_ad  # eq. (12)
        if decision == "fallback":
            text = (f"switch back to adaptive: {failed} QP failures in a row; "
                    "history stack kept")
        else:
            text = (f"switch back to adaptive: residual RMS {sup.rms:.4f} > "
                    f"eps_back {sup.settings.eps_back:g} rad/s^2")
        self.ref.reset(phi_m, p_m)
        delta_adapt = self.ref.accel(r) - nu_ad
        self._bump = delta_prev + self._bump - delta_adapt
        if s.purge_on_back and decision == "back":
            stack.purge()
            text += "; history stack purged"
        events.append(Event(t, k, "switch_back", text, "WARN"))
        return delta_adapt

    def _mpc_input(self, t: float, k: int, phi_m: float, p_m: float, r: float, nu_fb: float,
                   nu_ad: float, events: list[Event]) -> tuple[float, Prediction | None, float]:
        """δ of eq. (12) in MPC mode: a QP every Δt_MPC, ν_avail held and clipped to (14).

        The plan of a solve carries the solve's slack, the eq. (14) bounds [lo, hi] it used
        (which include the bumpless-transfer offset) and the planning bound p_plan, in deg.
        """
        s = self.settings
        kb = s.kb
        lo = (s.d_min + nu_ad - nu_fb - self._bump) / kb
        hi = (s.d_max + nu_ad - nu_fb - self._bump) / kb
        prediction = None
        qp_us = 0.0
        if self._mpc_phase == 0:
            mpc, planner = self.mpc, self._planner
            assert mpc is not None and planner is not None
            x = (phi_m, p_m)
            sol = mpc.solve(x, self._nu_avail, r, lo, hi, s.p_plan)
            qp_us = sol.solve_us
            self.qp_solves += 1
            if sol.ok:
                self._failed_in_row = 0
                self._nu_avail = float(sol.nu_plan[0])
                prediction = Prediction.deferred(planner, t, x, sol.nu_plan,
                                                 sol.slack * DEG, lo * DEG, hi * DEG,
                                                 s.p_plan * DEG, qp_us)
            else:
                self.qp_failures += 1
                self._failed_in_row += 1
                events.append(Event(t, k, "qp_failure",
                                    f"QP failure ({sol.status} after a cold retry, "
                                    f"{sol.iterations} iterations): holding the last feasible "
                                    "input", "WARN"))
        self._mpc_phase = (self._mpc_phase + 1) % self.mpc_every
        self._nu_avail = nu_avail = min(max(self._nu_avail, lo), hi)
        return nu_fb + kb * nu_avail - nu_ad, prediction, qp_us  # eq. (12), ν = δ

    def learn(self) -> None:
        """One explicit-Euler step of the adaptive law on the sample of the last
        :meth:`command` (current-state term in adaptive mode, stored data in both)."""
        if self.learns:
            e_phi, e_p = self._e
            self.w = self.law.step(self.w, self._bx, e_phi, e_p, self.stack,
                                   self.mode == MODE_MPC)

    def advance(self, r: float) -> None:
        """Move the reference model one step (r held) and decay the transfer offset."""
        self.ref.step(r)
        self._bump *= self.settings.bump_decay
