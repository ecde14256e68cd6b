"""The numerical core of clmpc: one module per block of the paper's Fig. 1.

============================  ==========================================================
block                         module
============================  ==========================================================
wing-rock plant, sensors      :mod:`.plant` (eqs. 38–39, RK4)
command r(t)                  :mod:`.command`
reference model               :mod:`.reference_model` (eq. 5)
adaptive law                  :mod:`.adaptive_law` (eqs. 8, 9, 10, 18)
history stack                 :mod:`.history_stack` (rank growth, σ_min replacement)
derivative estimator          :mod:`.estimator` (Δ̂ for eqs. 10, 11)
MPC                           :mod:`.mpc` (eqs. 14, 27–36, OSQP)
supervisor                    :mod:`.supervisor` (eq. 11, switch back)
controller                    :mod:`.controller` (eqs. 6, 12, bumpless transfer)
closed loop                   :mod:`.closed_loop` (measure → control → record → learn → plant)
============================  ==========================================================

Shared by all: :mod:`.params` (the declarative parameter spec every block's settings are built
from), :mod:`.records` (what the loop emits) and :mod:`.linalg`. The core imports nothing from
the application, viser or rerun.
"""

from .closed_loop import RunResult, Simulation, SimulationError, run
from .params import SPECS, ParamError, Params, ParamSpec
from .records import COLUMNS, Event, StepRecord

__all__ = [
    "COLUMNS", "SPECS", "Event", "ParamError", "ParamSpec", "Params", "RunResult", "Simulation",
    "SimulationError", "StepRecord", "run",
]
