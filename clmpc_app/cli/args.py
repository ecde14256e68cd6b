"""Arguments shared by the ``clmpc`` subcommands, defined once: ``--set``, ``--duration``,
``--compare``, ``--quiet``, output paths, ports, and the sample budget."""

from __future__ import annotations

import argparse
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ..config import presets
from ..core.closed_loop import sample_count
from ..core.params import ParamError, Params, get_spec
from ..support.atomic import NotARegularFile, file_kind, resolve, writable_target
from .errors import UserError, shown


def add_set(parser: argparse.ArgumentParser, help: str = "override a parameter, e.g. --set "
            "switch.eps_tol=0.05 (repeatable)") -> None:
    """``--set KEY=VALUE`` (repeatable; :func:`parse_set`)."""
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help=help)


def add_duration(parser: argparse.ArgumentParser, help: str = "simulated time, s") -> None:
    """``--duration S`` (overrides ``sim.duration``)."""
    parser.add_argument("--duration", type=float, metavar="S", help=help)


def add_compare(parser: argparse.ArgumentParser, help: str) -> None:
    """``--compare CTRL[,CTRL...]``: other controllers on the same plant, command and noise."""
    parser.add_argument("--compare", metavar="CTRL[,CTRL...]", help=help)


def add_quiet(parser: argparse.ArgumentParser, help: str = "print nothing") -> None:
    """``--quiet``."""
    parser.add_argument("--quiet", action="store_true", help=help)


#: Longest ``--set`` key looked up (the longest real one has 26 characters).
MAX_KEY_CHARS = 100


def parse_set(item: str) -> tuple[str, Any]:
    """Parse one ``--set KEY=VALUE``; VALUE is TOML, a bare word is a string."""
    if "=" not in item:
        raise UserError(f"--set {item!r}: expected KEY=VALUE, e.g. switch.eps_tol=0.05")
    key, text = (s.strip() for s in item.split("=", 1))
    if not key:
        raise UserError(f"--set {item!r}: the key is empty")
    if len(key) > MAX_KEY_CHARS:
        raise UserError(f"--set: a key of {len(key):,} characters is no parameter (keys are "
                        "dotted names like switch.eps_tol)")
    try:
        get_spec(key)
        # Validated later, with the other values (cross-field rules), by Params.replace.
        return key, presets.parse_value(text, key, validate=False)
    except ParamError as exc:
        raise UserError(f"--set {exc}") from None


def apply_overrides(params: Params, sets: Sequence[str], duration: float | None) -> Params:
    updates = dict(parse_set(s) for s in sets)
    if duration is not None:
        updates["sim.duration"] = duration
    if not updates:
        return params
    try:
        return params.replace(updates)
    except ParamError as exc:
        raise UserError(str(exc)) from None


def check_output(path: str | None, flag: str, suffixes: tuple[str, ...]) -> Path | None:
    """Validate an output path up front; a symbolic link is followed (its target is replaced)."""
    if path is None:
        return None
    p = Path(path)
    if p.suffix.lower() not in suffixes:
        raise UserError(f"{flag} {path}: the file must end in {' or '.join(suffixes)}")
    try:
        _check_writable(p, flag)
    except OSError as exc:     # e.g. ENAMETOOLONG
        raise UserError(f"{flag} {shown(path)}: {exc.strerror or exc}") from None
    return p


def _check_writable(p: Path, flag: str) -> None:
    target = resolve(p)
    via = f" (a link to '{shown(target)}')" if p.is_symlink() else ""
    parent = target.parent
    if not parent.is_dir():
        raise UserError(f"{flag} {shown(p)}{via}: folder '{shown(parent)}' does not exist")
    if target.is_dir():
        raise UserError(f"{flag} {shown(p)}{via}: is a folder")
    try:
        writable_target(p)
    except NotARegularFile:
        kind = "a symbolic link that loops" if not target.exists() else \
            file_kind(target.stat().st_mode)
        raise UserError(f"{flag} {shown(p)}{via}: is {kind}, not a regular file (an output "
                        "only ever replaces a regular file)") from None
    if not os.access(parent, os.W_OK):
        raise UserError(f"{flag} {shown(p)}{via}: folder '{shown(parent)}' is not writable "
                        f"({_why_unwritable(parent)})")
    if target.exists() and not os.access(target, os.W_OK):
        raise UserError(f"{flag} {shown(p)}{via}: the file is not writable (no permission)")


def _why_unwritable(folder: Path) -> str:
    try:
        if os.statvfs(folder).f_flag & os.ST_RDONLY:
            return "read-only file system"
    except OSError:
        pass
    return "no permission"


def check_port(port: int | None, flag: str) -> None:
    if port is not None and not 1 <= port <= 65535:
        raise UserError(f"{flag} {port}: a port must be in 1 … 65535")


#: Samples one ``clmpc run`` may have unless ``CLMPC_MAX_SAMPLES`` says otherwise: a
#: streaming headless run holds about 64 bytes per sample (the simulation's time and command
#: tables), so about 0.7 GB at this budget (docs/reliability.md).
DEFAULT_MAX_SAMPLES = 10_000_000
BUDGET_ENV = "CLMPC_MAX_SAMPLES"


def sample_budget() -> int:
    """The sample budget: ``$CLMPC_MAX_SAMPLES`` or :data:`DEFAULT_MAX_SAMPLES`."""
    text = os.environ.get(BUDGET_ENV, "").strip()
    if not text:
        return DEFAULT_MAX_SAMPLES
    try:
        value = int(text.replace("_", "")) if len(text) <= 20 else -1
    except ValueError:
        value = -1
    if value < 1:
        raise UserError(f"{BUDGET_ENV}={text}: expected a whole number of samples >= 1, "
                        f"e.g. {BUDGET_ENV}=50000000")
    return value


def check_sample_budget(params: Params, runs: int = 1) -> int:
    """Refuse up front a command whose ``runs`` runs of ``params`` exceed the sample budget.

    Returns the budget. The count is sim.duration / sim.dt + 1 per run.
    """
    n, budget = sample_count(params), sample_budget()
    if n * runs > budget:
        each = f" in each of {runs} runs" if runs > 1 else ""
        raise UserError(
            f"sim.duration = {params['sim.duration']:g} s at sim.dt = {params['sim.dt']:g} s is "
            f"{n:,} samples{each}, over the sample budget of {budget:,} ({BUDGET_ENV}); raise "
            f"sim.dt, shorten the run (--duration) or set {BUDGET_ENV} higher")
    return budget


def load_preset(name: str) -> Params:
    try:
        return presets.load(name)
    except ParamError as exc:
        raise UserError(str(exc)) from None
