"""What the dashboard does with whole parameter sets and files: presets, the plant-change
demo, saving, where recordings go, and what differs from the loaded preset.

The :class:`~clmpc_app.runner.Runner` only knows parameters; this module knows where they
come from and where files go. Every choice a browser makes is checked here, on the server,
whatever the widget offered: a preset is loaded only if it is one of the listed names
(built-in or saved user presets, never a path), a preset is saved only under a plain name in
the user-preset folder (:func:`clmpc_app.config.presets.user_dir`), and a recording is written only
into the recordings folder (:func:`recording_target`).
"""

from __future__ import annotations

import math
import re
import threading
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from ..config import presets
from ..core.params import SPEC_BY_KEY, SPECS, ParamError, Params
from ..core.text import shorten as text_shorten
from ..core.text import show, with_minus
from ..runner import ParamsChanged, Runner, UpdateResult
from .lesson_panel import SOURCE as LESSON_SOURCE

#: A preset name: what the Preset dropdown lists and the save box accepts (whole string).
PRESET_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]{0,63}")


#: Where the Record toggle writes when ``clmpc serve`` was given no ``--record`` file.
DEFAULT_RECORDINGS = "recordings"
#: Longest recording file name (bytes): room for "-runN-M" and the partial suffix within the
#: 255 bytes a file name may have.
MAX_NAME = 160
#: Suffix of the file a recording is written to until it is closed (clmpc_app.outputs.recording).
PARTIAL_SUFFIX = ".partial.rrd"


def recording_target(text: str, folder: Path) -> Path:
    """The file a recording typed as ``text`` goes to, confined to ``folder``.

    ``text`` is a file name (``session.rrd``) or a path whose folder is ``folder`` itself.

    Raises
    ------
    ParamError
        If the name does not end in ``.rrd``, names a hidden or partial file or a link, or
        the file would not be directly inside ``folder``.
    """
    name = str(text).strip()
    where = f"recordings are written to {folder} only, as NAME.rrd"
    if not name or len(name) > 4096 or "\0" in name:
        raise ParamError(f"cannot record to {shorten(name)}: {where}")
    path = Path(name).expanduser()
    if not path.is_absolute():
        path = folder / path
    base = path.name
    lower = base.lower()
    if not lower.endswith(".rrd") or lower.endswith(PARTIAL_SUFFIX) or base.startswith(".") \
            or len(base.encode()) > MAX_NAME:
        raise ParamError(f"cannot record to {shorten(name)}: {where}")
    if path.is_symlink() or path.parent.resolve() != folder.resolve():
        raise ParamError(f"cannot record to {shorten(name)}: {where}")
    return folder / base


def shorten(text: str, limit: int = 80) -> str:
    """``repr(text)``, cut to about ``limit`` characters with "…" (for messages)."""
    return text_shorten(repr(text), limit)


#: ``param_changes`` sources that load a whole parameter set (:meth:`Runner.load`): a preset,
#: a sweep run, a lesson step that rebuilds. The loaded set becomes :attr:`Session.base`.
LOAD_SOURCES = ("preset", "sweep", LESSON_SOURCE)
#: Prefix of the sources of the live values a lesson step sets (``"lesson step 3"``): they
#: belong to the lesson, so they move the base too.
LESSON_STEP_PREFIX = f"{LESSON_SOURCE} step "
#: Source of a revert to the loaded preset's value.
REVERT_SOURCE = "revert"
PLANT_CHANGE_SOURCE = "plant change"
PLANT_RESTORED_SOURCE = "plant restored"
#: Keys the "modified" diff ignores: a preset's name and description are not tuned.
UNCOMPARED = frozenset(s.key for s in SPECS if s.kind == "text")
#: Elements of a vector listed in a diff line before "…".
MAX_ELEMENTS = 3
_SUB = "₀₁₂₃₄₅₆₇₈₉"


def number(x: Any) -> str:
    """A number as the panel shows it: ``%g``, with a real minus sign (``−0.8``)."""
    if isinstance(x, bool) or not isinstance(x, int | float):
        return str(x)
    return with_minus(show(x))


def modified(base: Mapping[str, Any], params: Mapping[str, Any]) -> dict[str, tuple[Any, Any]]:
    """Keys whose value in ``params`` differs from ``base``: key -> (base value, value), in
    the order of :data:`~clmpc_app.core.params.SPECS` (name and description ignored)."""
    return {s.key: (base[s.key], params[s.key]) for s in SPECS
            if s.key not in UNCOMPARED and not _same(base[s.key], params[s.key])}


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    return bool(a == b)


def key_name(key: str, index: int | None = None) -> str:
    """How a person reads a parameter: its symbol first, the key after it —
    ``"p_max (limits.p_max)"``, ``"W*₀ (plant.W[0])"``. A key that is no parameter is
    returned as it is."""
    spec = SPEC_BY_KEY.get(key)
    if spec is None:
        return key
    if index is None:
        return f"{spec.symbol} ({key})"
    sub = _SUB[index] if index < len(_SUB) else f"[{index}]"
    return f"{spec.symbol}{sub} ({key}[{index}])"


def change_text(key: str, old: Any, new: Any) -> str:
    """One diff line, the symbol first: ``"p_max (limits.p_max) 80 → 40"``,
    ``"W*₀ (plant.W[0]) 0.8 → −0.8"``, …

    A vector lists its changed elements (at most :data:`MAX_ELEMENTS`), a list of segments
    or plant changes its lengths.
    """
    kind = SPEC_BY_KEY[key].kind
    symbol = SPEC_BY_KEY[key].symbol
    if kind == "vector":
        changed = [(i, a, b) for i, (a, b) in enumerate(zip(old, new, strict=True)) if a != b]
        if len(changed) == 1:
            i, a, b = changed[0]
            return f"{key_name(key, i)} {number(a)} → {number(b)}"
        parts = [f"{symbol}{_SUB[i] if i < len(_SUB) else i} {number(a)} → {number(b)}"
                 for i, a, b in changed]
        more = f", … ({len(parts)} of {len(new)} elements)" if len(parts) > MAX_ELEMENTS else ""
        return f"{key_name(key)}: " + ", ".join(parts[:MAX_ELEMENTS]) + more
    if kind in ("segments", "changes"):
        what = "segments" if kind == "segments" else "plant changes"
        if len(old) != len(new):
            return f"{key_name(key)} {len(old)} → {len(new)} {what}"
        return f"{key_name(key)}: {len(new)} {what}, edited"
    return f"{key_name(key)} {number(old)} → {number(new)}"


def saved_description(base: Mapping[str, Any], params: Mapping[str, Any]) -> str:
    """The description of a preset saved from the dashboard without one: which preset it
    started from and what differs (at most three lines of the diff)."""
    changes = modified(base, params)
    lines = [change_text(k, old, new) for k, (old, new) in changes.items()]
    shown = "; ".join(lines[:3]) + (f"; … ({len(lines)} changes)" if len(lines) > 3 else "")
    what = f"with {shown}" if lines else "unchanged"
    return f"Saved in the dashboard from preset '{base['name']}', {what}."


def plant_change_text(old: tuple[float, ...], new: tuple[float, ...]) -> str:
    """The elements of W* that changed: ``"W*₀ 0.8 → −0.8"`` (``"W* unchanged"`` if none)."""
    parts = [f"W*{_SUB[i] if i < len(_SUB) else i} {number(a)} → {number(b)}"
             for i, (a, b) in enumerate(zip(old, new, strict=True)) if a != b]
    return ", ".join(parts) if parts else "W* unchanged"


class Session:
    """Preset loading, the plant-change demo, reverts and preset saving for one runner.

    :attr:`base` is the parameter set as last loaded (a preset, a sweep run, a lesson step),
    the reference of the panel's "modified" mark and of Revert: it follows every whole load
    that comes through the runner's ``param_changes`` topic with a source in
    :data:`LOAD_SOURCES` (or a lesson step's), and :meth:`load_params` for any other loader.

    Parameters
    ----------
    runner
        Receives the parameter sets.

    Attributes
    ----------
    keep_plant_change
        False (default): a new run (Reset, Play after the end) starts with the base's W*,
        undoing a plant change; True: it keeps the changed W*.
    """

    def __init__(self, runner: Runner) -> None:
        self.runner = runner
        self.keep_plant_change = False
        self._lock = threading.Lock()
        self._base = self._accepted = runner.params
        self._unsubscribe: Callable[[], None] | None = runner.param_changes.subscribe(
            self._follow)

    def close(self) -> None:
        """Stop following the runner's parameter changes."""
        unsubscribe, self._unsubscribe = self._unsubscribe, None
        if unsubscribe is not None:
            unsubscribe()

    @property
    def base(self) -> Params:
        """The parameters as loaded (the preset's own, before any change made since)."""
        return self._base

    def _follow(self, change: ParamsChanged) -> None:
        """A ``param_changes`` message (the publisher's thread): move the base on a load."""
        params, source = change.params, change.source
        with self._lock:
            if source in LOAD_SOURCES:
                self._base = params
            elif source.startswith(LESSON_STEP_PREFIX):
                moved = {k: v for k, v in params.items() if not _same(v, self._accepted[k])}
                try:
                    self._base = self._base.replace(moved)
                except ParamError:
                    self._base = params
            self._accepted = params

    @staticmethod
    def preset_names() -> tuple[str, ...]:
        """The presets a browser may load: built-in ones first, then saved user presets."""
        names = dict.fromkeys(presets.builtin_names() + presets.user_names())
        return tuple(n for n in names if PRESET_NAME.fullmatch(n))

    def load_preset(self, name: str) -> Params:
        """Load a listed preset and rebuild at t = 0.

        Raises
        ------
        ParamError
            If ``name`` is not a listed preset (a path never is) or the preset is invalid;
            nothing changes.
        """
        if not isinstance(name, str) or name not in self.preset_names():
            raise ParamError(f"{shorten(str(name))} is not one of the listed presets")
        params = presets.load(name)
        self.load_params(params, f"preset '{params['name']}' loaded")
        return params

    def load_params(self, params: Params, reason: str, source: str = "preset") -> None:
        """Load the whole set ``params`` (rebuild at t = 0) and make it the base.

        For loaders whose ``source`` is not one of :data:`LOAD_SOURCES`; ``reason`` starts
        the first event of the new run (:meth:`Runner.load`).
        """
        with self._lock:
            self._base = params
        self.runner.load(params, reason=reason, source=source)

    # ------------------------------------------------------------------ modified values
    def modified(self) -> dict[str, tuple[Any, Any]]:
        """The accepted values that differ from :attr:`base`: key -> (base value, value)."""
        return modified(self._base, self.runner.params)

    def revert(self, keys: tuple[str, ...] | None = None) -> UpdateResult:
        """Set ``keys`` (default: every modified key) back to the base's values.

        Goes through :meth:`Runner.set_params` (source :data:`REVERT_SOURCE`): live values
        at the next step, rebuild-only ones on Reset.

        Raises
        ------
        ParamError
            If a key is not modified, or its base value conflicts with another accepted
            value (revert that one first, or revert all).
        """
        changed = self.modified()
        keys = tuple(changed) if keys is None else keys
        for key in keys:
            if key not in changed:
                raise ParamError(f"{shorten(str(key))} is not modified: it has the value of "
                                 f"preset '{self._base['name']}'")
        base = self._base
        return self.runner.set_params({k: base[k] for k in keys}, REVERT_SOURCE)

    # ------------------------------------------------------------------ plant change
    def plant_change_target(self) -> tuple[float, ...]:
        """W* of the one-click plant change: the running W* with W*₀ = −(the base's W*₀)
        (0.8 if the base's is 0)."""
        w = list(self.runner.sim_params["plant.W"])
        w0 = float(self._base["plant.W"][0])
        w[0] = -w0 if w0 != 0.0 else 0.8
        return tuple(w)

    def plant_changed(self) -> bool:
        """True if the accepted W* differs from the base's."""
        return not _same(self.runner.params["plant.W"], self._base["plant.W"])

    def perturb_plant(self, w: tuple[float, ...] | None = None,
                      source: str = PLANT_CHANGE_SOURCE) -> tuple[float, ...]:
        """Change the true weights W* while running; return the new W*.

        Parameters
        ----------
        w
            New W*; by default the one-click demo (:meth:`plant_change_target`): the base's
            constant term W*₀ with its sign flipped (a trim change), which the switch test
            detects within a fraction of a second. Doing it twice changes nothing more.

        Raises
        ------
        ParamError
            If ``w`` is not a valid W*.
        """
        if w is None:
            w = self.plant_change_target()
        self.runner.set_params({"plant.W": tuple(w)}, source)
        return tuple(w)

    def restore_plant(self) -> tuple[float, ...]:
        """Set W* back to the value of the loaded preset."""
        return self.perturb_plant(tuple(self._base["plant.W"]), source=PLANT_RESTORED_SOURCE)

    def prepare_new_run(self) -> tuple[float, ...] | None:
        """Before a Reset or a restart: undo a plant change unless :attr:`keep_plant_change`.

        Returns the W* that was undone, or None if nothing was.
        """
        if self.keep_plant_change or not self.plant_changed():
            return None
        changed = tuple(self.runner.params["plant.W"])
        self.restore_plant()
        return changed

    def save_preset(self, name: str, overwrite: bool = False,
                    description: str | None = None) -> Path:
        """Save the accepted parameters as user preset ``name``; return the file. The saved
        set becomes the base (the panel shows it unmodified). A saved user preset of that
        name is replaced only with ``overwrite``.

        ``description`` is the preset's description; empty or None: one that says where it
        comes from (:func:`saved_description`), not the loaded preset's, which described
        other values.

        Raises
        ------
        ParamError
            If the name is not a plain preset name or is a built-in's.
        OSError
            If the file cannot be written.
        """
        if not isinstance(name, str) or not PRESET_NAME.fullmatch(name):
            raise ParamError(f"preset name {shorten(str(name))} is not allowed; use 1-64 "
                             "letters, digits, '-' or '_', starting with a letter or digit")
        params = self.runner.params
        text = (description or "").strip() or saved_description(self._base, params)
        params = params.replace({"description": text})
        path = presets.save_user(params, name, overwrite=bool(overwrite))
        with self._lock:
            self._base = params.replace({"name": name})
        return path
