"""Faults through the dashboard runner, with a real viser server on 127.0.0.1, a real rerun
file recording (``Recorder.to_file`` adopted by the panel, as ``clmpc serve --record`` does)
and plain websocket clients speaking viser's protocol (``bench/bench_load.py``'s
:class:`WireClient`):

- a divergence, failed QPs and an exception in the simulation thread are each provoked and
  shown to be handled: the run pauses with a visible message (runner, panel, a browser that
  was watching, a browser that connects afterwards), the event is in the recording, the server
  keeps serving, and Reset (pressed through the websocket) recovers;
- nothing the dashboard or a recording does leaves the machine: a client's share-URL request
  opens no tunnel, every socket is on loopback, and rerun starts no analytics.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import time
import urllib.request
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import helpers
import psutil
import pytest
from helpers import bench_module

from clmpc_app.config import presets
from clmpc_app.core.closed_loop import Simulation
from clmpc_app.core.params import Params
from clmpc_app.core.records import MODE_MPC, Event, StepRecord
from clmpc_app.dashboard import Dashboard
from clmpc_app.dashboard.status_view import status_text
from clmpc_app.outputs.recording import Recorder, load_recording
from clmpc_app.runner import SPEED_FASTEST, Runner

ROOT = Path(__file__).resolve().parents[2]
LOOPBACK_IPS = {"127.0.0.1", "::1", "::ffff:127.0.0.1"}




WireClient = bench_module("bench_load").WireClient


free_port = helpers.free_port


def wait_for(pred: Callable[[], Any], timeout: float = 10.0) -> Any:
    return helpers.wait_for(pred, timeout, 0.01)


@dataclass
class Served:
    runner: Runner
    dash: Dashboard
    path: Path
    records: list[StepRecord] = field(default_factory=list)
    notices: list[Event] = field(default_factory=list)
    clients: list[Any] = field(default_factory=list)

    @property
    def ws_url(self) -> str:
        return f"ws://127.0.0.1:{self.dash.port}"

    def client(self) -> Any:
        c = WireClient(self.ws_url)
        self.clients.append(c)
        return c

    def events(self, kind: str) -> list[Event]:
        return [e for r in self.records for e in r.events if e.kind == kind]


@pytest.fixture
def serve(tmp_path: Path) -> Iterator[Callable[..., Served]]:
    """Start a paused runner, its dashboard and a file recording; stop them afterwards."""
    made: list[Served] = []

    def start(params: Params, speed: float = SPEED_FASTEST) -> Served:
        runner = Runner(params, playing=False, speed=speed).start()
        dash = Dashboard(runner, port=free_port())
        path = tmp_path / "session.rrd"
        dash.panel.recording.adopt_recording(Recorder.to_file(path, runner.params), path)
        s = Served(runner, dash, path)
        made.append(s)
        runner.records.subscribe(s.records.append)
        runner.notices.subscribe(s.notices.append)
        return s

    yield start
    for s in made:
        for c in s.clients:
            c.close()
        s.runner.stop()
        s.dash.stop()
        assert not s.runner.alive


def watch(s: Served) -> Any:
    """A client that is connected (and listed by the server) before the fault."""
    watcher = s.client()
    assert wait_for(lambda: len(s.dash.server.get_clients()) == 1, 5.0)
    return watcher


def check_paused_visibly(s: Served, watcher: Any, text: str) -> Any:
    """The run is paused by an error containing ``text``, and every view says so.

    Returns a client connected after the fault.
    """
    runner, panel = s.runner, s.dash.panel
    snap = runner.snapshot()
    assert snap.error is not None and text in snap.error, snap.error
    assert not snap.playing and runner.alive
    assert runner.play() is False  # refused until Reset
    # the side panel: message line and event log (UI thread, 10 Hz)
    assert wait_for(lambda: text in panel.messages.line.content and "press Reset" in
                    panel.messages.line.content, 5.0), panel.messages.line.content
    events = panel.event_log.events
    assert wait_for(lambda: text in events.content, 5.0), events.content
    # the browser that was watching got a "Simulation paused" notification and the message
    assert watcher.pump(lambda c: any(
        n.get("title") == "Simulation paused" and text in n.get("body", "")
        for n in c.notifications), 5.0), watcher.notifications
    assert watcher.pump(lambda c: any(text in h for h in c.html()), 5.0)
    # the server keeps serving: a new browser gets the page and the whole state, error shown
    with urllib.request.urlopen(s.dash.url, timeout=10) as resp:
        assert resp.status == 200
    late = s.client()
    assert any(text in h and "press Reset" in h for h in late.html()), late.html()
    status = status_text(runner.snapshot())
    assert late.pump(lambda c: c.status() == status, 5.0), (late.status(), status)
    return late


def reset_through_the_browser(s: Served, client: Any, speed: float) -> None:
    """Press Reset and then Play on ``client``; the run restarts at t = 0 and plays."""
    runner, panel = s.runner, s.dash.panel
    generation = runner.snapshot().generation
    client.click(client.button("Reset"))
    assert wait_for(lambda: runner.snapshot().generation == generation + 1, 5.0)
    assert runner.wait_applied()
    snap = runner.snapshot()
    assert snap.error is None and snap.t == 0.0 and snap.step == 0 and not snap.playing
    # the error message is cleared (a recording may say at once which file the new run
    # goes to: that is information, not the stale error)
    line = panel.messages.line
    assert "⚠" not in line.content and "press Reset" not in line.content, line.content
    assert client.pump(lambda c: c.status() == "t = 0.00 s · adaptive" and not any(
        "press Reset" in h for h in c.html()), 5.0), (client.status(), client.html())
    runner.set_speed(speed)
    client.click(client.button("Play"))
    assert wait_for(lambda: runner.snapshot().playing, 5.0)
    assert wait_for(lambda: runner.snapshot().t > 0.3, 10.0)
    assert runner.error is None
    assert client.pump(lambda c: (c.status_time() or 0.0) > 0.0, 5.0)


def recorded(s: Served) -> tuple[Any, Any]:
    """Close the recording; return (the run that failed, the run after Reset)."""
    s.runner.pause()
    assert s.runner.wait_applied()
    s.dash.panel.recording.stop_recording()
    first = load_recording(s.path)
    second_path = s.path.with_name("session-run2.rrd")
    assert second_path.is_file(), sorted(p.name for p in s.path.parent.iterdir())
    return first, load_recording(second_path)


# ---------------------------------------------------------------- the three faults
def test_divergence_pauses_visibly_is_recorded_and_reset_recovers(serve) -> None:
    # the baseline controller with W(0) = 0 cannot hold the wing rock: diverges at ~2.8 s
    s = serve(presets.load("paper").replace({"controller": "baseline"}))
    watcher = watch(s)
    s.runner.play()
    assert wait_for(lambda: s.runner.error is not None, 10.0)
    snap = s.runner.snapshot()
    assert snap.diverged and 2.0 < snap.t < 4.0
    (event,) = s.events("divergence")
    assert event.level == "ERROR" and snap.error == event.text
    late = check_paused_visibly(s, watcher, "divergence: state left its bounds")
    reset_through_the_browser(s, late, speed=1.0)
    failed, after = recorded(s)
    logged = [e for e in failed.events() if "divergence" in e.text]
    assert [(e.level, e.step) for e in logged] == [("ERROR", event.step)]
    angle = failed.scalars("/roll/angle")
    assert angle.step[-1] == event.step - 1  # every sample up to the divergence
    assert after.scalars("/roll/angle").step[0] == 0
    assert any("restarted at t = 0" in e.text for e in after.events())


@pytest.mark.slow
def test_failed_qps_are_counted_logged_recorded_and_the_run_continues(serve) -> None:
    # 10 ADMM iterations (100 on the cold retry) are too few: once in MPC mode (switch at
    # 26.93 s, pinned by the Savitzky-Golay estimator) most QPs fail; no fallback to the
    # adaptive law, so every failure holds the last input.
    s = serve(presets.load("paper").replace({"mpc.max_iter": 10, "sim.duration": 40.0,
                                             "adaptive.derivative": "smoother",
                                             "switch.qp_fallback": 0}))
    s.runner.play()
    assert wait_for(lambda: s.runner.snapshot().t > 32.0, 30.0)
    s.runner.pause()
    assert s.runner.wait_applied()
    snap = s.runner.snapshot()
    failures = s.events("qp_failure")
    assert snap.qp_failures > 10 and len(failures) == snap.qp_failures
    assert all(e.level == "WARN" and "holding the last feasible input" in e.text
               for e in failures)
    # handled, not fatal: no error, the run went on in MPC mode within the input limits
    assert s.runner.error is None and not snap.diverged
    assert s.records[-1].t > failures[0].t + 4.0
    mpc = [r for r in s.records if r.mode == MODE_MPC]
    assert mpc and all(-600.0 - 1e-9 <= r.delta <= 600.0 + 1e-9 for r in mpc)
    assert wait_for(lambda: "QP failure" in s.dash.panel.event_log.events.content, 5.0)
    late = s.client()
    status = status_text(s.runner.snapshot())  # the panel follows at plot_hz (10 Hz)
    assert late.pump(lambda c: c.status() == status, 5.0) and status.endswith("· MPC")
    s.runner.play()  # and it plays on to the end
    assert wait_for(lambda: s.runner.snapshot().finished, 30.0)
    failures = s.events("qp_failure")
    snap = s.runner.snapshot()
    assert s.runner.error is None and len(failures) == snap.qp_failures
    reset_through_the_browser(s, late, speed=1.0)
    failed, _after = recorded(s)
    logged = [e for e in failed.events() if "QP failure" in e.text]
    assert len(logged) == snap.qp_failures and {e.level for e in logged} == {"WARN"}
    assert [e.step for e in logged] == [e.step for e in failures]


@pytest.mark.patches_core
@pytest.mark.slow
def test_exception_in_the_simulation_thread_is_shown_recorded_and_reset_recovers(
        serve, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    step = Simulation.step
    armed = [True]

    def flaky(self: Simulation) -> StepRecord:
        if armed[0] and self.k == 50:
            armed[0] = False
            raise FloatingPointError("injected fault")
        return step(self)

    monkeypatch.setattr(Simulation, "step", flaky)
    s = serve(presets.load("paper"), speed=1.0)
    watcher = watch(s)
    s.runner.play()
    assert wait_for(lambda: s.runner.error is not None, 10.0)
    message = "simulation error at t = 0.50 s: FloatingPointError: injected fault"
    assert s.runner.error == message and s.runner.snapshot().step == 50
    assert [(n.kind, n.level, n.text) for n in s.notices] == [("error", "ERROR", message)]
    err = capsys.readouterr().err
    assert "clmpc runner: " + message in err and "Traceback" in err  # not a silent death
    late = check_paused_visibly(s, watcher, message)
    reset_through_the_browser(s, late, speed=1.0)
    assert not armed[0] and s.runner.error is None
    failed, after = recorded(s)
    logged = [e for e in failed.events() if message in e.text]
    assert [(e.level, e.step) for e in logged] == [("ERROR", 50)]
    assert failed.scalars("/roll/angle").step[-1] == 49
    assert after.scalars("/roll/angle").step[0] == 0 and len(after.scalars("/roll/angle").step)


_RACE = """
import sys
sys.path.insert(0, {bench!r})
from bench_load import WireClient, _wait
from clmpc_app.config import presets
from clmpc_app.dashboard import Dashboard
from clmpc_app.dashboard.status_view import status_text
from clmpc_app.runner import Runner

runner = Runner(presets.load("paper")).start()
dash = Dashboard(runner, port={port})
client = WireClient(f"ws://127.0.0.1:{{dash.port}}")
assert _wait(lambda: dash.server.get_clients(), 5.0)
stale = list(dash.server.get_clients().values())
client.close()
assert _wait(lambda: not dash.server.get_clients(), 5.0)
for handle in stale:  # what notify_all does for a client that left meanwhile
    handle.add_notification("Switch to MPC", "t = 26.92 s", auto_close_seconds=6.0)
dash.panel.messages.notify_all("Simulation paused", "no clients left", "red")
WireClient(f"ws://127.0.0.1:{{dash.port}}").close()  # still serving
runner.stop()
dash.stop()
print("raced")
"""


@pytest.mark.slow
def test_a_notification_racing_a_disconnect_prints_nothing() -> None:
    """notify_all takes the client list, then notifies each client; one may leave in between
    (the load benchmark met it about once a minute) and viser then warned on stderr.

    Run in a fresh interpreter, as ``clmpc serve`` runs: pytest replaces the warning filters
    around every test.
    """
    code = _RACE.format(bench=str(ROOT / "bench"), port=free_port())
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=60, cwd=ROOT)
    assert proc.returncode == 0 and "raced" in proc.stdout, proc.stderr
    assert proc.stderr == "", proc.stderr


# ---------------------------------------------------------------- nothing leaves the machine
def test_a_clients_share_url_request_opens_no_tunnel(
        serve, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    import viser._viser

    tunnels: list[tuple[Any, ...]] = []

    class NoTunnel:  # a guard, so that a regression is caught here and never reaches out
        def __init__(self, *args: Any, **kwargs: Any) -> None:
            tunnels.append(args)
            raise ConnectionRefusedError("tests never open a share tunnel")

    monkeypatch.setattr(viser._viser, "ViserTunnel", NoTunnel)
    s = serve(presets.load("paper"), speed=1.0)
    s.runner.play()
    client = s.client()
    client.send("ShareUrlRequest")  # what the (hidden) share button would send
    err: list[str] = []

    def handled() -> bool:
        err.append(capsys.readouterr().err)
        # refused by the message allow-list before viser sees it (dashboard/inbound.py)
        return bool(tunnels) or "refused a ShareUrlRequest message" in "".join(err)

    assert wait_for(handled, 5.0), "the share request was never handled"
    assert tunnels == [], "viser tried to open a public share tunnel"
    t0 = client.status_time() or 0.0
    assert client.pump(lambda c: (c.status_time() or 0.0) > t0 + 0.3, 5.0)  # still serving
    assert tunnels == []
    assert client.seen["ShareUrlUpdated"] == 0 and s.runner.error is None


def _ip(addr: Any) -> str | None:
    return addr.ip if addr else None


def test_a_recorded_dashboard_session_uses_only_loopback_sockets(serve) -> None:
    s = serve(presets.load("paper"))
    live = Recorder.serve_grpc(0, s.runner.params)
    detach = s.dash.attach_recorder(live)
    try:
        s.client()
        s.runner.play()
        me = psutil.Process()
        seen: set[tuple[str, str | None, str]] = set()
        # watched until the stream has carried a second of the run (however slow the
        # machine), not for a fixed wall-clock time
        deadline = time.monotonic() + 60.0
        while s.runner.snapshot().t <= 1.0 and time.monotonic() < deadline:
            for c in me.net_connections(kind="inet"):
                seen.add((c.laddr.ip, _ip(c.raddr), c.status))
            time.sleep(0.1)
        for c in me.net_connections(kind="inet"):
            seen.add((c.laddr.ip, _ip(c.raddr), c.status))
        assert s.runner.error is None and s.runner.snapshot().t > 1.0
    finally:
        detach()
        live.close()
    listening = {ip for ip, _r, status in seen if status == psutil.CONN_LISTEN}
    assert listening and listening <= LOOPBACK_IPS, seen
    assert {ip for ip, _r, _s in seen} <= LOOPBACK_IPS, seen
    assert {r for _l, r, _s in seen if r} <= LOOPBACK_IPS, seen


_INET = re.compile(r'inet_addr\("([^"]+)"\)|inet_pton\(AF_INET6, "([^"]+)"\)')


def _strace_works() -> bool:
    if shutil.which("strace") is None:
        return False
    probe = subprocess.run(["strace", "-f", "-qq", "-e", "trace=none", "true"],
                           capture_output=True, timeout=20)
    return probe.returncode == 0


@pytest.mark.slow
@pytest.mark.parametrize("command", ["run", "serve"])
def test_no_telemetry_and_no_connection_off_the_machine(command: str, tmp_path: Path) -> None:
    """``clmpc run --record`` and ``clmpc serve --record --rerun-port`` in a fresh home.

    The rerun viewer and CLI write ``~/.config/rerun/analytics.json`` and a session file
    under ``~/.local/share/rerun/analytics`` as soon as their analytics start; the rerun SDK
    as the project uses it (file and gRPC-server sinks) must not. Where strace works, every
    connect() / sendto() of the process tree must also target loopback.
    """
    home = tmp_path / "home"
    home.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("CI", "RERUN", "RERUN_STRICT")}
    env.update(HOME=str(home), XDG_CONFIG_HOME=str(home / ".config"),
               XDG_DATA_HOME=str(home / ".local" / "share"),
               XDG_CACHE_HOME=str(home / ".cache"), CLMPC_PRESET_DIR=str(tmp_path / "presets"))
    rrd = tmp_path / "out.rrd"
    cli = [sys.executable, "-m", "clmpc_app"]
    if command == "run":
        cli += ["run", "paper", "--duration", "5", "--record", str(rrd), "--quiet"]
    else:
        cli += ["serve", "--paused", "--port", str(free_port()), "--rerun-port",
                str(free_port()), "--record", str(rrd)]
    trace = tmp_path / "strace.txt"
    traced = _strace_works()
    if traced:
        cli = ["strace", "-f", "-qq", "-e", "trace=connect,sendto,sendmsg", "-o", str(trace),
               *cli]
    proc = subprocess.Popen(cli, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            cwd=tmp_path, env=env)
    try:
        assert proc.stdout is not None
        if command == "serve":
            line = ""
            deadline = time.monotonic() + 60
            while "clmpc dashboard:" not in line and time.monotonic() < deadline:
                line = proc.stdout.readline()
                if not line and proc.poll() is not None:
                    break
            url = re.search(r"http://\S+", line)
            assert url, line
            with urllib.request.urlopen(url.group(0), timeout=10) as resp:
                assert resp.status == 200
            with WireClient(url.group(0)) as c:
                c.click(c.button("Play"))
                assert c.pump(lambda c: (c.status_time() or 0.0) > 0.5, 10.0)
            # SIGINT to clmpc itself (strace, if it runs it, blocks fatal signals)
            children = psutil.Process(proc.pid).children(recursive=True)
            target = next((p for p in children if "python" in p.name().lower()), None)
            (target or proc).send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, out
    assert "Traceback" not in out
    assert "/roll/angle" in load_recording(rrd).entities
    created = sorted(str(p.relative_to(home)) for p in home.rglob("*"))
    assert not [p for p in created if "rerun" in p], created
    if traced:
        text = trace.read_text()
        targets = {a or b for a, b in _INET.findall(text)}
        assert targets <= LOOPBACK_IPS, sorted(targets)
        if command == "serve":
            assert "127.0.0.1" in targets  # the trace did see the loopback traffic
