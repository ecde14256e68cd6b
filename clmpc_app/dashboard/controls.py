"""Parameter controls generated from :data:`clmpc_app.core.params.SPECS`.

One folder per :data:`~clmpc_app.core.params.GROUPS` entry; inside it the live-tunable values
first, then those applied on Reset (labelled "(on Reset)"). The widget follows the spec:

========================  ====================================================
kind                      widget
========================  ====================================================
float, int                slider (lo … hi by step), or a number input when the
                          range has more than :data:`SLIDER_MAX_STEPS` steps
bool                      checkbox
choice                    dropdown
vector of 2               vector input
other vectors             one number input per element
segments, changes         text input holding a TOML list
text                      (not shown: name and description belong to presets)
========================  ====================================================

GUI callbacks run on viser's thread pool: they only read the widget and hand the value to
the :class:`~clmpc_app.runner.Runner`, which validates it at once against the parameter spec;
a refused value is put back in the widget and reported through ``on_message``. Before that,
every value a browser sends has passed :class:`~clmpc_app.dashboard.guard.UpdateGuard` (the
widget's type) and, for the list widgets, :func:`list_refusal` (size and nesting depth, so
that a deep or huge TOML text is refused before it is parsed or stored).
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from typing import Any

import viser

from .. import presets
from ..core.params import GROUPS, SPECS, ParamError, Params, ParamSpec
from ..runner import Runner, UpdateResult
from .guard import ValueCheck
from .session import shorten

#: A slider is used only when its range has at most this many steps.
SLIDER_MAX_STEPS = 2000
#: Labels of the elements of the basis φ(x) that W multiplies (eq. 39).
BASIS_LABELS = ("1", "φ", "p", "|φ|p", "|p|p", "φ³")
ON_RESET = " (on Reset)"
_SUB = "₀₁₂₃₄₅₆₇₈₉"

#: Longest TOML text a list widget takes (characters), and its deepest nesting: a list of
#: segments needs 2 levels, a list of plant changes 3 (``[{ t = 40, W = [...] }]``).
MAX_LIST_TEXT = 65_536
MAX_LIST_DEPTH = 4

#: ``on_message(kind, text, client)``: kind is "refused" or "on_reset".
MessageCallback = Callable[[str, str, "viser.ClientHandle | None"], None]
#: Registers an extra check of the values a browser sends to a widget.
ExpectCallback = Callable[[Any, ValueCheck], None]


def control_label(spec: ParamSpec) -> str:
    """The spec's symbol and unit, marked when the value is applied on Reset."""
    return spec.label + ("" if spec.live else ON_RESET)


def uses_slider(spec: ParamSpec) -> bool:
    if spec.lo is None or spec.hi is None or not spec.step:
        return False
    return (spec.hi - spec.lo) / spec.step <= SLIDER_MAX_STEPS


def format_list(spec: ParamSpec, value: Any) -> str:
    """TOML text of a ``segments`` or ``changes`` value."""
    if spec.kind == "changes":
        items = [f"{{ t = {t:g}, W = [{', '.join(f'{w:g}' for w in ws)}] }}" for t, ws in value]
    else:
        items = ["[" + ", ".join(f"{x:g}" for x in seg) + "]" for seg in value]
    return "[" + ", ".join(items) + "]"


def nesting_depth(text: str) -> int:
    """Deepest nesting of ``[`` / ``{`` in TOML ``text`` (brackets inside strings ignored)."""
    depth = deepest = 0
    quote = ""
    escaped = False
    for ch in text:
        if quote:
            if escaped:
                escaped = False
            elif ch == "\\" and quote == '"':
                escaped = True
            elif ch == quote:
                quote = ""
        elif ch in "\"'":
            quote = ch
        elif ch in "[{":
            depth += 1
            deepest = max(deepest, depth)
        elif ch in "]}":
            depth -= 1
    return deepest


def list_refusal(spec: ParamSpec, text: Any) -> str | None:
    """Why the text sent to a list widget is refused before parsing, or None."""
    if not isinstance(text, str):
        return f"{spec.key}: expected TOML text, got {type(text).__name__}"
    if len(text) > MAX_LIST_TEXT:
        return (f"{spec.key}: the text has {len(text)} characters; at most {MAX_LIST_TEXT} "
                "are accepted")
    depth = nesting_depth(text)
    if depth > MAX_LIST_DEPTH:
        return (f"{spec.key}: the list is nested {depth} levels deep; at most "
                f"{MAX_LIST_DEPTH} are accepted ({spec.allowed()})")
    return None


def parse_list(spec: ParamSpec, text: str) -> Any:
    """Read the TOML list typed into a ``segments`` or ``changes`` input.

    Raises
    ------
    ParamError
        If the text is too long or too deep (:func:`list_refusal`) or not a TOML value.
    """
    refusal = list_refusal(spec, text)
    if refusal is not None:
        raise ParamError(refusal)
    try:  # the one value parser, with the preset files' limits (token length, …)
        return presets.parse_value(text.strip() or "[]", spec.key, validate=False)
    except ParamError as exc:
        raise ParamError(f"{spec.key}: cannot read {shorten(text)} as a TOML list "
                         f"({exc})") from None


class _Control:
    """The widget(s) of one spec and the conversions between widget and parameter values."""

    def __init__(self, gui: viser.GuiApi, spec: ParamSpec, value: Any) -> None:
        self.spec = spec
        label, hint = control_label(spec), spec.help
        k = spec.kind
        if k in ("float", "int"):
            cast = int if k == "int" else float
            if uses_slider(spec):
                h: Any = gui.add_slider(label, min=cast(spec.lo), max=cast(spec.hi),
                                        step=cast(spec.step), initial_value=cast(value),
                                        hint=hint)
            else:
                h = gui.add_number(label, initial_value=cast(value), min=_finite(spec.lo),
                                   max=_finite(spec.hi), step=spec.step, hint=hint)
                if k == "float":
                    h.precision = 8
            self.handles = (h,)
        elif k == "bool":
            self.handles = (gui.add_checkbox(label, initial_value=bool(value), hint=hint),)
        elif k == "choice":
            self.handles = (gui.add_dropdown(label, options=list(spec.choices or ()),
                                             initial_value=value, hint=hint),)
        elif k == "vector" and spec.length == 2:
            lo = float(spec.lo) if spec.lo is not None else -1e9
            hi = float(spec.hi) if spec.hi is not None else 1e9
            self.handles = (gui.add_vector2(label, initial_value=tuple(value), min=(lo, lo),
                                            max=(hi, hi), step=spec.step, hint=hint),)
        elif k == "vector":
            hs = []
            for i, v in enumerate(value):
                basis = f" · {BASIS_LABELS[i]}" if spec.length == len(BASIS_LABELS) else ""
                elem = f"{spec.symbol}{_SUB[i]}{basis}" + ("" if spec.live else ON_RESET)
                h = gui.add_number(elem, initial_value=float(v), min=_finite(spec.lo),
                                   max=_finite(spec.hi), step=spec.step, hint=hint)
                h.precision = 6
                hs.append(h)
            self.handles = tuple(hs)
        else:
            self.handles = (gui.add_text(label, initial_value=format_list(spec, value),
                                         hint=hint),)

    def read(self) -> Any:
        """The widget's value as a parameter value.

        Raises
        ------
        ParamError
            If the widget holds something the spec's kind cannot take.
        """
        try:
            return self._read()
        except (TypeError, ValueError, OverflowError) as exc:
            raise ParamError(f"{self.spec.key}: cannot read the widget value "
                             f"({type(exc).__name__}: {exc}); allowed: "
                             f"{self.spec.allowed()}") from None

    def _read(self) -> Any:
        k = self.spec.kind
        if k == "vector":
            if len(self.handles) == 1:
                return tuple(float(x) for x in self.handles[0].value)
            return tuple(float(h.value) for h in self.handles)
        value = self.handles[0].value
        if k in ("segments", "changes"):
            return parse_list(self.spec, value)
        if k == "int":
            return int(round(value))
        if k == "float":
            return float(value)
        return value

    def write(self, value: Any) -> None:
        k = self.spec.kind
        if k == "vector":
            if len(self.handles) == 1:
                self.handles[0].value = tuple(float(x) for x in value)
            else:
                for h, v in zip(self.handles, value, strict=True):
                    h.value = float(v)
        elif k in ("segments", "changes"):
            self.handles[0].value = format_list(self.spec, value)
        else:
            self.handles[0].value = value


def _list_check(spec: ParamSpec) -> ValueCheck:
    return lambda text: list_refusal(spec, text)


def _finite(x: float | None) -> float | None:
    return x if x is not None and math.isfinite(x) else None


class Controls:
    """All parameter widgets, in folders by group.

    Parameters
    ----------
    gui
        Where to add the folders (the shared server GUI: state is synced across clients).
    runner
        Receives every accepted change.
    on_message
        Told about refused values and values that wait for Reset.
    expect
        Registers the size and depth check of the list widgets with the dashboard's
        :class:`~clmpc_app.dashboard.guard.UpdateGuard` (None: not guarded).
    """

    def __init__(self, gui: viser.GuiApi, runner: Runner, on_message: MessageCallback,
                 expect: ExpectCallback | None = None) -> None:
        self._runner = runner
        self._on_message = on_message
        self._lock = threading.Lock()
        self.controls: dict[str, _Control] = {}
        self.folders: dict[str, viser.GuiFolderHandle] = {}
        params = runner.params
        for group in GROUPS:
            specs = [s for s in SPECS if s.group == group and s.kind != "text"]
            if not specs:
                continue
            specs.sort(key=lambda s: not s.live)
            folder = gui.add_folder(group, expand_by_default=False)
            self.folders[group] = folder
            with folder:
                for spec in specs:
                    control = _Control(gui, spec, params[spec.key])
                    for h in control.handles:
                        h.on_update(self._callback(control))
                    if expect is not None and spec.kind in ("segments", "changes"):
                        expect(control.handles[0], _list_check(spec))
                    self.controls[spec.key] = control

    def _callback(self, control: _Control) -> Callable[[viser.GuiEvent], None]:
        def changed(event: viser.GuiEvent) -> None:
            if event.client is None:
                return
            self.submit(control.spec.key, event.client)

        return changed

    def submit(self, key: str, client: viser.ClientHandle | None = None) -> UpdateResult | None:
        """Hand the widget value of ``key`` to the runner; put it back if refused.

        Reading the widget and submitting happen under one lock, so that the last value a
        user set is the last one submitted even when callbacks run out of order.
        """
        control = self.controls[key]
        with self._lock:
            try:
                result = self._runner.set_param(key, control.read(), source="dashboard")
            except ParamError as exc:
                control.write(self._runner.params[key])
                self._on_message("refused", f"refused: {exc}", client)
                return None
        if result.on_reset:
            self._on_message("on_reset", f"{key} is applied on Reset", client)
        return result

    def sync(self, params: Params) -> None:
        """Show ``params`` in every widget (after a preset load or a plant change)."""
        with self._lock:
            for key, control in self.controls.items():
                control.write(params[key])
