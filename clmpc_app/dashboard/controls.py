"""Parameter controls generated from :data:`clmpc_app.core.params.SPECS`.

One folder per :data:`~clmpc_app.core.params.GROUPS` entry; inside it the live-tunable values
first, then those applied on Reset (labelled "(on Reset)"). The widget follows the spec:

========================  ====================================================
kind                      widget
========================  ====================================================
float, int                with a practical range (``ParamSpec.slider``): a number
                          box for any valid value and a slider over the
                          practical range (on log₁₀ of the value for
                          ``ParamSpec.log``); else a slider (lo … hi by step), or
                          a number box when the range has more than
                          :data:`SLIDER_MAX_STEPS` steps
bool                      checkbox
choice                    dropdown
vector of 2               one number box holding "a, b"
other vectors             one number box per element
segments, changes         text input holding a TOML list
text                      (not shown: name and description belong to presets)
========================  ====================================================

A number box is a text input read strictly on the server (:mod:`.number_text`): viser's
number input parses in the browser and misreads or silently drops what it cannot read
("0.0.1" became 0.01, "1e-5" could not be typed). A box that does not hold one number (two
for a 2-vector) is refused like any other bad value: the message says why and the box shows
the value in use again.

Commit, not keystrokes: viser sends a number, vector or text widget's value on every
keystroke, so those values go through a :class:`~clmpc_app.dashboard.commit.Settler` and are
applied once, when the widget has been quiet for :data:`~clmpc_app.dashboard.commit.SETTLE_S`
(:data:`~clmpc_app.dashboard.commit.SLIDER_SETTLE_S` for a slider, which should feel live)
or at once when the user presses Enter (the controls sit in one viser form, whose submit is
Enter); checkboxes and dropdowns apply at once. Applying reads the widget and hands the value
to the :class:`~clmpc_app.runner.Runner`, which validates it against the parameter spec and
the other accepted (staged) values. Afterwards every widget of the key shows the accepted
value: a refused value is replaced by the value in use, and the message says why and, for a
value that conflicts with another key (N_p and N_c, ε_tol and ε_back, ...), which one to change
first. Before that,
every value a browser sends has passed :class:`~clmpc_app.dashboard.guard.UpdateGuard` (the
widget's type) and, for the list widgets, :func:`list_refusal` (size and nesting depth, so
that a deep or huge TOML text is refused before it is parsed or stored).
"""

from __future__ import annotations

import math
import re
import threading
from collections.abc import Callable, Mapping
from typing import Any

import viser

from ..config import presets
from ..core.params import GROUPS, SPECS, ParamError, Params, ParamSpec
from ..core.plant_model import subscript
from ..core.text import show, toml
from ..runner import Runner, UpdateResult
from ..support.clock import MONOTONIC, Clock
from .commit import SETTLE_S, SLIDER_SETTLE_S, Settler
from .guard import ValueCheck
from .number_text import format_number, format_pair, is_partial, parse_number, parse_pair
from .session import key_name, shorten

#: A slider is used only when its range has at most this many steps.
SLIDER_MAX_STEPS = 2000
#: Step of a log-scaled slider, in decades.
LOG_STEP = 0.01
#: Significant digits of a value set with a log-scaled slider.
LOG_DIGITS = 3
#: Keys whose elements are the plant's weights: labelled with its basis terms.
WEIGHT_KEYS = ("plant.W", "adaptive.w0")
ON_RESET = " (on Reset)"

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
    """True if the first widget of a number is a slider over its whole valid range."""
    if spec.slider is not None or spec.lo is None or spec.hi is None or not spec.step:
        return False
    return (spec.hi - spec.lo) / spec.step <= SLIDER_MAX_STEPS


def practical_slider(spec: ParamSpec) -> bool:
    """True if a number gets a number input plus a slider over its practical range."""
    return spec.kind in ("float", "int") and spec.slider is not None


def slider_label(spec: ParamSpec) -> str:
    """Label of the practical-range slider: ``"ε_tol slider (log)"``, …"""
    return (f"{spec.symbol} slider" + (" (log)" if spec.log else "")
            + ("" if spec.live else ON_RESET))


#: Least distance between two labelled marks of a log slider, as a fraction of its range
#: (a label is about 30 px wide; the slider about 200 px at 1280 px, its box hidden).
LOG_LABEL_GAP = 0.2


def tick_label(v: float) -> str:
    """A slider mark's label: ``0.005``, ``100``, ``1e5`` (a short power of ten)."""
    k = math.log10(v) if v > 0 else 0.0
    if v > 0 and k == round(k) and abs(k) >= 4:
        return f"1e{int(round(k))}"
    return f"{v:g}"


def log_marks(lo: float, hi: float) -> tuple[tuple[float, str | None], ...]:
    """Marks of a log-scaled slider over ``lo … hi``, at their log₁₀ positions: the ends,
    labelled with their values, and the powers of ten between, labelled where the label
    keeps :data:`LOG_LABEL_GAP` of the range from every other label (else a bare tick)."""
    a, b = round(math.log10(lo), 6), round(math.log10(hi), 6)
    gap = max(0.15, LOG_LABEL_GAP * (b - a))
    marks: dict[float, str | None] = {a: tick_label(lo), b: tick_label(hi)}
    for k in range(math.ceil(a), math.floor(b) + 1):
        u = float(k)
        if u in marks:
            continue
        labelled = [other for other, text in marks.items() if text is not None]
        far = all(abs(u - other) >= gap for other in labelled)
        marks[u] = tick_label(10.0 ** k) if far else None
    return tuple(sorted(marks.items()))


def hidden_boxes_css(sliders: list[viser.GuiSliderHandle]) -> str:
    """A ``<style>`` that hides the value box of each of ``sliders`` (the log sliders).

    viser 1.1.1 draws a box beside every slider showing the slider's own value, which for a
    log slider is the exponent (−1.52 for ε_tol = 0.03) and cannot be formatted. The number
    box above the slider shows the value, so the exponent box is hidden. The rule names the
    slider by the id viser gives its element (the handle's uuid, viser's private state:
    there is no public accessor); the text is built here from uuids only, never from a file.
    """
    rules = "".join(f'[id="{h._impl.uuid}"] ~ .mantine-NumberInput-root{{display:none}}'
                    for h in sliders)
    return f"<style>{rules}</style>" if rules else ""


def _round_sig(x: float, digits: int = LOG_DIGITS) -> float:
    if x == 0.0 or not math.isfinite(x):
        return x
    return round(x, digits - 1 - math.floor(math.log10(abs(x))))


def format_list(spec: ParamSpec, value: Any) -> str:
    """TOML text of a ``segments`` or ``changes`` value (exact: it reads back the same)."""
    return toml(value)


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
    """The widget(s) of one spec and the conversions between widget and parameter values.

    Attributes
    ----------
    handles
        The widgets; ``handles[0]`` takes any valid value.
    last
        Index of the widget the user changed last (its value is the one applied).
    """

    def __init__(self, gui: viser.GuiApi, spec: ParamSpec, value: Any,
                 terms: tuple[str, ...] = (), order: float | None = None) -> None:
        self.spec = spec
        self.terms = terms
        self.last = 0
        #: The number widgets are text boxes read by :mod:`.number_text` (strictly).
        self.boxes = False
        label, hint = control_label(spec), spec.help
        k = spec.kind
        if k in ("float", "int"):
            cast = int if k == "int" else float
            if uses_slider(spec):
                h: Any = gui.add_slider(label, min=cast(spec.lo), max=cast(spec.hi),
                                        step=cast(spec.step), initial_value=cast(value),
                                        hint=hint)
                self.handles = (h,)
            else:
                self.boxes = True
                h = gui.add_text(label, initial_value=format_number(value, k), hint=hint)
                self.handles = (h,)
                if practical_slider(spec):
                    self.handles = (h, self._add_practical_slider(gui, value))
        elif k == "bool":
            self.handles = (gui.add_checkbox(label, initial_value=bool(value), hint=hint),)
        elif k == "choice":
            self.handles = (gui.add_dropdown(label, options=list(spec.choices or ()),
                                             initial_value=value, hint=hint),)
        elif k == "vector" and spec.length == 2:
            self.boxes = True
            self.handles = (gui.add_text(label, initial_value=format_pair(value),
                                         hint=hint),)
        elif k == "vector":
            self.boxes = True
            hs = []
            for i, v in enumerate(value):
                basis = f" · {terms[i]}" if i < len(terms) else ""
                elem = f"{spec.symbol}{subscript(i)}{basis}" + ("" if spec.live else ON_RESET)
                hs.append(gui.add_text(elem, initial_value=format_number(float(v)),
                                       hint=hint,
                                       order=None if order is None else order + 1e-3 * i))
            self.handles = tuple(hs)
        else:
            self.handles = (gui.add_text(label, initial_value=format_list(spec, value),
                                         hint=hint),)

    # ---------------------------------------------------------------- practical slider
    def _add_practical_slider(self, gui: viser.GuiApi, value: Any) -> Any:
        spec = self.spec
        lo, hi = spec.slider or (0.0, 1.0)
        hint = spec.help  # the label says "slider"; the marks give the range
        if spec.log:
            a, b = round(math.log10(lo), 2), round(math.log10(hi), 2)
            return gui.add_slider(slider_label(spec), min=a, max=b, step=LOG_STEP,
                                  initial_value=self.slider_value(value),
                                  marks=log_marks(lo, hi), hint=hint)
        if spec.kind == "int":
            return gui.add_slider(slider_label(spec), min=int(lo), max=int(hi),
                                  step=int(spec.step or 1),
                                  initial_value=int(self.slider_value(value)), hint=hint)
        return gui.add_slider(slider_label(spec), min=float(lo), max=float(hi),
                              step=float(spec.step or (hi - lo) / 100),
                              initial_value=float(self.slider_value(value)), hint=hint)

    def slider_value(self, value: float) -> float:
        """Where the practical slider sits for ``value`` (clipped to its range)."""
        lo, hi = self.spec.slider or (0.0, 1.0)
        if self.spec.log:
            a, b = round(math.log10(lo), 2), round(math.log10(hi), 2)
            u = math.log10(value) if value > 0 else a
            return min(max(round(u / LOG_STEP) * LOG_STEP, a), b)
        v = min(max(value, lo), hi)
        return int(round(v)) if self.spec.kind == "int" else float(v)

    def from_slider(self, u: float) -> float | int:
        """The parameter value the practical slider at ``u`` stands for."""
        if self.spec.log:
            return _round_sig(10.0 ** float(u))
        return int(round(u)) if self.spec.kind == "int" else float(u)

    # ---------------------------------------------------------------- values
    def read(self) -> Any:
        """The value of the widget changed last, as a parameter value.

        Raises
        ------
        ParamError
            If the widget holds something the spec's kind cannot take.
        """
        try:
            return self._read()
        except ParamError:
            raise
        except (TypeError, ValueError, OverflowError) as exc:
            raise ParamError(f"{self.spec.key}: cannot read the widget value "
                             f"({type(exc).__name__}: {exc}); allowed: "
                             f"{self.spec.allowed()}") from None

    def _read(self) -> Any:
        k = self.spec.kind
        if k == "vector":
            if len(self.handles) == 1:
                return parse_pair(self.handles[0].value, self.spec)
            return tuple(float(parse_number(h.value, self.spec, "float"))
                         for h in self.handles)
        if practical_slider(self.spec) and self.last == 1:
            return self.from_slider(self.handles[1].value)
        value = self.handles[0].value
        if k in ("segments", "changes"):
            return parse_list(self.spec, value)
        if self.boxes:
            return parse_number(value, self.spec)
        if k == "int":
            return int(round(value))
        if k == "float":
            return float(value)
        return value

    def shown(self) -> tuple[Any, ...]:
        """What each widget should show for the parameter value in use (see :meth:`write`)."""
        return tuple(h.value for h in self.handles)

    def widget_values(self, value: Any) -> tuple[Any, ...]:
        """The value of each widget that shows the parameter ``value``."""
        k = self.spec.kind
        if k == "vector":
            if len(self.handles) == 1:
                return (format_pair(value),)
            return tuple(format_number(float(v)) for v in value)
        if k in ("segments", "changes"):
            return (format_list(self.spec, value),)
        box = format_number(value, k) if self.boxes else value
        if practical_slider(self.spec):
            return (box, self.slider_value(value))
        return (box,)

    def partial(self) -> bool:
        """True if a number box holds a number still being typed (:func:`is_partial`)."""
        pair = self.spec.kind == "vector" and len(self.handles) == 1
        boxes = [h for h in self.handles if not isinstance(h, viser.GuiSliderHandle)]
        return any(is_partial(h.value, pair) for h in boxes) and self.value_or_none() is None

    def value_or_none(self) -> Any:
        """The parameter value the widgets hold, or None if they hold no valid one."""
        try:
            return self._read()
        except (ParamError, TypeError, ValueError, OverflowError):
            return None

    def value(self, index: int = 0) -> Any:
        """What widget ``index`` holds, as a number where it is a number box (None where its
        text is not one): for tests and diagnostics."""
        h = self.handles[index]
        if not self.boxes or isinstance(h, viser.GuiSliderHandle):
            return h.value
        try:
            if self.spec.kind == "vector" and len(self.handles) == 1:
                return parse_pair(h.value, self.spec)
            return parse_number(h.value, self.spec,
                                "float" if self.spec.kind == "vector" else None)
        except ParamError:
            return None

    def write(self, value: Any) -> None:
        """Show the parameter ``value`` in every widget (only those that differ are sent)."""
        for h, v in zip(self.handles, self.widget_values(value), strict=True):
            if h.value != v:
                h.value = v

    def agrees(self, value: Any) -> bool:
        """True if every widget shows the parameter ``value``."""
        return all(_same(self.value(i), v) for i, v in
                   enumerate(self.numbers(value)))

    def numbers(self, value: Any) -> tuple[Any, ...]:
        """What :meth:`value` gives for each widget when it shows the parameter ``value``."""
        k = self.spec.kind
        if k == "vector":
            return (tuple(value),) if len(self.handles) == 1 else tuple(value)
        if k in ("segments", "changes"):
            return (format_list(self.spec, value),)
        if practical_slider(self.spec):
            return (value, self.slider_value(value))
        return (value,)


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, tuple | list) and isinstance(b, tuple | list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, int | float) and isinstance(b, int | float) and \
            not isinstance(a, bool) and not isinstance(b, bool):
        return math.isclose(float(a), float(b), rel_tol=1e-9, abs_tol=1e-12)
    return bool(a == b)


def conflict_hint(key: str, message: str, params: Params,
                  pending: Mapping[str, Any] | None = None) -> str:
    """For a value refused because of another key: which key to change first, or "".

    ``message`` is the refusal; every other spec key it names is a partner in a rule that
    spans several keys (:func:`~clmpc_app.core.params.check_consistency`).
    """
    partners = [s for s in SPECS if s.key != key and re.search(
        rf"(?<![\w.]){re.escape(s.key)}(?![\w.])", message)]
    if not partners:
        return ""
    parts = []
    for other in partners:
        value = params[other.key]
        staged = " (staged, applied on Reset)" if pending and other.key in pending else ""
        parts.append(f"{other.symbol} is {show(value)}{staged}")
    first = " or ".join(o.symbol for o in partners)
    return f" {'; '.join(parts)}: change {first} first."


def _list_check(spec: ParamSpec) -> ValueCheck:
    return lambda text: list_refusal(spec, text)


def _finite(x: float | None) -> float | None:
    return x if x is not None and math.isfinite(x) else None


class Controls:
    """All parameter widgets, in folders by group, inside one viser form (Enter commits).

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
    settle_s
        Quiet time after which a typed value is applied (see :mod:`.commit`).
    clock
        The settler's clock (:mod:`clmpc_app.support.clock`).
    """

    def __init__(self, gui: viser.GuiApi, runner: Runner, on_message: MessageCallback,
                 expect: ExpectCallback | None = None, settle_s: float = SETTLE_S,
                 clock: Clock = MONOTONIC) -> None:
        self._runner = runner
        self._on_message = on_message
        self._lock = threading.RLock()
        self.controls: dict[str, _Control] = {}
        self.folders: dict[str, viser.GuiFolderHandle] = {}
        self.settler = Settler(self._commit, settle_s=settle_s, clock=clock)
        params = runner.params
        self.form = gui.add_form(None)
        #: Keys whose typed value Enter asked for (a half-typed number is then refused too).
        self._entered: set[str] = set()
        #: Number boxes left half-typed after a pause (Enter refuses them).
        self._half_typed: set[str] = set()
        self.form.on_submit(lambda event: self._enter(event.client))
        with self.form:
            for group in GROUPS:
                specs = [s for s in SPECS if s.group == group and s.kind != "text"]
                if not specs:
                    continue
                specs.sort(key=lambda s: not s.live)
                folder = gui.add_folder(group, expand_by_default=False)
                self.folders[group] = folder
                with folder:
                    for spec in specs:
                        self._add(gui, spec.key, params)
                        if expect is not None and spec.kind in ("segments", "changes"):
                            expect(self.controls[spec.key].handles[0], _list_check(spec))
            self.style = gui.add_html(hidden_boxes_css(
                [c.handles[1] for c in self.controls.values()
                 if practical_slider(c.spec) and c.spec.log]))
        self._gui = gui
        self._plant = params.plant

    def _add(self, gui: viser.GuiApi, key: str, params: Params,
             order: float | None = None) -> _Control:
        """The widgets of ``key`` for the plant of ``params`` (its length and term names)."""
        terms = tuple(params.plant.terms) if key in WEIGHT_KEYS else ()
        control = _Control(gui, params.spec(key), params[key], terms, order)
        for i, h in enumerate(control.handles):
            h.on_update(self._callback(control, i))
        self.controls[key] = control
        return control

    def _replant(self, params: Params) -> None:
        """Another plant: rebuild the weight widgets with its length and term names, in
        place (same folder, same order)."""
        self._plant = params.plant
        for key in WEIGHT_KEYS:
            old = self.controls[key]
            order = float(old.handles[0].order)
            folder = self.folders[old.spec.group]
            for h in old.handles:
                h.remove()
            with self.form, folder:
                self._add(self._gui, key, params, order)

    def _callback(self, control: _Control, index: int) -> Callable[[viser.GuiEvent], None]:
        immediate = control.spec.kind in ("bool", "choice")
        slider = isinstance(control.handles[index], viser.GuiSliderHandle)
        settle = SLIDER_SETTLE_S if slider else None

        def changed(event: viser.GuiEvent) -> None:
            if event.client is None:
                return
            control.last = index
            if immediate:
                self.submit(control.spec.key, event.client)
            else:
                self.settler.touch(control.spec.key, event.client, settle, leading=slider)

        return changed

    def _enter(self, client: Any = None) -> None:
        """Enter in a box of the form: apply every waiting value now, and refuse a number
        left half-typed."""
        with self._lock:
            waiting = self.settler.waiting()
            self._entered |= waiting
            half, self._half_typed = self._half_typed - waiting, set()
        self.settler.flush()
        for key in sorted(half):
            self.submit(key, client)

    def _commit(self, key: str, client: Any) -> None:
        """The settler's commit. A number box whose text is a number still being typed
        ("1e" on the way to "1e-5") is not refused after a pause, only after Enter: it waits
        for the next keystroke or Enter, and the message line says so."""
        control = self.controls[key]
        with self._lock:
            entered = key in self._entered
            self._entered.discard(key)
        if not entered and control.boxes and control.partial():
            with self._lock:
                self._half_typed.add(key)
            self._on_message("info", f"{control.spec.symbol}: finish the number, then press "
                             "Enter", client)
            return
        with self._lock:
            self._half_typed.discard(key)
        self.submit(key, client)

    def submit(self, key: str, client: viser.ClientHandle | None = None) -> UpdateResult | None:
        """Hand the widget value of ``key`` to the runner now; show the accepted value.

        Reading the widget and submitting happen under one lock, so that the last value a
        user set is the last one submitted even when callbacks run out of order. Afterwards
        every widget of ``key`` shows the accepted value (the new one, or for a refused
        value the one in use, with the reason in the message line).
        """
        control = self.controls[key]
        runner = self._runner
        with self._lock:
            current = runner.params
            try:
                value = control.read()
                if _same(value, current[key]) and control.spec.kind != "changes":
                    control.write(current[key])
                    return UpdateResult((), ())
                result = runner.set_param(key, value, source="dashboard")
            except ParamError as exc:
                control.write(current[key])
                listed = control.spec.kind in ("segments", "changes")
                kept = "as it was" if listed else show(current[key])
                text = f"refused: {exc}; {control.spec.symbol} stays {kept}."
                text += conflict_hint(key, str(exc), current, runner.pending)
                self._on_message("refused", text, client)
                return None
            control.write(runner.params[key])
        if result.on_reset:
            self._on_message("on_reset", f"{key_name(key)} is applied on Reset", client)
        ignored = runner.ignored_by(key) if runner.compared else ()
        if ignored:
            self._on_message("info", f"{key} means nothing for {', '.join(ignored)}: it "
                             "changes the other runs only", client)
        return result

    def settled(self, timeout: float = 5.0) -> bool:
        """Wait until every typed value has been applied (or refused)."""
        return self.settler.idle(timeout)

    def disagreeing(self, params: Params | None = None) -> dict[str, tuple[Any, Any]]:
        """Keys whose widgets do not show the accepted value: key -> (shown, accepted)."""
        params = self._runner.params if params is None else params
        with self._lock:
            return {k: (c.shown(), params[k]) for k, c in self.controls.items()
                    if not c.agrees(params[k])}

    def sync(self, params: Params) -> None:
        """Show ``params`` in every widget (after a preset load or a plant change).

        A widget whose typed value is still waiting to be applied is left alone: it is
        applied (or refused and restored) when it settles; so is a number box left
        half-typed (Enter applies or refuses it).
        """
        waiting = self.settler.waiting() | self._half_typed
        with self._lock:
            if params.plant is not self._plant:
                self._replant(params)
            for key, control in self.controls.items():
                if key not in waiting:
                    control.write(params[key])

    def close(self) -> None:
        """Stop applying typed values (the dashboard is stopping)."""
        self.settler.close()
