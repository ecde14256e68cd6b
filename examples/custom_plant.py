"""Your own plant in one file: a damped pendulum with unknown friction under CL-MPC.

Usage::

    python examples/custom_plant.py [OUT_DIR]

The plant is θ̈ = δ − (g/l) sin θ − b θ̇ − μ tanh(θ̇ / v₀): gravity, viscous and (smoothed)
Coulomb friction, all three unknown to the controller, which learns them as
Δ(x) = W*ᵀ[sin θ, θ̇, tanh(θ̇/v₀)] with W* = [−g/l, −b, −μ] and δ the angular acceleration
the motor applies. :class:`DampedPendulum` is the whole plugin: a
:class:`~clmpc_app.core.plant_model.PlantModel` with its states, basis, true weights,
limits and 3D model (the shipped ``static/pendulum.obj``, hanging along −z and swinging by θ
about +y in the dashboard's and the recording's 3D views). A preset names it as
``plant.model = "examples/custom_plant.py:DampedPendulum"`` (the path relative to the folder
``clmpc`` runs in); this script runs it directly, prints what was learnt, and writes that
preset to OUT_DIR (default: a new temporary folder), which ``clmpc run OUT_DIR/pendulum.toml``
replays from the repository's folder.
"""

from __future__ import annotations

import argparse
import math
import tempfile
from pathlib import Path

from clmpc_app import Params, run
from clmpc_app.analysis import metrics
from clmpc_app.config import presets
from clmpc_app.core.plant_model import Model3D, PlantModel, StateInfo

G_OVER_L = 9.81 / 1.0     # 1 m pendulum, 1/s²
VISCOUS = 0.4             # b, 1/s
COULOMB = 0.8             # μ, rad/s²
V0 = 0.1                  # width of the Coulomb smoothing, rad/s


class DampedPendulum(PlantModel):
    """θ̈ = δ − (g/l) sin θ − b θ̇ − μ tanh(θ̇/v₀), with the friction unknown.

    Source: the textbook pendulum with viscous and Coulomb friction (any mechanics text);
    the numbers are this example's.
    """

    title = "damped pendulum with unknown viscous and Coulomb friction (example)"
    source = "examples/custom_plant.py"
    states = (StateInfo("phi", "θ", "angle", "deg", "rad"),
              StateInfo("p", "ω", "angular rate", "deg/s", "rad/s"))
    terms = ("sin θ", "ω", "tanh(ω/v₀)")
    w_true = (-G_OVER_L, -VISCOUS, -COULOMB)
    delta_limits = (-1500.0, 1500.0)
    rate_bound = 80.0
    model3d = Model3D(mesh="pendulum.obj", axis=(0.0, 1.0, 0.0), title="pendulum")

    def basis(self, x1: float, x2: float) -> tuple[float, ...]:
        return math.sin(x1), x2, math.tanh(x2 / V0)

    def basis_dx2(self, x1: float, x2: float) -> tuple[float, ...]:
        t = math.tanh(x2 / V0)
        return 0.0, 1.0, (1.0 - t * t) / V0


def pendulum_params() -> Params:
    """The paper's scenario (command steps of 30° and 45°) on the pendulum.

    The Coulomb term's kink at ω = 0 makes Δ̂ rough where the pendulum turns, so the switch
    tolerance is 0.06 rad/s² (the paper's 0.03 is reached only at about 51 s), and the
    stored-data rate in MPC is Γ = 1: the MPC's full-authority inputs make Δ̂ noisier, and
    with the paper's Γ = 6 the estimate drifts from W* after the switch.
    """
    here = Path(__file__).resolve()
    return Params({"name": "pendulum", "plant.model": f"{here}:DampedPendulum",
                   "description": "A damped pendulum with unknown friction (examples/).",
                   "switch.eps_tol": 0.06, "mpc.gamma": 1.0})


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", nargs="?", help="folder for pendulum.toml (default: a new one)")
    args = parser.parse_args()
    params = pendulum_params()
    result = run(params)
    m = metrics.compute(result)
    w_final = [float(result.columns[f"W{i}"][-1]) for i in range(params.plant.m)]
    print(f"plant: {params.plant.title}")
    print(f"basis: [{', '.join(params.plant.terms)}]")
    print(f"full rank at: {m['t_full_rank']} s")
    print(f"switches to MPC at: {m['switch_times']}")
    print(f"omega above its bound in MPC [deg/s]: {m['p_excess_max_mpc']}")
    print(f"true W*: {[round(w, 4) for w in params['plant.W']]}")
    print(f"final W: {[round(w, 4) for w in w_final]}")
    print(f"|W - W*| at the end: {m['w_err_final']:.4g}")
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="clmpc-pendulum-"))
    out.mkdir(parents=True, exist_ok=True)
    text = presets.to_toml(params.replace({"plant.model": "examples/custom_plant.py:"
                                                          "DampedPendulum"}), only_changed=True)
    (out / "pendulum.toml").write_text(text)
    print(f"preset: {out / 'pendulum.toml'}")


if __name__ == "__main__":
    main()
