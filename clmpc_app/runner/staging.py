"""Parameter staging: the values a user has accepted versus the ones the simulation runs.

A change is validated at once against the parameter spec (:mod:`clmpc_app.core.params`) and
becomes the *accepted* value. What happens next is declared per key by ``ParamSpec.live``:

- a live key is *staged*: it waits in :class:`Staging` until the runner takes it at the next
  step boundary (:meth:`Staging.take_live`) and hands it to ``Simulation.set_params``;
- a rebuild-only key stays *pending* (accepted, but different from the running simulation's
  value) until the next Reset builds a simulation from the accepted values.

:class:`Staging` holds no thread and no simulation: the running simulation's parameters are
passed in where they matter, so it is tested on its own.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from ..core.params import SPEC_BY_KEY, Params, get_spec


@dataclass(frozen=True, slots=True)
class UpdateResult:
    """Outcome of an accepted change.

    Attributes
    ----------
    live
        Keys staged for the next step.
    on_reset
        Rebuild-only keys that now wait for the next Reset.
    """

    live: tuple[str, ...]
    on_reset: tuple[str, ...]


class Staging:
    """Accepted parameters and the live values not yet handed to the simulation.

    Parameters
    ----------
    params
        The first accepted parameters (those the first simulation is built from).
    """

    def __init__(self, params: Params) -> None:
        self._accepted = params
        self._live: dict[str, Any] = {}
        self._sources: list[str] = []

    @property
    def accepted(self) -> Params:
        """What the next Reset builds."""
        return self._accepted

    @property
    def staged(self) -> dict[str, Any]:
        """Live values waiting for the next step (a copy)."""
        return dict(self._live)

    def stage(self, updates: Mapping[str, Any], source: str, running: Params) -> UpdateResult:
        """Validate ``updates`` and accept them; stage the live ones.

        Parameters
        ----------
        updates
            Dotted keys and values in user units.
        source
            Who asks (shown in the simulation's change events).
        running
            Parameters of the running simulation (to tell which keys now wait for Reset).

        Raises
        ------
        ParamError
            If a key is unknown or a value (or the combination) is invalid; nothing changes.
        """
        if not updates:
            return UpdateResult((), ())
        for key in updates:
            get_spec(key)
        new = self._accepted.replace(updates)
        live = tuple(k for k in updates if SPEC_BY_KEY[k].live)
        for key in live:
            self._live[key] = new[key]
        if live:
            self._sources.append(source)
        self._accepted = new
        waiting = self.pending(running)
        return UpdateResult(live, tuple(k for k in updates if k in waiting))

    def take_live(self) -> tuple[dict[str, Any], str] | None:
        """The staged live values and who staged them (sources joined); None if none."""
        if not self._live:
            return None
        updates = dict(self._live)
        source = ", ".join(dict.fromkeys(self._sources))
        self.clear_live()
        return updates, source

    def refused(self, keys: Mapping[str, Any], running: Params) -> None:
        """The simulation refused these live values: accept its values for them again."""
        self._accepted = self._accepted.replace({k: running[k] for k in keys})

    def pending(self, running: Params) -> dict[str, Any]:
        """Rebuild-only values accepted but different from the running simulation's."""
        accepted = self._accepted
        return {s.key: accepted[s.key] for s in SPEC_BY_KEY.values()
                if not s.live and accepted[s.key] != running[s.key]}

    def load(self, params: Params) -> None:
        """Accept ``params`` as a whole (a preset load) and drop what was staged."""
        self._accepted = params
        self.clear_live()

    def clear_live(self) -> None:
        """Drop the staged live values (a rebuild takes the accepted values anyway)."""
        self._live.clear()
        self._sources.clear()
