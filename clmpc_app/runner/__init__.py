"""The dashboard's engine: a :class:`~clmpc_app.core.closed_loop.Simulation` on a background
thread, with its command queue (:mod:`.engine`), pacing (:mod:`.pacing`), the staging of
accepted against running parameters (:mod:`.staging`), the typed subscriptions
(:mod:`.topics`) and the compared runs stepped in lockstep (:mod:`.compared`).
"""

from .compared import ComparedStatus
from .engine import SEEK_KINDS, Runner, Snapshot
from .pacing import SPEED_FASTEST, SPEED_MAX, SPEED_MIN, check_speed
from .staging import UpdateResult
from .topics import ComparedRecord, ParamsChanged, Rebuilt, Topic

__all__ = [
    "SEEK_KINDS", "SPEED_FASTEST", "SPEED_MAX", "SPEED_MIN", "ComparedRecord",
    "ComparedStatus", "ParamsChanged", "Rebuilt", "Runner", "Snapshot", "Topic",
    "UpdateResult", "check_speed",
]
