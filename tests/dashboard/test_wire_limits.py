"""The connection-level guards, over real sockets against a real dashboard.

- message types the page does not send are refused before viser sees them
  (clmpc_app/dashboard/inbound.py): an upload naming a widget never becomes its value;
- frames are bounded: one just over :data:`MAX_FRAME`, many medium ones, upload parts; the
  server's RSS stays under a bound and HTTP answers within 1 s during and after;
- a bare TCP connect-and-close, or a slow request, is one log line at most, never a traceback
  (clmpc_app/dashboard/wslog.py); a repeated Host or Origin header is 400 / 403;
- ``parse_origin`` refuses wildcards and port 0; a Host with a user part or a path is refused.
"""

from __future__ import annotations

import http.client
import os
import socket
import threading
import time
from collections.abc import Iterator
from typing import Any

import msgspec
import psutil
import pytest
from helpers import bench_module, dashboard_on, free_port, wait_for
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from clmpc_app.dashboard import Dashboard
from clmpc_app.dashboard.guard import MAX_TEXT, OriginPolicy, parse_origin
from clmpc_app.dashboard.inbound import ALLOWED, MAX_FRAME, known_types

bench_load = bench_module("bench_load")
#: RSS the server may grow by while it is sent the frames of these tests (MB). Before the
#: limits a single 10 MB frame grew it by 659 MB.
RSS_BOUND_MB = 60


@pytest.fixture(scope="module")
def dash() -> Iterator[Dashboard]:
    with dashboard_on("paper", playing=False) as (_runner, d):
        yield d


def client(port: int) -> Any:
    return connect(f"ws://127.0.0.1:{port}", subprotocols=[bench_load.subprotocol()],
                   open_timeout=10, max_size=None, close_timeout=2)


def http_ok(port: int, timeout: float = 1.0) -> float:
    """Seconds the page took to answer (fails if not 200 within ``timeout``)."""
    start = time.monotonic()
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=timeout)
    try:
        conn.request("GET", "/")
        assert conn.getresponse().status == 200
    finally:
        conn.close()
    return time.monotonic() - start


def text_box(c: Any) -> str:
    return c.find("GuiTextMessage", "Preset name")


# ---------------------------------------------------------------------- message types
UNUSED = {
    "FileTransferStartUpload": dict(source_component_uuid="{uuid}", transfer_uuid="t1",
                                    filename="x.toml", mime_type="text/plain", part_count=0,
                                    size_bytes=0),
    "FileTransferPart": dict(source_component_uuid="{uuid}", transfer_uuid="t1",
                             part_index=0, content=b"x" * 1000),
    "ShareUrlRequest": {},
    "ShareUrlDisconnect": {},
    "GuiButtonHoldMessage": dict(uuid="{uuid}", frequency=10),
    "ScenePointerMessage": dict(event_type="click", ray_origin=(0, 0, 0),
                                ray_direction=(0, 0, 1), screen_pos=((0.5, 0.5),)),
    "LocalStorageGetItemResponseMessage": dict(value="x", error=None, request_uuid="r"),
}


def test_the_allow_list_is_what_the_page_sends() -> None:
    # measured by bench/bench_page_messages.py with a real page (values, buttons, the camera),
    # plus the forms' two messages: Enter in a typed box commits it at once
    # (test_dashboard_trust.py::test_enter_applies_at_once, which fails without them), and
    # the keyboard commands' trigger (test_browser_polish.py::test_5_…, which fails without)
    assert {"GuiUpdateMessage", "ViewerCameraMessage", "GuiFormSubmitMessage",
            "GuiFormDirtyMessage", "CommandTriggerMessage"} == ALLOWED
    assert known_types() > ALLOWED and set(UNUSED) <= known_types()


def test_every_unused_message_type_is_refused_and_the_dashboard_still_works(
        dash: Dashboard, capfd: pytest.CaptureFixture[str]) -> None:
    with bench_load.capture_faults() as faults, bench_load.WireClient(dash.url) as c:
        box = text_box(c)
        before = dash.guards.messages.refused
        for kind, fields in UNUSED.items():
            c.send(kind, **{k: v.format(uuid=box) if isinstance(v, str) else v
                            for k, v in fields.items()})
        assert wait_for(lambda: dash.guards.messages.refused == before + len(UNUSED), 5.0)
        assert dash.panel.presets.save_name.value == ""   # no UploadedFile became its value
        # the same connection still sets a widget ...
        c.send("GuiUpdateMessage", uuid=box, updates={"value": "still-works"})
        assert wait_for(lambda: dash.panel.presets.save_name.value == "still-works", 5.0)
        # ... and a preset load still reaches every widget (no subscriber was dropped)
        dash.runner.set_param("adaptive.gamma_w", 7.0)
        assert dash.panel.presets.load_preset("noisy")
        assert wait_for(lambda: dash.controls.controls["adaptive.gamma_w"].handles[0].value
                        == dash.runner.params["adaptive.gamma_w"] != 7.0, 5.0)
        c.drain()
    err = capfd.readouterr().err
    lines = [ln for ln in faults if "refused a" in ln and " message" in ln]
    assert len(lines) == len(UNUSED), err            # one line per type, first time
    assert "Traceback" not in err, err
    assert all("refused a" in f for f in faults), faults   # nothing else on stderr
    assert dash.runner.error is None


def test_a_value_nested_deeper_than_the_page_sends_is_refused_unread(dash: Dashboard) -> None:
    with bench_load.WireClient(dash.url) as c:
        before = dash.guards.messages.refused
        c.send("GuiUpdateMessage", uuid=text_box(c), updates={"value": [[]] * 50_000})
        assert wait_for(lambda: dash.guards.messages.refused == before + 1, 5.0)
        c.ws.ping().wait(5.0)                     # the connection stays open


# ---------------------------------------------------------------------- frame sizes
def test_the_longest_text_a_box_takes_fits_the_frame_limit(dash: Dashboard) -> None:
    longest = "😀" * MAX_TEXT                     # 400 086 bytes as the page sends it
    frame = bench_load.encode_message("GuiUpdateMessage", uuid="x" * 36,
                                      updates={"value": longest})
    assert len(frame) < MAX_FRAME
    with bench_load.WireClient(dash.url) as c:
        c.send("GuiUpdateMessage", uuid=text_box(c), updates={"value": longest})
        assert wait_for(lambda: dash.panel.presets.save_name.value == longest, 10.0)


class Hammer:
    """Runs ``send()`` on a thread while the test measures the server."""

    def __init__(self, send: Any) -> None:
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._run, args=(send,), daemon=True)
        self.thread.start()

    def _run(self, send: Any) -> None:
        try:
            send()
        except BaseException as exc:  # reported by the test
            self.error = exc


@pytest.fixture(scope="module")
def server_process() -> Iterator[tuple[int, psutil.Process]]:
    """``clmpc serve --paused`` in its own process (its RSS is the server's alone)."""
    import subprocess
    import sys

    port = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "clmpc_app", "serve", "--paused", "--port",
                             str(port)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            env={**os.environ, "PYTHONPATH": os.getcwd()})
    try:
        def up() -> bool:
            try:
                return http_ok(port, 1.0) >= 0
            except (OSError, AssertionError):   # not listening, or 403 while it starts
                return False

        assert wait_for(up, 60.0, 0.2), "clmpc serve did not start"
        yield port, psutil.Process(proc.pid)
    finally:
        proc.terminate()
        proc.communicate(timeout=30)


@pytest.mark.slow
def test_big_and_many_frames_keep_memory_bounded_and_http_answering(
        server_process: tuple[int, psutil.Process]) -> None:
    port, server = server_process
    empty_arrays = msgspec.msgpack.encode([[]] * (10 * 2**20))       # 10 MB, 10 M arrays
    just_over = bench_load.encode_message("GuiUpdateMessage", uuid="x",
                                          updates={"value": "a" * MAX_FRAME})
    medium = bench_load.encode_message("GuiUpdateMessage", uuid="x",
                                       updates={"value": "b" * 300_000})
    part = bench_load.encode_message("FileTransferPart", source_component_uuid=None,
                                     transfer_uuid="t", part_index=0,
                                     content=b"\0" * 400_000)
    rss0 = server.memory_info().rss / 2**20
    peak = [rss0]

    def closed_by(frame: bytes) -> int | None:
        with client(port) as ws:
            ws.send(frame)
            try:
                while True:
                    ws.recv(timeout=10)
            except ConnectionClosed as exc:
                return exc.rcvd.code if exc.rcvd is not None else None

    def flood(frame: bytes, n: int) -> None:
        with client(port) as ws:
            for _ in range(n):
                ws.send(frame)

    assert closed_by(empty_arrays) == 1009 and closed_by(just_over) == 1009
    peak.append(server.memory_info().rss / 2**20)
    for frame, n in ((medium, 200), (part, 200)):
        hammers = [Hammer(lambda f=frame, k=n // 4: flood(f, k)) for _ in range(4)]
        while any(h.thread.is_alive() for h in hammers):
            assert http_ok(port) < 1.0                      # during
            peak.append(server.memory_info().rss / 2**20)
        assert all(h.error is None for h in hammers), [h.error for h in hammers]
        assert http_ok(port) < 1.0                          # after
    peak.append(server.memory_info().rss / 2**20)
    assert max(peak) - rss0 < RSS_BOUND_MB, (rss0, max(peak))


@pytest.mark.slow
def test_a_flood_of_small_frames_and_slow_requests_leave_http_answering(
        dash: Dashboard) -> None:
    slow = []
    for _ in range(50):   # slowloris: half a request line each, never finished
        s = socket.create_connection(("127.0.0.1", dash.port), timeout=5)
        s.sendall(b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\n")
        slow.append(s)
    camera = bench_load.camera_message()
    hammers = [Hammer(lambda: _send_many(dash.port, camera, 5000)) for _ in range(2)]
    try:
        while any(h.thread.is_alive() for h in hammers):
            assert http_ok(dash.port) < 1.0
        assert all(h.error is None for h in hammers)
        assert http_ok(dash.port) < 1.0
    finally:
        for s in slow:
            s.close()


def _send_many(port: int, frame: bytes, n: int) -> None:
    with client(port) as ws:
        for _ in range(n):
            ws.send(frame)


# ---------------------------------------------------------------------- the log
@pytest.mark.slow
def test_bare_connects_are_one_line_each_then_counted(capfd: pytest.CaptureFixture[str]) -> None:
    with dashboard_on("paper", playing=False) as (_runner, d):   # no request served yet
        capfd.readouterr()
        for _ in range(200):
            socket.create_connection(("127.0.0.1", d.port), timeout=5).close()
        assert wait_for(lambda: d.guards.requests.failed == 200, 10.0)
        http_ok(d.port)
        for _ in range(100):
            socket.create_connection(("127.0.0.1", d.port), timeout=5).close()
        assert wait_for(lambda: d.guards.requests.failed == 300, 10.0)
        err = ""

        def logged() -> bool:   # the line is written just after the count
            nonlocal err
            err += capfd.readouterr().err
            return len(err.strip().splitlines()) >= 23

        wait_for(logged, 5.0)
    lines = err.strip().splitlines()
    assert "Traceback" not in err
    assert len(lines) == 20 + 3, err[-2000:]   # the first 20, then the 100th, 200th, 300th
    assert all("dropped a connection from 127.0.0.1:" in ln for ln in lines)


def raw_request(d: Dashboard, headers: list[tuple[str, str]]) -> tuple[int, bytes]:
    with socket.create_connection(("127.0.0.1", d.port), timeout=5) as s:
        s.sendall(("GET / HTTP/1.1\r\n" + "".join(f"{k}: {v}\r\n" for k, v in headers)
                   + "\r\n").encode())
        data = b""
        while b"\r\n\r\n" not in data:
            chunk = s.recv(4096)
            if not chunk:
                break
            data += chunk
    return int(data.split(b" ", 2)[1]), data


def test_a_repeated_host_or_origin_is_400_or_403_with_one_line(
        dash: Dashboard, capfd: pytest.CaptureFixture[str]) -> None:
    host = ("Host", f"127.0.0.1:{dash.port}")
    own = ("Origin", f"http://127.0.0.1:{dash.port}")
    capfd.readouterr()
    assert raw_request(dash, [host])[0] == 200
    assert raw_request(dash, [host, host])[0] == 400
    assert raw_request(dash, [host, own, own])[0] == 403
    assert raw_request(dash, [host, ("Accept-Encoding", "gzip"), ("Accept-Encoding", "x")])[0] \
        == 400
    _status, head = raw_request(dash, [host])
    assert b"content-security-policy" in head.lower()
    err = capfd.readouterr().err
    assert "Traceback" not in err and err.count("more than one") == 3, err


@pytest.mark.parametrize("host", ["evil.example@127.0.0.1:{port}", "127.0.0.1:{port}/evil",
                                  "127.0.0.1:{port} x", "127.0.0.1:{port}?a", "[::1", ""])
def test_a_host_with_a_user_path_or_junk_is_refused(dash: Dashboard, host: str) -> None:
    assert raw_request(dash, [("Host", host.format(port=dash.port))])[0] == 403


def test_host_forms_that_name_this_server_are_accepted() -> None:
    policy = OriginPolicy("127.0.0.1")
    policy.port = 8080
    for host in ("127.0.0.1:8080", "LOCALHOST:8080", " localhost:8080 "):
        assert policy.refusal(None, host) is None, host
    for host in ("evil@127.0.0.1:8080", "127.0.0.1:8080/x", "127.0.0.1:8080#", "127.0.0.1"):
        assert policy.refusal(None, host) is not None, host


@pytest.mark.parametrize("text, why", [("http://*", "no wildcard"), ("http://*.example", "no "
                                       "wildcard"), ("http://a.example:0", "port 0"),
                                       ("https://a.example:0/", "port 0"),
                                       ("http://a b.example", "not a host")])
def test_an_origin_with_a_wildcard_or_port_0_is_refused(text: str, why: str) -> None:
    with pytest.raises(ValueError, match=why):
        parse_origin(text)


@pytest.mark.slow
def test_clmpc_serve_refuses_a_wildcard_origin_in_one_line() -> None:
    import subprocess
    import sys

    for value in ("http://*", "http://a.example:0"):
        proc = subprocess.run([sys.executable, "-m", "clmpc_app", "serve", "--port",
                               str(free_port()), "--allow-origin", value],
                              capture_output=True, text=True, timeout=120,
                              env={**os.environ, "PYTHONPATH": os.getcwd()})
        assert proc.returncode == 2, proc.stderr
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: --allow-origin"), lines
