"""A copy of a running :class:`~clmpc_app.core.closed_loop.Simulation` that goes on alone.

The classroom's "My own run" (:mod:`clmpc_app.dashboard.classroom`) starts a student's private
run from the teacher's state at one sample: t and k, the plant's x, the reference model, W,
the history stack, the estimator's window, the supervisor's mode and window, the noise
generator and the parameters. Everything is deep-copied except OSQP's workspace, which cannot
be copied: each MPC gets a new workspace set up for the same QP, warm-started from the old
one's last iterate with its step size ρ, so the copy goes on exactly as the original would
(the same records, bit for bit, tests/runner/test_fork.py), and a fork of the same state
always gives the same run.
"""

from __future__ import annotations

import copy
from typing import Any

import numpy as np

from ..core.closed_loop import Simulation
from ..core.mpc import IncrementalMPC

#: How deep the object graph is searched for MPC workspaces.
_MAX_DEPTH = 6


def _mpcs(obj: Any, seen: set[int], depth: int = 0) -> list[IncrementalMPC]:
    """Every :class:`IncrementalMPC` reachable through attributes and containers of ``obj``."""
    if id(obj) in seen or depth > _MAX_DEPTH:
        return []
    seen.add(id(obj))
    if isinstance(obj, IncrementalMPC):
        return [obj]
    if isinstance(obj, list | tuple | set | frozenset):
        children: Any = obj
    elif isinstance(obj, dict):
        children = obj.values()
    else:
        children = getattr(obj, "__dict__", {}).values()
    found: list[IncrementalMPC] = []
    for child in children:
        if isinstance(child, str | bytes | int | float | bool) or child is None:
            continue
        found += _mpcs(child, seen, depth + 1)
    return found


def _resume(old: Any, new: Any) -> None:
    """Start ``new`` from ``old``'s last iterate and step size (ρ), as ``old`` would."""
    try:
        solution, info = old._solver.solution, old._solver.info
        new._solver.warm_start(solution.x, solution.y)
        new._solver.update_rho(info.rho_estimate)
    except (AttributeError, TypeError, ValueError):
        pass  # another osqp build: the copy starts cold


def fork_simulation(sim: Simulation) -> Simulation:
    """An independent copy of ``sim`` at its current sample (module docstring).

    Call it between two samples (:meth:`~clmpc_app.runner.Runner.fork` does).
    """
    memo: dict[int, Any] = {}
    for mpc in _mpcs(sim, set()):
        fresh = IncrementalMPC(mpc.a_m, mpc.b_m, mpc.settings, mpc.coordinates)
        mine = vars(fresh)
        for name, value in vars(mpc).items():
            if type(value).__module__.split(".")[0] == "osqp" and name in mine:
                memo[id(value)] = mine[name]
        _resume(mpc.solver, fresh.solver)
    twin = copy.deepcopy(sim, memo)
    for mpc in _mpcs(sim, set()):
        _keep_views(mpc, memo[id(mpc)])
    return twin


def _keep_views(old: Any, new: Any) -> None:
    """Make ``new``'s arrays that are views into another of its arrays views again.

    :func:`copy.deepcopy` copies a numpy view as an array of its own, so a view the MPC
    writes through (its QP vectors live in one buffer) would go stale in the copy.
    """
    olds = vars(old)
    bases = {id(v): name for name, v in olds.items()
             if isinstance(v, np.ndarray) and v.base is None}

    def rebase(view: Any) -> Any:
        if not isinstance(view, np.ndarray) or id(view.base) not in bases:
            return view
        base_old, base_new = view.base, getattr(new, bases[id(view.base)])
        offset = view.__array_interface__["data"][0] - base_old.__array_interface__["data"][0]
        return np.ndarray(view.shape, view.dtype, buffer=base_new, offset=offset,
                          strides=view.strides)

    for name, value in olds.items():
        if isinstance(value, np.ndarray):
            setattr(new, name, rebase(value))
        elif isinstance(value, tuple) and any(isinstance(v, np.ndarray) for v in value):
            setattr(new, name, tuple(rebase(v) for v in value))
