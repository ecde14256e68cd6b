"""clmpc: Concurrent Learning Adaptive Model Predictive Control on the wing-rock problem.

The numerical core (:mod:`params`, :mod:`presets`, :mod:`plant`, :mod:`command`,
:mod:`learning`, :mod:`mpc`, :mod:`supervisor`, :mod:`simulation`, :mod:`metrics`) imports
neither viser nor rerun; the dashboard and the recorder consume its
:class:`~clmpc_app.records.StepRecord` stream.
"""

from .params import SPECS, ParamError, Params, ParamSpec
from .records import COLUMNS, Event, StepRecord
from .simulation import RunResult, Simulation, run

__all__ = [
    "COLUMNS", "SPECS", "Event", "ParamError", "ParamSpec", "Params", "RunResult",
    "Simulation", "StepRecord", "run",
]
__version__ = "0.1.0"
