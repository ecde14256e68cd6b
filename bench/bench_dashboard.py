"""Benchmark the live dashboard with 0, 1 and 5 headless browsers connected.

For each number of browsers (tabs of the system Chromium, ``/usr/bin/chromium``, each in its
own browser context; never a downloaded browser) it measures:

- **real time at 1×**: simulated seconds per wall-clock second over a window, and how often
  the runner fell behind by more than its ``max_lag`` and dropped the backlog (slips);
- **fastest speed**: the same rate with the speed set to as fast as possible;
- **slider latency**: from the ``keydown`` event in the page (a key press on the p_max slider
  thumb) to the first simulation step that uses the new value, at 1× and again while the run
  plays as fast as it can (the issue's "a click lands within 200 ms at any speed");
- **websocket bytes/s per client**: everything the server sent on each websocket while
  playing at 1× (counted in the server: viser's client keeps its websocket in a web worker,
  which Playwright's websocket events do not see).

The dashboard runs in this process. Usage::

    python bench/bench_dashboard.py [--clients 0,1,5] [--window 8] [--presses 8]

Note that headless Chromium renders WebGL in software (SwiftShader): on a small machine the
browsers and the simulation compete for the same cores.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import socket
import statistics
import sys
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from clmpc_app.config import presets
from clmpc_app.core.records import StepRecord
from clmpc_app.dashboard import Dashboard
from clmpc_app.runner import SPEED_FASTEST, Runner

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run",
                 "--disable-quic"]
VIEWPORT = {"width": 1280, "height": 800}
SLIDER_LABEL = "p_max slider"


@dataclass
class Result:
    """Figures for one number of connected browsers."""

    clients: int
    realtime_rate: float
    slips: int
    fastest_rate: float
    latency_ms_p50: float
    latency_ms_max: float
    bytes_per_s_mean: float
    bytes_per_s_max: float
    fastest_latency_ms_p50: float = math.nan
    fastest_latency_ms_max: float = math.nan


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class SendCounter:
    """Counts the bytes the websocket server sends, per connection."""

    def __init__(self) -> None:
        self.sent: dict[int, int] = {}
        self._lock = threading.Lock()

    def install(self) -> None:
        from websockets.asyncio.server import ServerConnection

        original = ServerConnection.send
        counter = self

        async def send(conn: Any, message: Any, *args: Any, **kwargs: Any) -> None:
            with counter._lock:
                counter.sent[id(conn)] = counter.sent.get(id(conn), 0) + len(message)
            await original(conn, message, *args, **kwargs)

        ServerConnection.send = send  # type: ignore[method-assign]

    def snapshot(self) -> dict[int, int]:
        with self._lock:
            return dict(self.sent)


COUNTER = SendCounter()


class Tab:
    """One browser tab on the dashboard."""

    def __init__(self, browser: Any, url: str) -> None:
        self.context = browser.new_context(viewport=VIEWPORT)
        self.page = self.context.new_page()
        self.page.goto(url)
        self.page.wait_for_function(
            "() => !document.body.innerText.includes('Connecting...')", timeout=60_000)
        self.page.get_by_text(re.compile(r"^t = \d+\.\d\d s · ")).wait_for(timeout=60_000)

    def close(self) -> None:
        self.context.close()


class StepWatch:
    """Runner subscriber: wall time of the first step whose p_max differs from ``value``."""

    def __init__(self) -> None:
        self.value = math.nan
        self.changed_at: float | None = None
        self._lock = threading.Lock()

    def arm(self, value: float) -> None:
        with self._lock:
            self.value, self.changed_at = value, None

    def __call__(self, rec: StepRecord) -> None:
        if self.changed_at is None and rec.p_max != self.value:
            with self._lock:
                if self.changed_at is None and rec.p_max != self.value:
                    self.changed_at = time.time()


def rate_over(runner: Runner, seconds: float) -> tuple[float, int]:
    """Simulated seconds per wall second over ``seconds``, and the slips in that time."""
    s0, w0 = runner.snapshot(), time.monotonic()
    time.sleep(seconds)
    s1, w1 = runner.snapshot(), time.monotonic()
    return (s1.t - s0.t) / (w1 - w0), s1.slips - s0.slips


def slider_latencies(tab: Tab, runner: Runner, watch: StepWatch, presses: int) -> list[float]:
    """Key presses on the p_max slider; latency from keydown to the first step using it."""
    page = tab.page
    label = page.locator("label").filter(has_text=re.compile(f"^{re.escape(SLIDER_LABEL)}$"))
    if not label.first.is_visible():                  # open its folder (once)
        page.get_by_text("Limits", exact=True).first.click()
    uid = label.first.get_attribute("for")
    thumb = page.locator(f'[id="{uid}"] [role="slider"]')
    thumb.wait_for(timeout=10_000)
    page.evaluate("() => document.addEventListener('keydown', () => "
                  "{ window.__keydown = Date.now(); }, true)")
    thumb.focus()
    out = []
    for i in range(presses):
        watch.arm(runner.sim_params["limits.p_max"])
        thumb.press("ArrowRight" if i % 2 == 0 else "ArrowLeft")
        deadline = time.monotonic() + 5.0
        while watch.changed_at is None and time.monotonic() < deadline:
            time.sleep(0.001)
        keydown = page.evaluate("() => window.__keydown") / 1000.0
        if watch.changed_at is not None:
            out.append((watch.changed_at - keydown) * 1e3)
        time.sleep(0.3)
    return out


def measure(clients: int, browser: Any, window: float, presses: int) -> Result:
    params = presets.load("paper").replace({"sim.duration": 3600.0})
    runner = Runner(params, playing=True)
    watch = StepWatch()
    runner.records.subscribe(watch)
    dash = Dashboard(runner, port=free_port())
    runner.start()
    tabs: list[Tab] = []
    try:
        tabs = [Tab(browser, dash.url) for _ in range(clients)]
        time.sleep(2.0)
        sent0 = COUNTER.snapshot()
        w0 = time.monotonic()
        realtime, slips = rate_over(runner, window)
        elapsed = time.monotonic() - w0
        sent1 = COUNTER.snapshot()
        per_client = [(n - sent0.get(conn, 0)) / elapsed for conn, n in sent1.items()
                      if n > sent0.get(conn, 0)] if tabs else []
        latencies = slider_latencies(tabs[0], runner, watch, presses) if tabs else []
        runner.set_speed(SPEED_FASTEST)
        time.sleep(0.5)
        fastest, _ = rate_over(runner, min(window, 4.0))
        fast_latencies = slider_latencies(tabs[0], runner, watch, presses) if tabs else []
        runner.set_speed(1.0)
    finally:
        for tab in tabs:
            tab.close()
        runner.stop()
        dash.stop()
    return Result(
        clients, realtime, slips, fastest,
        statistics.median(latencies) if latencies else math.nan,
        max(latencies) if latencies else math.nan,
        statistics.fmean(per_client) if per_client else math.nan,
        max(per_client) if per_client else math.nan,
        statistics.median(fast_latencies) if fast_latencies else math.nan,
        max(fast_latencies) if fast_latencies else math.nan)


def table(results: list[Result]) -> str:
    def f(x: float, spec: str) -> str:
        return "—" if math.isnan(x) else format(x, spec)

    head = ("browsers", "1× measured", "slips", "fastest", "slider p50", "slider max",
            "ws/client mean", "ws/client max", "slider p50 fastest", "slider max fastest")
    rows = [head] + [(
        str(r.clients), f(r.realtime_rate, ".3f") + "×", str(r.slips),
        f(r.fastest_rate, ".1f") + "×", f(r.latency_ms_p50, ".0f") + " ms",
        f(r.latency_ms_max, ".0f") + " ms", f(r.bytes_per_s_mean / 1e3, ".0f") + " kB/s",
        f(r.bytes_per_s_max / 1e3, ".0f") + " kB/s", f(r.fastest_latency_ms_p50, ".0f") + " ms",
        f(r.fastest_latency_ms_max, ".0f") + " ms") for r in results]
    widths = [max(len(row[i]) for row in rows) for i in range(len(head))]
    lines = [" | ".join(c.rjust(w) for c, w in zip(row, widths, strict=True)) for row in rows]
    lines.insert(1, "-+-".join("-" * w for w in widths))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--clients", default="0,1,5", help="comma-separated browser counts")
    ap.add_argument("--window", type=float, default=8.0, help="seconds per rate measurement")
    ap.add_argument("--presses", type=int, default=8, help="slider presses per measurement")
    ap.add_argument("--json", type=Path, help="also write the results as JSON")
    args = ap.parse_args(argv)
    counts = [int(c) for c in args.clients.split(",")]
    if not os.path.exists(CHROMIUM):
        print(f"error: {CHROMIUM} not found", file=sys.stderr)
        return 2
    from playwright.sync_api import sync_playwright

    COUNTER.install()
    results = []
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            for n in counts:
                results.append(measure(n, browser, args.window, args.presses))
                print(f"measured {n} browser(s)", file=sys.stderr, flush=True)
        finally:
            browser.close()
    print(f"clmpc dashboard benchmark ({os.cpu_count()} CPUs, headless Chromium, "
          f"{args.window:g} s windows)")
    print(table(results))
    if args.json:
        args.json.write_text(json.dumps([asdict(r) for r in results], indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
