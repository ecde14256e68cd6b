"""The plant block of Fig. 1: the simulated plant with its sensors, and the float kernels.

:class:`Plant` holds the state x = (x₁, x₂) of any :class:`~.plant_model.PlantModel`
(ẋ₁ = x₂, ẋ₂ = δ + W*ᵀφ(x), the form of eqs. 38–39), integrates it with RK4 and measures it
with white noise. :class:`PlantSettings` is the live part (W*, noise).

The kernels below are the paper's wing rock (eq. 39, basis [1, φ, p, |φ|p, |p|p, φ³]) and the
products of its m = 6 weights written out on Python floats: the plant has two states, and
scalar arithmetic is several times faster than numpy for vectors this short. The shipped
``wing_rock_chowdhary`` model uses them (:mod:`.wing_rock`), and :func:`dot_kernel` gives the
other blocks the written-out product when m is six; any other m takes the generic loops, which
the tests check against these.

All quantities are internal: x₁ rad, x₂ rad per time unit, δ rad per time unit².
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .plant_model import PlantModel, dot

#: The basis length whose products are written out (the paper's wing rock).
UNROLLED_M = 6


def basis_tuple(phi: float, p: float) -> tuple[float, float, float, float, float, float]:
    """Uncertainty basis φ(x) = [1, φ, p, |φ|p, |p|p, φ³] of eq. (39), as six floats.

    Parameters
    ----------
    phi
        Roll angle, rad.
    p
        Roll rate, rad/s.
    """
    return 1.0, phi, p, abs(phi) * p, abs(p) * p, phi * phi * phi


def basis_dp(phi: float, p: float) -> tuple[float, float, float, float, float, float]:
    """∂φ(x)/∂p of the basis of eq. (39): [0, 0, 1, |φ|, 2|p|, 0]."""
    return 0.0, 0.0, 1.0, abs(phi), 2.0 * abs(p), 0.0


def dot6(w: Sequence[float], b: Sequence[float]) -> float:
    """wᵀb for two 6-sequences of floats."""
    w0, w1, w2, w3, w4, w5 = w
    b0, b1, b2, b3, b4, b5 = b
    return w0 * b0 + w1 * b1 + w2 * b2 + w3 * b3 + w4 * b4 + w5 * b5


def dot_kernel(m: int) -> Callable[[Sequence[float], Sequence[float]], float]:
    """The product wᵀb for basis length ``m``: written out for m = 6, else a loop."""
    return dot6 if m == UNROLLED_M else dot


def uncertainty(phi: float, p: float, w: Sequence[float]) -> float:
    """Modelling error Δ(x) = W*ᵀφ(x) of eq. (39), rad/s²."""
    return (w[0] + w[1] * phi + w[2] * p + w[3] * abs(phi) * p + w[4] * abs(p) * p
            + w[5] * phi * phi * phi)


def input_gain(w: Sequence[float], phi: float, p: float) -> float:
    """β̂ = ∂(Wᵀφ)/∂p = W₂ + W₃|φ| + 2W₄|p| of the basis of eq. (39)."""
    return w[2] + w[3] * abs(phi) + 2.0 * w[4] * abs(p)


def rk4_step(phi: float, p: float, delta: float, w: Sequence[float], dt: float
             ) -> tuple[float, float]:
    """Advance the wing-rock plant by ``dt`` seconds with classic RK4, δ held over the step.

    The four evaluations of ṗ = δ + Δ(x) are written out on floats (this runs every sample,
    and a function call per evaluation would double its cost): ṗ = δ + Δ(x) of eq. (38)
    with Δ from :func:`uncertainty`; the tests check it against a generic RK4 of that
    right-hand side.
    """
    w0, w1, w2, w3, w4, w5 = w
    c = delta + w0
    h = 0.5 * dt
    f, q = phi, p
    k1 = c + w1 * f + w2 * q + w3 * abs(f) * q + w4 * abs(q) * q + w5 * f * f * f
    f, q2 = phi + h * p, p + h * k1
    k2 = c + w1 * f + w2 * q2 + w3 * abs(f) * q2 + w4 * abs(q2) * q2 + w5 * f * f * f
    f, q3 = phi + h * q2, p + h * k2
    k3 = c + w1 * f + w2 * q3 + w3 * abs(f) * q3 + w4 * abs(q3) * q3 + w5 * f * f * f
    f, q4 = phi + dt * q3, p + dt * k3
    k4 = c + w1 * f + w2 * q4 + w3 * abs(f) * q4 + w4 * abs(q4) * q4 + w5 * f * f * f
    s = dt / 6.0
    return (phi + s * (p + 2.0 * q2 + 2.0 * q3 + q4),
            p + s * (k1 + 2.0 * k2 + 2.0 * k3 + k4))


RAD = math.pi / 180.0


@dataclass(frozen=True, slots=True)
class PlantSettings:
    """The true plant and its sensors, in internal units (live-tunable).

    Attributes
    ----------
    w_true
        True weights W* (m floats, native units).
    noise
        Standard deviation of the white measurement noise on (x₁, x₂), rad and rad per time
        unit.
    """

    w_true: tuple[float, ...]
    noise: tuple[float, float]

    @classmethod
    def from_params(cls, params: Mapping[str, Any]) -> PlantSettings:
        n = params["plant.noise"]
        # Python floats throughout: one numpy scalar here would slow every later operation
        return cls(w_true=tuple(map(float, params["plant.W"])),
                   noise=(n[0] * RAD, n[1] * RAD))


class Plant:
    """The simulated plant ẋ₁ = x₂, ẋ₂ = δ + W*ᵀφ(x) of a model, with its sensors.

    The state keeps the wing rock's names: ``phi`` is x₁ (rad), ``p`` is x₂ (rad per time
    unit).

    Parameters
    ----------
    settings
        True weights and measurement noise.
    x0
        Initial (x₁, x₂), rad and rad per time unit.
    seed
        Seed of the measurement-noise generator.
    changes
        Scheduled true-plant changes (t s, W*), sorted by time; already validated.
    model
        The plant model (its basis and integrator); None: the paper's wing rock.
    """

    def __init__(self, settings: PlantSettings, x0: tuple[float, float], seed: int,
                 changes: Sequence[tuple[float, tuple[float, ...]]] = (),
                 model: PlantModel | None = None) -> None:
        self.settings = settings
        self.phi, self.p = x0
        self._rng = np.random.default_rng(seed)
        self._changes = list(changes)
        self._next = 0
        self._rk4: Callable[[float, float, float, Sequence[float], float],
                            tuple[float, float]] = (rk4_step if model is None
                                                    else model.rk4_step)

    def due_changes(self, t: float) -> list[tuple[float, ...]]:
        """The scheduled W* that take effect at or before ``t`` (s) and were not applied yet.

        The caller applies them (the last one wins) with :meth:`set_true_weights`.
        """
        changes, i = self._changes, self._next
        if i >= len(changes) or changes[i][0] > t + 1e-9:
            return []
        due = []
        while i < len(changes) and changes[i][0] <= t + 1e-9:
            due.append(changes[i][1])
            i += 1
        self._next = i
        return due

    def set_true_weights(self, w: Sequence[float]) -> None:
        """Change W* (a plant change)."""
        self.settings = PlantSettings(tuple(map(float, w)), self.settings.noise)

    def measure(self) -> tuple[float, float]:
        """(x̃₁, x̃₂) = x + white noise, rad and rad per time unit."""
        nphi, np_ = self.settings.noise
        if nphi > 0.0 or np_ > 0.0:
            n0, n1 = self._rng.standard_normal(2)
            return self.phi + nphi * n0, self.p + np_ * n1
        return self.phi, self.p

    def advance(self, delta: float, dt: float) -> None:
        """Integrate ``dt`` seconds (RK4) with the applied input ``delta`` held."""
        self.phi, self.p = self._rk4(self.phi, self.p, delta, self.settings.w_true, dt)


#: The name this block had while it simulated only the wing rock.
WingRockPlant = Plant
