"""Generate ``docs/parameters.md`` from the parameter spec, the one source of truth.

Usage::

    python tools/gen_docs.py            # rewrite docs/parameters.md
    python tools/gen_docs.py --check    # exit 1 if the committed file is out of date

Every row comes from :data:`clmpc_app.core.params.SPECS`: key, the paper's symbol, default,
unit, what is allowed (``ParamSpec.allowed``), when a change applies (live or on Reset), which
blocks of the core a live change retunes (``ParamSpec.retunes``), the dashboard folder and the
help text. ``tests/test_docs.py`` fails when the committed file differs from :func:`render`.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
TARGET = ROOT / "docs" / "parameters.md"

sys.path.insert(0, str(ROOT))

from clmpc_app.core.params import BLOCKS, SECTIONS, SPECS, ParamSpec  # noqa: E402

#: What a live change to each block of :data:`BLOCKS` replaces (module, settings object).
BLOCK_EFFECTS: dict[str, tuple[str, str]] = {
    "plant": ("core/plant.py", "`PlantSettings` (true W*, measurement noise) from the next "
              "sample"),
    "reference_model": ("core/reference_model.py", "`ReferenceModelSettings`; the exact "
                        "discretization is recomputed, the model's state is kept"),
    "adaptive_law": ("core/adaptive_law.py", "`AdaptiveGains` (Γ_W, Γ_Wb, κ, Γ and PB, so P "
                     "of eq. 8 is solved again); W is kept"),
    "history_stack": ("core/history_stack.py", "`StackSettings` (recording tolerances); the "
                      "stored points are kept"),
    "supervisor": ("core/supervisor.py", "`SwitchSettings` (thresholds, gate, dwell); the "
                   "residual window is kept"),
    "control": ("core/controller.py", "`ControlSettings` (K, limits, saturation, back-off, "
                "bumpless τ, purge); the mode is kept"),
    "mpc": ("core/mpc.py", "`MPCSettings`: the QP is built and OSQP set up anew (the mode "
            "and ν_avail are kept)"),
}

#: Headings of the preset sections, in :data:`SECTIONS` order.
SECTION_TITLES: dict[str | None, str] = {
    None: "Top level",
    "sim": "Simulation",
    "plant": "True plant and sensors",
    "command": "Command r(t)",
    "limits": "Limits",
    "reference_model": "Reference model",
    "adaptive": "Adaptive law, history stack, derivative estimate",
    "switch": "Switch test and switch back",
    "mpc": "MPC",
}


def toml_value(value: Any) -> str:
    """``value`` as it is written in a preset file."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)
    if isinstance(value, tuple | list):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    raise TypeError(f"no TOML form for {type(value).__name__}")


def cell(text: str) -> str:
    """Text safe inside a markdown table cell."""
    return text.replace("|", "\\|").replace("*", "\\*")


def applied(spec: ParamSpec) -> str:
    if not spec.live:
        return "on Reset"
    return "live → " + ", ".join(spec.retunes) if spec.retunes else "live"


def number(x: float | None, integer: bool) -> str:
    """A bound as a reader writes it: 2147483647 for an integer, else 0.0001, 1e+06."""
    if x is None:
        return "unbounded"
    return str(int(x)) if integer else f"{x:g}"


def allowed(spec: ParamSpec) -> str:
    """What the value may be; the range from the spec's bounds."""
    integer = spec.kind == "int"
    rng = f"{number(spec.lo, integer)} … {number(spec.hi, integer)}"
    if spec.kind in ("float", "int"):
        practical = ""
        if spec.slider is not None:
            lo, hi = spec.slider
            practical = (f"; dashboard slider {number(lo, integer)} … {number(hi, integer)}"
                         + (" (log)" if spec.log else ""))
        return f"{'an integer' if integer else 'a number'} in {rng}{practical}"
    if spec.kind == "vector":
        return f"{spec.length} numbers, each in {rng}"
    return spec.allowed()


def row(spec: ParamSpec) -> str:
    default = toml_value(spec.default)
    return ("| " + " | ".join((
        f"`{spec.key}`", cell(spec.symbol), f"`{cell(default)}`", cell(spec.unit) or "–",
        cell(allowed(spec)), applied(spec), cell(spec.group), cell(spec.help),
    )) + " |")


def render() -> str:
    """The whole text of docs/parameters.md."""
    for spec in SPECS:
        unknown = set(spec.retunes) - set(BLOCK_EFFECTS)
        if unknown:
            raise KeyError(f"{spec.key} retunes {sorted(unknown)}: describe them in "
                           "BLOCK_EFFECTS")
    if set(BLOCKS) != set(BLOCK_EFFECTS):
        raise KeyError(f"BLOCK_EFFECTS must describe exactly {BLOCKS}")
    live = sum(s.live for s in SPECS)
    out = [
        "<!-- Generated by tools/gen_docs.py from clmpc_app.core.params.SPECS. Do not edit:",
        "     change the spec, then run `python tools/gen_docs.py`. -->",
        "",
        "# Parameters",
        "",
        f"Every tunable value of clmpc: {len(SPECS)} keys, {live} of them live. This page is",
        "generated from the parameter spec (`clmpc_app/core/params.py`), which is also what",
        "validates presets, `--set` and the dashboard's controls, so it cannot drift from the",
        "code.",
        "",
        "- **Writing a key.** In a preset file the dotted key `section.name` is written as",
        "  `name = VALUE` in the table `[section]`; keys without a dot sit at the top.",
        "  On the command line: `--set section.name=VALUE` (VALUE in TOML). Every key is",
        "  optional; a missing key takes the default below. The file format, with examples",
        "  and the rules that tie several keys together: [contracts.md](contracts.md#presets).",
        "- **Units** are the user's: degrees, deg/s, δ in deg/s²; the weights W are in",
        "  their native (radian-based) units and the switch thresholds in rad/s²",
        "  ([paper-reading.md](paper-reading.md#units)).",
        "- **Applied**: *live* values may change while a simulation runs (dashboard,",
        "  `Simulation.set_params`) and take effect at the next sample; the blocks named",
        "  after the arrow get new settings. *On Reset* values need a new simulation: the",
        "  dashboard keeps them pending until Reset.",
        "- **Folder**: where the control sits in the dashboard; the symbol is its label.",
        "",
        "## What a live change retunes",
        "",
        "| block | module | a live change replaces |",
        "| --- | --- | --- |",
    ]
    for block in BLOCKS:
        module, effect = BLOCK_EFFECTS[block]
        out.append(f"| `{block}` | [`{module}`](../clmpc_app/{module}) | {cell(effect)} |")
    header = ("| key | symbol | default | unit | allowed | applied | folder | help |\n"
              "| --- | --- | --- | --- | --- | --- | --- | --- |")
    for section in (None, *SECTIONS):
        specs = [s for s in SPECS if s.section == section]
        title = SECTION_TITLES.get(section, section or "")
        where = ("Written at the top of a preset file, before any table." if section is None
                 else f"Written in the table `[{section}]` of a preset file.")
        out += ["", f"## {title}", "", where, "", header]
        out += [row(s) for s in specs]
    return "\n".join(out) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true",
                    help="do not write; exit 1 if docs/parameters.md is out of date")
    args = ap.parse_args(argv)
    text = render()
    if args.check:
        current = TARGET.read_text(encoding="utf-8") if TARGET.exists() else ""
        if current != text:
            print(f"{TARGET.relative_to(ROOT)} is out of date: run python tools/gen_docs.py",
                  file=sys.stderr)
            return 1
        return 0
    TARGET.write_text(text, encoding="utf-8")
    print(f"wrote {TARGET.relative_to(ROOT)} ({len(SPECS)} keys)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
