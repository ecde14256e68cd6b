"""``clmpc figures``: the paper's Figs. 2-5 of a preset's run (or of an exported ``.npz``)
as PNG and SVG with an ``index.html`` (:mod:`clmpc_app.analysis.figures` draws them)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from ..analysis import compare, metrics
from ..analysis.figures import FigureRun, from_npz, from_result, npz_plant, render, write
from ..config import lessons, presets
from ..core.closed_loop import run
from ..core.params import ParamError, Params
from .args import (
    add_compare,
    add_duration,
    add_quiet,
    add_set,
    apply_overrides,
    check_sample_budget,
    parse_set,
)


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``figures`` subcommand to the ``clmpc`` parser's subparsers."""
    p = subparsers.add_parser(
        "figures", help="write the paper's Figs. 2-5 (PNG, SVG) and index.html of a run",
        description="Run PRESET headless (or read RUN.npz written by 'clmpc run --export') "
                    "and write fig2_performance, fig3_weights, fig4_phase, fig5_input as .png "
                    "and .svg plus index.html into DIR.")
    p.add_argument("source", metavar="PRESET|RUN.npz",
                   help="a preset or lesson (name or .toml), or an exported .npz")
    p.add_argument("--out", metavar="DIR", default="figures",
                   help="output folder, created if missing (default: figures)")
    add_compare(p, "overlay other controllers on the same plant, command and noise")
    add_set(p, "override a parameter (for an .npz: the limits drawn, limits.*)")
    add_duration(p, "simulated time, s (presets)")
    add_quiet(p)
    return p


def _out_dir(text: str) -> Path:
    out = Path(text)
    if out.exists() and not out.is_dir():
        raise ParamError(f"--out {text}: is a file, not a folder")
    parent = out.parent if str(out.parent) else Path(".")
    if not out.exists() and not parent.is_dir():
        raise ParamError(f"--out {text}: folder '{parent}' does not exist")
    return out


def _from_preset(args: argparse.Namespace) -> tuple[FigureRun, list[FigureRun], str]:
    params = apply_overrides(presets.load(args.source), args.set, args.duration)
    check_sample_budget(params, 1 + len((args.compare or "").split(",")))
    lesson = lessons.load(args.source)
    if lesson is not None:
        if args.compare:
            raise ParamError("--compare: a lesson changes its controller as it goes; compare "
                             "the controllers of a plain preset instead")
        played = lessons.run(lesson.with_params(params))
        result = played.result
        note = (f"Lesson “{lesson.title}”: the figures show its last run "
                f"({len(played.segments)} run{'s' if len(played.segments) > 1 else ''} in "
                "all).")
        return from_result(result, metrics.compute(result)), [], note
    if not args.compare:
        result = run(params)
        return from_result(result), [], ""
    others = compare.parse_controllers(args.compare, params["controller"])
    comp = compare.run_comparison(params, others)
    runs = [from_result(r.result, r.metrics) for r in comp.runs]
    return runs[0], runs[1:], ""


def _from_npz(args: argparse.Namespace) -> tuple[FigureRun, list[FigureRun], str]:
    path = Path(args.source)
    if args.duration is not None:
        raise ParamError("--duration: an exported run has its own duration")
    sets = dict(parse_set(s) for s in args.set)
    wrong = [k for k in sets if not k.startswith("limits.") and k != "plant.model"]
    if wrong:
        raise ParamError(f"--set {wrong[0]}: for an exported run only the limits drawn "
                         "(limits.p_max, limits.delta_min, limits.delta_max) and the plant "
                         "whose labels to use (plant.model) can be set")
    params, note = _export_plant(path, sets)
    main = from_npz(path, params)
    compared = []
    if args.compare:
        for ctrl in compare.parse_controllers(args.compare, ""):
            sibling = compare.compared_export(path, ctrl)
            if not sibling.is_file():
                raise ParamError(f"--compare {ctrl}: {sibling} does not exist (write it with "
                                 f"'clmpc run PRESET --compare {ctrl} --export {path}')")
            compared.append(from_npz(sibling, params, ctrl))
    return main, compared, f"From the exported run {path.name}.{note}"


def _export_plant(path: Path, sets: dict[str, object]) -> tuple[Params, str]:
    """The parameters for an export's figures: the plant is ``--set plant.model``'s, else the
    one the export names if that is a shipped or installed plant. A file plugin named in an
    export is not imported (a file's text is data, never code to run): the note says so."""
    named = npz_plant(path)
    if "plant.model" in sets or named is None:
        return Params(sets), ""
    if ":" in named:
        return Params(sets), (f" It was made with the file plugin {named!r}, which is not "
                              "imported from an export: label it with --set "
                              "plant.model='FILE.py:CLASS'.")
    try:
        return Params({**sets, "plant.model": named}), ""
    except ParamError as exc:
        raise ParamError(f"{path}: the export names plant.model = {named!r}, which cannot be "
                         f"used here ({exc}); choose one with --set plant.model=NAME") from None


def main(args: argparse.Namespace) -> int:
    """``clmpc figures``; user errors raise :class:`ParamError` (an ``error:`` line, exit 2)."""
    out = _out_dir(args.out)
    if args.source.lower().endswith(".npz"):
        main_run, compared, note = _from_npz(args)
    else:
        main_run, compared, note = _from_preset(args)
    paths = write(render(main_run, compared, note), out)
    if not args.quiet:
        print(f"wrote {len(paths)} files to {out}/: "
              + ", ".join(p.name for p in paths))
    return 0
