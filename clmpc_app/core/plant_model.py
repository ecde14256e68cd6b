"""The plant interface: what the architecture of Fig. 1 needs to know about a plant.

The paper's CL-MPC needs a second-order plant with matched uncertainty,

    ẋ₁ = x₂,   ẋ₂ = δ + Δ(x),   Δ(x) = W*ᵀφ(x)   (the form of eqs. 38–39),

on a known regressor basis φ(x) of any length m. A :class:`PlantModel` declares that basis
(with its term names for labels, recordings, exports and figures), the true weights W* (their
default and names), the state names and units, the defaults of the input limits, the rate bound
and the initial state, and an optional 3D model with the mapping from state to pose.

Units: internally x₁ is an angle in rad and x₂ its rate in rad per time unit; every consumer
shows them ×180/π (deg, deg per time unit), as it does for the wing rock. δ is in rad per time
unit², W* in the native units of its basis. The time unit is the simulator's second; a plant in
nondimensional time says so in :attr:`PlantModel.time_unit`.

This module imports nothing else of the core (the parameter spec reads it).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import ClassVar

#: Relative step of the central differences of :meth:`PlantModel.basis_dx2`.
FD_STEP = 1e-6


class PlantError(ValueError):
    """A plant (shipped or a plugin) cannot be used; the message is one readable line."""


@dataclass(frozen=True, slots=True)
class StateInfo:
    """One of the two states, as shown to the user.

    Attributes
    ----------
    name
        Identifier used in export columns and recordings (``"phi"``, ``"p"``): the record
        fields keep the wing-rock names, so this is for labels only.
    symbol
        Symbol shown in plots and controls (``"φ"``).
    label
        Words for an axis (``"roll angle"``).
    unit
        Display unit (``"deg"``, ``"deg/s"``): the internal value ×180/π.
    internal_unit
        Internal unit (``"rad"``, ``"rad/s"``).
    """

    name: str
    symbol: str
    label: str
    unit: str
    internal_unit: str


@dataclass(frozen=True, slots=True)
class Model3D:
    """How the 3D views show the plant: a mesh rotated about one axis by x₁.

    Attributes
    ----------
    mesh
        File name of an OBJ mesh in the package's ``static/`` folder.
    axis
        Unit rotation axis in the view's FLU frame (x forward, y left, z up); the pose at x is
        the rotation by x₁ about it (the wing rock: roll about x).
    title
        What the mesh is (``"delta-wing fighter"``).
    """

    mesh: str = "fighter.obj"
    axis: tuple[float, float, float] = (1.0, 0.0, 0.0)
    title: str = "delta-wing fighter"

    def quaternion(self, x1: float) -> tuple[float, float, float, float]:
        """The pose at angle ``x1`` (rad) as a unit quaternion (x, y, z, w)."""
        s = math.sin(0.5 * x1)
        ax, ay, az = self.axis
        return (ax * s, ay * s, az * s, math.cos(0.5 * x1))


class PlantModel:
    """A second-order plant with matched uncertainty Δ(x) = W*ᵀφ(x): the interface.

    A subclass sets the class attributes and implements :meth:`basis`; everything else has a
    generic default. The instances are stateless (the simulated state lives in
    :class:`~clmpc_app.core.plant.Plant`), so one instance serves every run.

    Attributes
    ----------
    name
        Registry name (``"wing_rock_chowdhary"``), or ``"file.py:Class"`` for a plugin.
    title
        One line for ``clmpc plants``.
    source
        The citation of the model.
    time_unit
        The unit of the simulator's time for this plant (``"s"``, or ``"τ"`` nondimensional).
    states
        (x₁, x₂): x₁ an angle, x₂ its rate.
    terms
        Names of the m basis elements φ_i(x), e.g. ``"|φ|p"``.
    w_true
        Default true weights W* (m floats, native units).
    delta_limits
        Default actuator limits (δ_min, δ_max), deg per time unit².
    rate_bound
        Default bound on x₂ enforced by the MPC (``limits.p_max``), deg per time unit.
    x0
        Default initial state, (deg, deg per time unit).
    model3d
        The 3D model and pose, or None (the 3D views then show none).
    """

    name: ClassVar[str] = ""
    title: ClassVar[str] = ""
    source: ClassVar[str] = ""
    time_unit: ClassVar[str] = "s"
    states: ClassVar[tuple[StateInfo, StateInfo]] = (
        StateInfo("phi", "φ", "roll angle", "deg", "rad"),
        StateInfo("p", "p", "roll rate", "deg/s", "rad/s"),
    )
    terms: ClassVar[tuple[str, ...]] = ()
    w_true: ClassVar[tuple[float, ...]] = ()
    delta_limits: ClassVar[tuple[float, float]] = (-600.0, 600.0)
    rate_bound: ClassVar[float] = 80.0
    x0: ClassVar[tuple[float, float]] = (0.0, 0.0)
    model3d: ClassVar[Model3D | None] = Model3D()

    # ------------------------------------------------------------------ the model
    def basis(self, x1: float, x2: float) -> tuple[float, ...]:
        """The regressor φ(x) (m floats) at x₁ rad, x₂ rad per time unit."""
        raise NotImplementedError(f"{type(self).__name__} does not define basis(x1, x2)")

    def basis_dx2(self, x1: float, x2: float) -> tuple[float, ...]:
        """∂φ/∂x₂ at x (m floats), for the Kalman model's input gain β̂ = Wᵀ∂φ/∂x₂.

        The default is a central difference; a plant with a closed form overrides it.
        """
        h = FD_STEP * max(1.0, abs(x2))
        hi, lo = self.basis(x1, x2 + h), self.basis(x1, x2 - h)
        return tuple((a - b) / (2.0 * h) for a, b in zip(hi, lo, strict=True))

    # ------------------------------------------------------------------ derived, generic
    @property
    def m(self) -> int:
        """The basis length."""
        return len(self.terms)

    def w_names(self) -> tuple[str, ...]:
        """Display names of the weights: ``Wᵢ · term``."""
        return tuple(f"W{subscript(i)} · {t}" for i, t in enumerate(self.terms))

    def w_true_names(self) -> tuple[str, ...]:
        """Display names of the true weights: ``W*ᵢ · term``."""
        return tuple(f"W*{subscript(i)} · {t}" for i, t in enumerate(self.terms))

    @property
    def input_unit(self) -> str:
        """Display unit of δ and ν: deg per time unit² (``"deg/s²"``)."""
        return f"deg/{self.time_unit}²"

    def uncertainty(self, x1: float, x2: float, w: Sequence[float]) -> float:
        """Δ(x) = Wᵀφ(x) (the form of eq. 39), rad per time unit²."""
        return dot(w, self.basis(x1, x2))

    def input_gain(self, w: Sequence[float], x1: float, x2: float) -> float:
        """β̂ = ∂(Wᵀφ)/∂x₂ at x: the gain of δ in dΔ/dt (the Kalman model's input gain)."""
        return dot(w, self.basis_dx2(x1, x2))

    def rk4_step(self, x1: float, x2: float, delta: float, w: Sequence[float], dt: float
                 ) -> tuple[float, float]:
        """Advance ẋ₁ = x₂, ẋ₂ = δ + Wᵀφ(x) by ``dt`` with classic RK4, δ held."""
        h = 0.5 * dt
        k1 = delta + self.uncertainty(x1, x2, w)
        q2 = x2 + h * k1
        k2 = delta + self.uncertainty(x1 + h * x2, q2, w)
        q3 = x2 + h * k2
        k3 = delta + self.uncertainty(x1 + h * q2, q3, w)
        q4 = x2 + dt * k3
        k4 = delta + self.uncertainty(x1 + dt * q3, q4, w)
        s = dt / 6.0
        return (x1 + s * (x2 + 2.0 * q2 + 2.0 * q3 + q4),
                x2 + s * (k1 + 2.0 * k2 + 2.0 * k3 + k4))

    def describe(self) -> str:
        """One line: name, basis length, title."""
        return f"{self.name}  (m = {self.m})  {self.title}"


def dot(a: Sequence[float], b: Sequence[float]) -> float:
    """aᵀb summed left to right on floats (any length)."""
    s = 0.0
    for x, y in zip(a, b, strict=True):
        s += x * y
    return s


_SUB = "₀₁₂₃₄₅₆₇₈₉"


def subscript(i: int) -> str:
    """``i`` in subscript digits (``12`` → ``₁₂``)."""
    return "".join(_SUB[int(c)] for c in str(i))


def static_path(name: str) -> Path:
    """Path of a file shipped in ``static/`` (package ``clmpc_app.static``)."""
    try:
        path = Path(str(resources.files("clmpc_app.static") / name))
        if path.is_file():
            return path
    except (ModuleNotFoundError, TypeError):
        pass
    return Path(__file__).resolve().parents[2] / "static" / name


def mesh_path(name: str) -> Path:
    """Path of the OBJ mesh ``name`` (a file name, no folders) in ``static/``.

    Raises
    ------
    PlantError
        One line, if ``name`` is not a plain ``.obj`` file name or no such file is shipped.
    """
    if not isinstance(name, str) or not name.lower().endswith(".obj") \
            or Path(name).name != name or "\\" in name:
        raise PlantError(f"model3d.mesh = {name!r}: expected the file name of an OBJ mesh "
                         "in clmpc_app/static/ (e.g. 'fighter.obj')")
    path = static_path(name)
    if not path.is_file():
        raise PlantError(f"model3d.mesh = {name!r}: no such mesh in clmpc_app/static/")
    return path


def unit_axis(axis: Sequence[float]) -> tuple[float, float, float]:
    """``axis`` (3 finite floats, not all 0) scaled to unit length; a unit axis is returned
    as it is (bit for bit, so +x stays ``(1.0, 0.0, 0.0)``).

    Raises
    ------
    PlantError
        If ``axis`` is not three finite numbers or is the zero vector.
    """
    try:
        ax, ay, az = (float(a) for a in axis)
    except (TypeError, ValueError):
        raise PlantError(f"model3d.axis = {axis!r}: expected three numbers") from None
    norm = math.sqrt(ax * ax + ay * ay + az * az)
    if not math.isfinite(norm) or norm == 0.0:
        raise PlantError(f"model3d.axis = {axis!r}: expected a finite, nonzero vector")
    if norm == 1.0:
        return (ax, ay, az)
    return (ax / norm, ay / norm, az / norm)


def _check_model3d(who: str, model3d: object) -> None:
    """Refuse a 3D model that is not a :class:`Model3D` with a shipped mesh and a usable
    axis (one line naming the plant)."""
    if model3d is None:
        return
    if not isinstance(model3d, Model3D):
        raise PlantError(f"{who}: model3d must be a Model3D or None, got "
                         f"{type(model3d).__name__}")
    try:
        mesh_path(model3d.mesh)
        unit_axis(model3d.axis)
    except PlantError as exc:
        raise PlantError(f"{who}: {exc}") from None


def check_model(model: PlantModel) -> None:
    """Refuse a plant whose declaration is inconsistent, with one line naming it.

    Checks that W*, the term names and φ(x) at x(0) and at a second point have one length m
    ≥ 1, that they are finite, and that the defaults are usable.

    Raises
    ------
    PlantError
        On the first problem found; an exception raised by the plant's own code is
        reported as one line too.
    """
    who = f"plant {model.name or type(model).__name__}"
    m = len(model.terms)
    if m < 2:
        raise PlantError(f"{who}: declares {m} basis terms; at least 2 are needed (the "
                         "history stack's replacement test works on two eigenvectors)")
    if len(model.w_true) != m:
        raise PlantError(f"{who}: W* has {len(model.w_true)} entries but the basis has "
                         f"{m} terms")
    for value in model.w_true:
        if isinstance(value, bool) or not isinstance(value, int | float) \
                or not math.isfinite(value):
            raise PlantError(f"{who}: W* must be finite numbers, got {value!r}")
    lo, hi = model.delta_limits
    if not lo < 0.0 < hi:
        raise PlantError(f"{who}: delta_limits must be (negative, positive), got {(lo, hi)}")
    if not model.rate_bound > 0.0:
        raise PlantError(f"{who}: rate_bound must be positive, got {model.rate_bound!r}")
    _check_model3d(who, model.model3d)
    rad = math.pi / 180.0
    for x in ((model.x0[0] * rad, model.x0[1] * rad), (0.3, -0.2)):
        try:
            b = tuple(model.basis(*x))
            d = tuple(model.basis_dx2(*x))
        except Exception as exc:   # a plugin's own fault, reported in one line
            raise PlantError(f"{who}: basis({x[0]:g}, {x[1]:g}) raised "
                             f"{type(exc).__name__}: {exc}") from None
        if len(b) != m:
            raise PlantError(f"{who}: basis(x) has {len(b)} entries but W* has {m}")
        if len(d) != m:
            raise PlantError(f"{who}: basis_dx2(x) has {len(d)} entries but W* has {m}")
        if not all(isinstance(v, int | float) and math.isfinite(v) for v in b + d):
            raise PlantError(f"{who}: basis({x[0]:g}, {x[1]:g}) is not finite: "
                             f"{[float(v) for v in b]}")
