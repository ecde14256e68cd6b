"""clmpc: Concurrent Learning Adaptive Model Predictive Control on the wing-rock problem.

:mod:`clmpc_app.core` is the numerical core (one module per block of the paper's Fig. 1); it
imports nothing from the rest of the package. The application around it: :mod:`.presets`
(TOML files), :mod:`.metrics`, :mod:`.export`, :mod:`.runner` (the background thread),
:mod:`.recording` (rerun), :mod:`.dashboard` (viser) and :mod:`.cli`.
"""

from .core import (
    COLUMNS,
    SPECS,
    Event,
    ParamError,
    Params,
    ParamSpec,
    RunResult,
    Simulation,
    StepRecord,
    run,
)

__all__ = [
    "COLUMNS", "SPECS", "Event", "ParamError", "ParamSpec", "Params", "RunResult",
    "Simulation", "StepRecord", "run",
]
__version__ = "0.1.0"
