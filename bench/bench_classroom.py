"""Load test of classroom mode (issue 26): a teacher's run, 30 students, private runs.

The classroom (the teacher's and the students' viser servers on 127.0.0.1, the teacher's
:class:`~clmpc_app.runner.Runner` playing ``paper`` at 1×, and ``--private`` private runs
forked from it, each playing at 1× on its own server) runs in this process. The students run
in a worker process (this file with ``--worker``), so their CPU and memory are not counted as
the server's: ``--students`` − 1 websocket clients that speak viser's wire protocol
(``bench_load.WireClient``, with the student cookie) and ``--browsers`` headless Chromium
pages (Debian's ``/usr/bin/chromium`` through Playwright) on the student link. One more
student client, in this process, measures how long a teacher's slider change (sent by a
teacher client over its websocket) takes to reach a following student's page.

Measured: the teacher's pace (simulated seconds per wall second while the class is
connected), each private run's pace, the slider-change-to-student latency (p50, p90, max),
the server's RSS and threads before and with the students (per student) and per private run,
and then ``--churn`` rounds of all the students connecting (full replay) and leaving, twice: the
threads and RSS must stay flat (the first set may raise the allocator's high-water mark, the
second must not grow it further).

Usage::

    python bench/bench_classroom.py [--students 30] [--browsers 3] [--private 10]
                                    [--seconds 20] [--changes 30] [--churn 10] [--json FILE]
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve()
ROOT = HERE.parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


def _bench_load() -> Any:
    spec = importlib.util.spec_from_file_location("bench_load", HERE.parent / "bench_load.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["bench_load"] = module
    spec.loader.exec_module(module)
    return module


bench_load = _bench_load()
MB = 1024 * 1024


def _rss_mb() -> float:
    import psutil

    return float(psutil.Process().memory_info().rss / MB)


def _pool_threads() -> int:
    """Worker threads of thread pools (viser runs callbacks on a pool of up to 32 per server
    that starts its threads on demand: they may appear during a churn, up to that bound)."""
    return sum(t.name.startswith("ThreadPoolExecutor-") for t in threading.enumerate())


def _threads() -> int:
    """Threads of this process (native ones included), less the pools' workers."""
    import psutil

    return int(psutil.Process().num_threads()) - _pool_threads()


# ---------------------------------------------------------------------- worker process
def churn_worker(url: str, cookie: str, clients: int, rounds: int) -> None:
    """Connect ``clients`` students (each reads the whole replay) and drop them, ``rounds``
    times; print one JSON line."""
    out: dict[str, Any] = {"connected": 0, "errors": []}
    for _ in range(rounds):
        held = []
        for _ in range(clients):
            try:
                held.append(bench_load.WireClient(url, headers={"Cookie": cookie}))
            except Exception as exc:  # counted, reported
                out["errors"].append(f"{type(exc).__name__}: {exc}"[:200])
        out["connected"] += len(held)
        for c in held:
            c.close()
    print(json.dumps(out), flush=True)


def _open_pages(url: str, cookie: str, browsers: int) -> tuple[Any, Any]:
    """``browsers`` Chromium pages on the student link, each showing the status line."""
    from playwright.sync_api import sync_playwright

    pw = sync_playwright().start()
    browser = pw.chromium.launch(executable_path=bench_load.CHROMIUM,
                                 args=bench_load.CHROMIUM_ARGS)
    link = url.rstrip("/") + "/?token=" + cookie.split("=", 1)[1]
    for _ in range(browsers):
        page = browser.new_context(viewport={"width": 1366, "height": 768}).new_page()
        page.goto(link)
        page.get_by_text(bench_load.STATUS_RE).first.wait_for(timeout=60_000)
    return pw, browser


def hold_worker(url: str, cookie: str, clients: int, browsers: int,
                private: list[tuple[str, str]]) -> None:
    """Hold ``clients`` students, ``browsers`` pages and one client on each ``private`` run
    (its URL and cookie) until stdin gives a line; print a JSON line when ready and one at
    the end."""
    stop = threading.Event()
    held: list[Any] = []
    out: dict[str, Any] = {"connected": 0, "errors": []}

    def drain(c: Any) -> None:
        """Receive every frame (not decoded: 39 decoding clients in one process fall
        behind the server, and a client that falls 20 s behind misses its pongs)."""
        while not stop.is_set():
            try:
                c.ws.recv(timeout=0.5)
            except TimeoutError:
                continue
            except Exception:
                return

    targets = [(url, cookie)] * clients + list(private)
    for where, head in targets:
        try:
            client = bench_load.WireClient(where, headers={"Cookie": head})
        except Exception as exc:
            out["errors"].append(f"{type(exc).__name__}: {exc}"[:200])
            continue
        held.append(client)   # read from at once: an unread client stops answering pings
        threading.Thread(target=drain, args=(client,), daemon=True).start()
    pw, browser = _open_pages(url, cookie, browsers) if browsers else (None, None)
    out["connected"] = len(held) + browsers
    print(json.dumps({"ready": True, **out}), flush=True)
    sys.stdin.readline()                 # the parent says when to leave
    stop.set()
    for c in held:
        c.close()
    if browser is not None:
        browser.close()
        pw.stop()
    print(json.dumps(out), flush=True)


def _spawn(args: list[str]) -> subprocess.Popen[str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.Popen([sys.executable, str(HERE), "--worker", *args], env=env,
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)


def _json_line(proc: subprocess.Popen[str]) -> dict[str, Any]:
    """The next JSON line a worker prints (other lines are shown and skipped)."""
    assert proc.stdout is not None
    while True:
        line = proc.stdout.readline()
        if not line:
            raise RuntimeError(f"the worker ended (status {proc.wait()}) before it was ready")
        if line.startswith("{"):
            return dict(json.loads(line))
        print(f"worker: {line.rstrip()}", file=sys.stderr)


def _pace(runner: Any, seconds: float) -> float:
    t0, w0 = runner.snapshot().t, time.monotonic()
    time.sleep(seconds)
    return (runner.snapshot().t - t0) / (time.monotonic() - w0)


def run_class(students: int = 30, browsers: int = 3, private: int = 10, seconds: float = 20.0,
              changes: int = 30, churn: int = 10, port: int = 18700) -> dict[str, Any]:
    """The measurements of the module docstring, as a dict."""
    from clmpc_app.config import presets
    from clmpc_app.core.params import SPEC_BY_KEY
    from clmpc_app.dashboard.classroom import Classroom
    from clmpc_app.dashboard.controls import slider_label
    from clmpc_app.dashboard.tokens import ClassTokens, new_token
    from clmpc_app.runner import Runner

    params = presets.load("paper").replace({"sim.duration": 3600.0})
    runner = Runner(params, playing=True).start()
    room = Classroom(runner, ClassTokens(new_token(), new_token()), port=port,
                     max_private=private + 1, private_timeout_s=3600.0, log=lambda line: None)
    result: dict[str, Any] = {"students": students, "browsers": browsers, "private": private}
    try:
        time.sleep(2.0)
        rss0, threads0 = _rss_mb(), _threads()
        runs = []
        for owner in range(private):
            run = room.fork(owner)
            assert not isinstance(run, str)
            run.runner.play()
            runs.append(run)
        time.sleep(2.0)
        rss1, threads1 = _rss_mb(), _threads()
        result["private_rss_mb_each"] = (rss1 - rss0) / max(1, private)
        result["private_threads_each"] = (threads1 - threads0) / max(1, private)
        cookie = f"{room.student_access.cookie}={room.student_access.token}"
        own = [(r.dashboard.url, f"{r.access.cookie}={r.access.token}") for r in runs]
        holder = _spawn(["hold", room.students.url, cookie, str(students - 1), str(browsers),
                         json.dumps(own)])
        assert holder.stdout is not None and holder.stdin is not None
        ready = _json_line(holder)
        for run in runs:
            run.runner.play()   # paused while nobody watched; now each has its student
        result["held"] = ready["connected"] + 1
        result["worker_errors"] = ready["errors"]
        teacher = bench_load.WireClient(room.teacher.url, headers={
            "Cookie": f"{room.teacher_access.cookie}={room.teacher_access.token}"})
        follower = bench_load.WireClient(room.students.url, headers={"Cookie": cookie})
        time.sleep(1.0)
        result["students_connected"] = room.students_connected()
        rss2, threads2 = _rss_mb(), _threads()
        connections = ready["connected"] + 2     # the worker's, the follower, the teacher
        result["connections"] = connections
        result["rss_mb_per_connection"] = (rss2 - rss1) / connections
        result["threads_per_connection"] = (threads2 - threads1) / connections
        import psutil

        proc = psutil.Process()
        cpu0, w0 = proc.cpu_times(), time.monotonic()
        label = slider_label(SPEC_BY_KEY["limits.p_max"])
        ut = teacher.find("GuiSliderMessage", label)
        us = follower.find("GuiSliderMessage", label)
        latencies = []
        pace_box: list[float] = []
        pacer = threading.Thread(target=lambda: pace_box.append(_pace(runner, seconds)))
        private_paces: list[float] = []
        t_priv = [(r.runner.snapshot().t, time.monotonic()) for r in runs]
        pacer.start()
        for i in range(changes):
            value = 60.0 + (i % 2) * 10.0 + i * 0.5
            teacher.drain()
            sent = time.perf_counter()
            teacher.send("GuiUpdateMessage", uuid=ut, updates={"value": value})
            if follower.pump(lambda c, v=value: c.values.get(us) == v, 5.0):
                latencies.append((time.perf_counter() - sent) * 1000.0)
            time.sleep(max(0.0, seconds / max(1, changes) - 0.05))
        pacer.join()
        for run, (t0, w0) in zip(runs, t_priv, strict=True):
            private_paces.append((run.runner.snapshot().t - t0) / (time.monotonic() - w0))
        cpu1 = proc.cpu_times()
        result["server_cpu_cores"] = (cpu1.user + cpu1.system - cpu0.user - cpu0.system) / (
            time.monotonic() - w0)
        result["teacher_pace"] = pace_box[0]
        result["private_pace_min"] = min(private_paces) if private_paces else None
        result["latency_ms_p50"] = statistics.median(latencies) if latencies else None
        result["latency_ms_p90"] = (statistics.quantiles(latencies, n=10)[-1]
                                    if len(latencies) >= 10 else None)
        result["latency_ms_max"] = max(latencies) if latencies else None
        result["changes_seen"] = f"{len(latencies)} of {changes}"
        result["teacher_measured_speed"] = runner.snapshot().measured_speed
        teacher.close()
        follower.close()
        holder.stdin.write("\n")
        holder.stdin.flush()
        holder.communicate(timeout=60)
        time.sleep(2.0)
        rss3, threads3 = _rss_mb(), _threads()
        marks = [(threads3, round(rss3, 1))]
        connections, errors = 0, []
        for _ in range(2):   # twice: the first may raise the allocator's high-water mark
            churner = _spawn(["churn", room.students.url, cookie, str(students), str(churn)])
            churned = json.loads(churner.communicate(timeout=900)[0].splitlines()[-1])
            connections += churned["connected"]
            errors += churned["errors"][:5]
            time.sleep(3.0)
            marks.append((_threads(), round(_rss_mb(), 1)))
        result["churn_connections"] = connections
        result["churn_errors"] = errors
        result["churn_threads"] = tuple(m[0] for m in marks)
        result["churn_pool_threads"] = _pool_threads()
        result["churn_rss_mb"] = tuple(m[1] for m in marks)
        result["rss_mb_base"] = round(rss0, 1)
        result["threads_base"] = threads0
    finally:
        runner.stop()
        room.stop()
    return result


def main(argv: list[str] | None = None) -> int:
    if argv is None:
        argv = sys.argv[1:]
    if argv[:2] == ["--worker", "hold"]:
        hold_worker(argv[2], argv[3], int(argv[4]), int(argv[5]),
                    [(u, c) for u, c in json.loads(argv[6])])
        return 0
    if argv[:2] == ["--worker", "churn"]:
        churn_worker(argv[2], argv[3], int(argv[4]), int(argv[5]))
        return 0
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--students", type=int, default=30)
    parser.add_argument("--browsers", type=int, default=3)
    parser.add_argument("--private", type=int, default=10)
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--changes", type=int, default=30)
    parser.add_argument("--churn", type=int, default=10)
    parser.add_argument("--json", metavar="FILE")
    args = parser.parse_args(argv)
    result = run_class(args.students, args.browsers, args.private, args.seconds, args.changes,
                       args.churn)
    for key, value in result.items():
        shown = f"{value:.3f}" if isinstance(value, float) else value
        print(f"{key:28s} {shown}")
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
