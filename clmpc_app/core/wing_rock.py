"""The three shipped wing-rock models, each a :class:`~.plant_model.PlantModel`.

=========================  ===========================================  =====================
name                       basis φ(x)                                   source
=========================  ===========================================  =====================
``wing_rock_chowdhary``    [1, φ, p, |φ|p, |p|p, φ³]                    the paper, eq. (39)
``wing_rock_elzebda``      [x₁, x₂, |x₁|x₂, |x₂|x₂, x₁³]                Elzebda et al. 1989
``wing_rock_tarn_hsu``     [x₁, x₂, x₁²x₂, x₁x₂², x₁³]                  Tarn & Hsu 1993
=========================  ===========================================  =====================

All three are ẋ₁ = x₂ (roll angle, rad), ẋ₂ = δ + W*ᵀφ(x) (roll rate); docs/plants.md gives
the sources, the units and what the presets of each do.
"""

from __future__ import annotations

import math

from .plant import basis_dp, basis_tuple, input_gain, rk4_step, uncertainty
from .plant_model import PlantModel, StateInfo

#: The paper's true weights W* on [1, φ, p, |φ|p, |p|p, φ³] (sec. 5, radian units).
PAPER_W = (0.8, 6.2314, 2.1918, -0.6245, 0.0095, 0.0214)

#: Elzebda, Nayfeh and Mook's weights at 25° angle of attack, nondimensional time and state.
ELZEBDA_W = (-18.59521e-3, 15.162375e-3, -62.45153e-3, 9.54708e-3, 21.45291e-3)

#: Tarn and Hsu's aerodynamic coefficients a₁ … a₅ and the constants C₁, C₂.
TARN_HSU_A = (-0.05686, 0.03254, 0.07334, -0.35970, 1.46810)
TARN_HSU_C = (0.354, 0.001)

#: ±1.75 rad/τ², Tarn and Hsu's input limit, in deg/τ².
LIMIT_1_75 = 1.75 * 180.0 / math.pi

#: The states in nondimensional time τ (x₂ = dφ/dτ).
_NONDIM_STATES = (
    StateInfo("phi", "φ", "roll angle", "deg", "rad"),
    StateInfo("p", "φ′", "roll rate dφ/dτ", "deg/τ", "rad/τ"),
)


def tarn_hsu_weights(a: tuple[float, float, float, float, float] = TARN_HSU_A,
                     c: tuple[float, float] = TARN_HSU_C) -> tuple[float, ...]:
    """W* on [x₁, x₂, x₁²x₂, x₁x₂², x₁³] from Tarn and Hsu's a₁ … a₅, C₁, C₂.

    Their model is ẍ = −ω²x₁ + μ₁x₂ + μ₂x₁²x₂ + b₂x₁x₂² + b₁x₁³ + u with ω² = −C₁a₁,
    μ₁ = C₁a₂ − C₂, b₁ = C₁a₃, μ₂ = C₁a₄, b₂ = C₁a₅, so W* = [−ω², μ₁, μ₂, b₂, b₁].
    """
    a1, a2, a3, a4, a5 = a
    c1, c2 = c
    omega2, mu1, b1, mu2, b2 = -c1 * a1, c1 * a2 - c2, c1 * a3, c1 * a4, c1 * a5
    return (-omega2, mu1, mu2, b2, b1)


class WingRockChowdhary(PlantModel):
    """The paper's wing rock (eqs. 38–39): φ̇ = p, ṗ = δ + W*ᵀφ(x) on [1, φ, p, |φ|p, |p|p, φ³].

    Source: G. Chowdhary, M. Mühlegg, J. P. How, F. Holzapfel, *Concurrent Learning Adaptive
    Model Predictive Control*, sec. 5 (W* of the paper; Monahemi and Krstić's model with a
    trim term W*₀). Time in s, φ rad, p rad/s; the 3D view rolls the fighter by φ. The
    per-sample work uses the written-out float kernels of :mod:`.plant`.
    """

    name = "wing_rock_chowdhary"
    title = "the paper's wing rock (eq. 39), W* of sec. 5"
    source = ("Chowdhary, Mühlegg, How, Holzapfel, Concurrent Learning Adaptive Model "
              "Predictive Control, sec. 5, eqs. (38)-(39)")
    terms = ("1", "φ", "p", "|φ|p", "|p|p", "φ³")
    w_true = PAPER_W
    delta_limits = (-600.0, 600.0)
    rate_bound = 80.0

    basis = staticmethod(basis_tuple)          # type: ignore[assignment]
    basis_dx2 = staticmethod(basis_dp)         # type: ignore[assignment]
    rk4_step = staticmethod(rk4_step)          # type: ignore[assignment]
    input_gain = staticmethod(input_gain)      # type: ignore[assignment]
    uncertainty = staticmethod(uncertainty)    # type: ignore[assignment]


class WingRockElzebda(PlantModel):
    """Elzebda, Nayfeh and Mook's analytical wing-rock model of an 80° delta wing at 25°
    angle of attack: ẍ₁ = δ + W*ᵀ[x₁, x₂, |x₁|x₂, |x₂|x₂, x₁³], nondimensional time τ.

    Source: J. M. Elzebda, A. H. Nayfeh, D. T. Mook, "Development of an analytical model of
    wing rock for slender delta wings", J. Aircraft 26(8), 1989. W* =
    10⁻³·[−18.59521, 15.162375, −62.45153, 9.54708, 21.45291] (nondimensional); the default
    input limit ±1.75 is Tarn and Hsu's value (rad/τ² = ±100.27 deg/τ²). Cho et al.
    (IEEE TAC 63(3), 2018) use 1000× these weights: the preset
    ``wing_rock_elzebda_cho`` does.
    """

    name = "wing_rock_elzebda"
    title = "Elzebda, Nayfeh & Mook 1989, 25° angle of attack (nondimensional time)"
    source = ("J. M. Elzebda, A. H. Nayfeh, D. T. Mook, Development of an analytical model of "
              "wing rock for slender delta wings, J. Aircraft 26(8), 1989")
    time_unit = "τ"
    states = _NONDIM_STATES
    terms = ("φ", "φ′", "|φ|φ′", "|φ′|φ′", "φ³")
    w_true = ELZEBDA_W
    delta_limits = (-LIMIT_1_75, LIMIT_1_75)   # ±1.75 rad/τ² (Tarn and Hsu)
    rate_bound = 40.0

    def basis(self, x1: float, x2: float) -> tuple[float, ...]:
        return x1, x2, abs(x1) * x2, abs(x2) * x2, x1 * x1 * x1

    def basis_dx2(self, x1: float, x2: float) -> tuple[float, ...]:
        return 0.0, 1.0, abs(x1), 2.0 * abs(x2), 0.0


class WingRockTarnHsu(PlantModel):
    """Tarn and Hsu's wing-rock model: ẍ₁ = δ + W*ᵀ[x₁, x₂, x₁²x₂, x₁x₂², x₁³], nondimensional
    time τ, with W* from a₁ … a₅ and C₁, C₂ (:func:`tarn_hsu_weights`).

    Source: J.-H. Tarn, F.-Y. Hsu, "Fuzzy control of wing rock for slender delta wings",
    Proc. American Control Conference, 1993: a₁ … a₅ = −0.05686, 0.03254, 0.07334, −0.35970,
    1.46810, C₁ = 0.354, C₂ = 0.001, input limit ±1.75.
    """

    name = "wing_rock_tarn_hsu"
    title = "Tarn & Hsu 1993, coefficients from a1..a5, C1, C2 (nondimensional time)"
    source = ("J.-H. Tarn, F.-Y. Hsu, Fuzzy control of wing rock for slender delta wings, "
              "Proc. American Control Conference, 1993")
    time_unit = "τ"
    states = _NONDIM_STATES
    terms = ("φ", "φ′", "φ²φ′", "φφ′²", "φ³")
    w_true = tarn_hsu_weights()
    delta_limits = (-LIMIT_1_75, LIMIT_1_75)   # ±1.75 rad/τ²
    rate_bound = 40.0

    def basis(self, x1: float, x2: float) -> tuple[float, ...]:
        return x1, x2, x1 * x1 * x2, x1 * x2 * x2, x1 * x1 * x1

    def basis_dx2(self, x1: float, x2: float) -> tuple[float, ...]:
        return 0.0, 1.0, x1 * x1, 2.0 * x1 * x2, 0.0


#: The shipped models by name; the first is the default of ``plant.model``.
SHIPPED: dict[str, PlantModel] = {
    m.name: m for m in (WingRockChowdhary(), WingRockElzebda(), WingRockTarnHsu())
}
DEFAULT_PLANT = WingRockChowdhary.name
