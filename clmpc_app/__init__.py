"""clmpc: Concurrent Learning Adaptive Model Predictive Control on the wing-rock problem.

:mod:`clmpc_app.core` is the numerical core (one module per block of the paper's Fig. 1); it
imports nothing from the rest of the package. The application around it is layered, each
package importing only from those below it (docs/architecture.md): :mod:`.support`,
:mod:`.config` (presets, lessons), :mod:`.analysis` (metrics, comparison, inspector,
figures), :mod:`.outputs` (export, rerun recordings), :mod:`.runner` (the background
thread), :mod:`.sweep`, :mod:`.dashboard` (viser) and :mod:`.cli`.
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
