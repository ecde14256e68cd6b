"""Small helpers shared by the server and browser tests (imported as ``helpers``)."""

from __future__ import annotations

import importlib.util
import os
import shlex
import shutil
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from functools import cache
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[1]


def assert_same_metrics(got: dict[str, Any], want: dict[str, Any], rel: float = 1e-12,
                        skip: tuple[str, ...] = ()) -> None:
    """Two metrics documents agree: numbers (and lists of them) to ``rel``, NaN equal to NaN,
    everything else (strings, booleans, None) exactly. ``pytest.approx`` takes numbers only
    (since pytest 9.2 a string as its expected value is a TypeError), so the kinds are told
    apart here rather than handed to it."""
    assert got.keys() == want.keys(), sorted(set(got) ^ set(want))
    for key, value in want.items():
        if key in skip:
            continue
        assert_same_value(got[key], value, rel, key)


def assert_same_value(got: Any, want: Any, rel: float = 1e-12, where: Any = "") -> None:
    """One metrics value: see :func:`assert_same_metrics`."""
    if isinstance(want, bool) or want is None or isinstance(want, str):
        assert got == want and type(got) is type(want), (where, got, want)
    elif isinstance(want, int | float):
        assert isinstance(got, int | float) and not isinstance(got, bool), (where, got)
        assert got == pytest.approx(want, rel=rel, nan_ok=True), (where, got, want)
    elif isinstance(want, list | tuple):
        assert isinstance(got, list | tuple) and len(got) == len(want), (where, got, want)
        for i, (g, w) in enumerate(zip(got, want, strict=True)):
            assert_same_value(g, w, rel, (where, i))
    elif isinstance(want, dict):
        assert isinstance(got, dict), (where, got)
        assert_same_metrics(got, want, rel)
    else:
        raise AssertionError(f"{where}: cannot compare a {type(want).__name__}")


#: Ports :func:`free_port` hands out: below Linux's ephemeral range (32768–60999), so no
#: ``bind(port 0)`` anywhere on the machine is given one of them; one slice per xdist worker.
_PORT_BASE, _PORT_SLICE = 12000, 2000
_handed_out: set[int] = set()


def _worker_index() -> int:
    """0 for ``gw0`` (and without xdist), 1 for ``gw1``, …"""
    name = os.environ.get("PYTEST_XDIST_WORKER", "gw0")
    return int(name[2:]) if name[2:].isdigit() else 0


def free_port() -> int:
    """A port on 127.0.0.1 that nothing listens on now and that no other test of this run
    was given: from this worker's own slice of ports below the ephemeral range, never the
    same twice in a process, so a server started a moment later (a ``clmpc serve``
    subprocess) does not race another test or another xdist worker for it."""
    lo = _PORT_BASE + (_worker_index() % 10) * _PORT_SLICE
    start = lo + (os.getpid() * 7919) % _PORT_SLICE   # other runs on the machine start elsewhere
    for i in range(_PORT_SLICE):
        port = lo + (start - lo + i) % _PORT_SLICE
        if port not in _handed_out and port_is_free(port):
            _handed_out.add(port)
            return port
    raise RuntimeError(f"no free port in {lo}–{lo + _PORT_SLICE - 1}")


def port_is_free(port: int) -> bool:
    """True if a server could listen on ``port`` now (as a restarted server would)."""
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
            s.listen()
        except OSError:
            return False
    return True


def bench_module(name: str) -> ModuleType:
    """``bench/NAME.py`` as the module ``NAME`` (the benchmarks are no package)."""
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, ROOT / "bench" / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


#: Debian's Chromium; the tests never download a browser.
CHROMIUM = Path("/usr/bin/chromium")
#: Flags for a headless Chromium in this machine's closed network.
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run",
                 "--disable-quic"]


def clmpc_run_to(out: Path, flag: str, preset: str, duration: float, *sets: str) -> Path:
    """``clmpc run PRESET FLAG OUT --quiet`` in process for ``duration`` s with ``--set`` of
    each of ``sets`` (``--record``, ``--export``, ``--metrics``); returns ``out``."""
    from clmpc_app.cli.command import main

    args = ["run", preset, flag, str(out), "--quiet", "--set", f"sim.duration={duration}"]
    for s in sets:
        args += ["--set", s]
    assert main(args) == 0, args
    return out


def wait_for(pred: Callable[[], Any], timeout: float = 10.0, every: float = 0.01) -> Any:
    """Poll ``pred`` until it returns something truthy or ``timeout`` s pass; return its value."""
    deadline = time.monotonic() + timeout
    while True:
        value = pred()
        if value or time.monotonic() > deadline:
            return value
        time.sleep(every)


def browser_unavailable(reason: str) -> None:
    """Skip a browser test with ``reason`` — or fail it in CI, where browsers must run."""
    if os.environ.get("CI", "").lower() == "true":
        pytest.fail(f"browser tests must run in CI: {reason}")
    pytest.skip(reason)


def require_chromium() -> None:
    """Skip (or, in CI, fail) a browser test when Debian's Chromium is missing."""
    if not CHROMIUM.exists():
        browser_unavailable(f"{CHROMIUM} not found (Debian package 'chromium'; never "
                            "downloaded)")


@contextmanager
def served_dashboard(preset: str = "paper", dash_kw: dict[str, Any] | None = None,
                     **runner_kw: Any) -> Iterator[tuple[Any, Any]]:
    """A started :class:`Runner` on ``preset`` (``runner_kw``: ``playing``, ``speed``, …) and
    a :class:`Dashboard` serving it on a free port (``dash_kw``: more of its arguments), for
    a browser test; stopped afterwards. Skipped (failed in CI) without Chromium, before
    anything starts."""
    require_chromium()
    with dashboard_on(preset, dash_kw, **runner_kw) as served:
        yield served


@contextmanager
def served_with_run_records(preset: str = "paper", dash_kw: dict[str, Any] | None = None
                            ) -> Iterator[tuple[Any, Any, list[Any]]]:
    """:func:`served_dashboard`, paused, with the records of the current run: the list is
    emptied when a new run starts (its sample at t = 0)."""
    with served_dashboard(preset, dash_kw, playing=False) as (runner, dash):
        seen: list[Any] = []

        def keep(rec: Any) -> None:
            if rec.t == 0.0:
                seen.clear()
            seen.append(rec)

        unsubscribe = runner.records.subscribe(keep)
        try:
            yield runner, dash, seen
        finally:
            unsubscribe()


@contextmanager
def dashboard_on(preset: str = "paper", dash_kw: dict[str, Any] | None = None,
                 **runner_kw: Any) -> Iterator[tuple[Any, Any]]:
    """A started :class:`Runner` on ``preset`` and a :class:`Dashboard` serving it on a free
    port (no browser needed); stopped afterwards."""
    from clmpc_app.config import presets
    from clmpc_app.dashboard import Dashboard
    from clmpc_app.runner import Runner

    runner = Runner(presets.load(preset), **runner_kw).start()
    try:
        dash = Dashboard(runner, port=free_port(), **(dash_kw or {}))
    except BaseException:
        runner.stop()
        raise
    try:
        yield runner, dash
    finally:
        runner.stop()
        dash.stop()


@contextmanager
def chromium() -> Iterator[Any]:
    """A headless Debian Chromium driven by Playwright (skipped, or failed in CI, if either
    is missing)."""
    require_chromium()
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        browser_unavailable("playwright (python) is not installed")
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            yield browser
        finally:
            browser.close()


@contextmanager
def dashboard_page(url: str, viewport: dict[str, int]) -> Iterator[Any]:
    """A headless Chromium page on the dashboard at ``url``, once its status line shows."""
    import re

    with chromium() as browser:
        context = browser.new_context(viewport=viewport)
        page = context.new_page()
        page.goto(url)
        page.get_by_text(re.compile(r"^t = \d+\.\d{2} s")).first.wait_for(timeout=30_000)
        try:
            yield page
        finally:
            context.close()


def labelled_input(page: Any, label: str) -> Any:
    """The input a ``<label>`` with text ``label`` points to (its ``for`` attribute), or for
    a text input (whose ``<input>`` viser 1.1.1 gives another id: the parameters' number
    boxes since issue 22) the first input after the label."""
    uid = page.evaluate(
        """(label) => {
            for (const el of document.querySelectorAll('label')) {
                if (el.textContent.trim() === label) return el.getAttribute('for');
            }
            return null;
        }""", label)
    assert uid, f"no label {label!r}"
    own = page.locator(f'input[id="{uid}"]')
    if own.count():
        return own
    return page.locator(f'label[for="{uid}"]').locator("xpath=following::input[1]")


# ------------------------------------------------------------------ a full disk, for real
@cache
def namespace_prefix() -> tuple[str, ...] | None:
    """The ``unshare`` command line that gives a private mount namespace here, or None."""
    if shutil.which("unshare") is None:
        return None
    for prefix in (("unshare", "--user", "--map-root-user", "--mount"), ("unshare", "--mount")):
        probe = subprocess.run([*prefix, "sh", "-c", "mount -t tmpfs -o size=64k tmpfs /mnt "
                                "2>/dev/null || mount -t tmpfs -o size=64k tmpfs /tmp"],
                               capture_output=True, timeout=30)
        if probe.returncode == 0:
            return prefix
    return None


def in_small_tmpfs(mnt: Path, script: str, size: str) -> subprocess.CompletedProcess:
    """Run bash ``script`` with a fresh tmpfs of ``size`` mounted on ``mnt`` (as ``$D``)."""
    prefix = namespace_prefix()
    if prefix is None:
        pytest.skip("no private mount namespace here (unshare --user/--mount refused); the "
                    "same cases run with RLIMIT_FSIZE in the efbig variant")
    mnt.mkdir(exist_ok=True)
    body = f"set -u; D={shlex.quote(str(mnt))}; mount -t tmpfs -o size={size} tmpfs \"$D\"; " \
           + script
    return subprocess.run([*prefix, "bash", "-c", body], capture_output=True, text=True,
                          timeout=180)


#: Fill what is left of the tmpfs of :func:`in_small_tmpfs` (``$D``).
FULL = '(cat /dev/zero > "$D/fill") 2>/dev/null; '


def catches_sigterm(pid: int) -> bool:
    """True once process ``pid`` has installed a SIGTERM handler (Linux: SigCgt in
    /proc/PID/status), so a signal sent now is its own to handle, not the default kill."""
    import signal

    try:
        with open(f"/proc/{pid}/status") as fh:
            caught = next(int(line.split()[1], 16) for line in fh if line.startswith("SigCgt:"))
    except (OSError, StopIteration):
        return False
    return bool(caught >> (signal.SIGTERM - 1) & 1)
