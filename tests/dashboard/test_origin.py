"""The dashboard's origin check (:class:`clmpc_app.dashboard.guard.OriginPolicy`), with a real
viser server on 127.0.0.1 and real websocket and HTTP clients that claim other origins.

A web page the user visits can open ``ws://127.0.0.1:PORT`` from the user's browser; the
browser then sends the page's ``Origin``. Only the dashboard's own origin (and
``--allow-origin`` values) may connect; everything else gets 403 before any state is sent.
"""

from __future__ import annotations

import subprocess
import sys
import urllib.error
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import pytest
from helpers import bench_module, free_port
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from clmpc_app.config import presets
from clmpc_app.dashboard import Dashboard
from clmpc_app.dashboard.guard import OriginPolicy, parse_origin
from clmpc_app.runner import Runner

ROOT = Path(__file__).resolve().parents[2]
bench_load = bench_module("bench_load")


@pytest.fixture(scope="module")
def dash() -> Iterator[Dashboard]:
    runner = Runner(presets.load("paper")).start()
    d = Dashboard(runner, port=free_port(), allow_origins=["https://proxy.example"])
    yield d
    runner.stop()
    d.stop()


def ws_url(d: Dashboard) -> str:
    return f"ws://127.0.0.1:{d.port}"


def handshake(d: Dashboard, origin: str | None, host: str | None = None) -> list[dict]:
    """Connect claiming ``origin`` (and ``host``); return the messages of the replay."""
    headers = {"Host": host} if host else None
    with connect(ws_url(d), origin=origin, additional_headers=headers,  # type: ignore[arg-type]
                 subprotocols=[bench_load.subprotocol()], open_timeout=10,  # type: ignore[list-item]
                 max_size=None) as ws:
        messages: list[dict] = []
        while not any(m.get("type") == "ReplayDoneMessage" for m in messages):
            messages += bench_load.decode_frame(ws.recv(timeout=10))  # type: ignore[arg-type]
        return messages


def http_status(d: Dashboard, headers: dict[str, str]) -> int:
    req = urllib.request.Request(d.url, headers=headers)
    try:
        with urllib.request.urlopen(req, timeout=10) as resp:
            return resp.status
    except urllib.error.HTTPError as exc:
        return exc.code


@pytest.mark.parametrize("origin", ["http://evil.example", "http://127.0.0.1.evil.example",
                                    "null", "http://127.0.0.1:1", "https://127.0.0.1:{port}",
                                    "http://proxy.example"])
def test_a_foreign_origin_gets_403_and_no_state(dash: Dashboard, origin: str,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    origin = origin.format(port=dash.port)
    refused = dash.origins.refused
    with pytest.raises(InvalidStatus) as info:
        handshake(dash, origin)
    assert info.value.response.status_code == 403
    assert b"status" not in info.value.response.body  # a plain refusal, no state
    assert dash.origins.refused == refused + 1
    assert "refused a websocket connection" in capsys.readouterr().err


def test_the_dashboards_own_origins_get_the_whole_state(dash: Dashboard) -> None:
    for origin in (f"http://127.0.0.1:{dash.port}", f"http://localhost:{dash.port}",
                   "https://proxy.example", None):  # None: not a browser (a script)
        messages = handshake(dash, origin)
        texts = [bench_load.status_of(m) for m in messages]
        assert any(texts), origin  # the status line is part of the state


def test_a_dns_rebinding_page_is_refused_by_its_host(dash: Dashboard) -> None:
    # evil.example resolving to 127.0.0.1: the page's origin and Host are its own name
    evil = f"evil.example:{dash.port}"
    with pytest.raises(InvalidStatus):
        handshake(dash, f"http://{evil}", host=evil)
    with pytest.raises(InvalidStatus):
        handshake(dash, None, host=evil)
    assert http_status(dash, {"Host": evil}) == 403
    assert http_status(dash, {"Host": "proxy.example"}) == 200  # an --allow-origin host


def test_the_http_page_refuses_foreign_origins_and_serves_its_own(dash: Dashboard) -> None:
    assert http_status(dash, {}) == 200
    assert http_status(dash, {"Origin": f"http://localhost:{dash.port}"}) == 200
    assert http_status(dash, {"Origin": "http://evil.example"}) == 403


def test_refusals_are_logged_once_per_origin_then_counted() -> None:
    lines: list[str] = []
    policy = OriginPolicy("127.0.0.1", log=lines.append)
    assert policy.refusal(None, "127.0.0.1:8080") == "the server is still starting"
    policy.port = 8080
    for _ in range(150):
        assert not policy.check("http://evil.example", "127.0.0.1:8080", "test")
    assert policy.check("http://localhost:8080", "localhost:8080", "test")
    assert policy.refused == 150 and len(lines) == 2  # the first one, then the 100th
    assert "http://127.0.0.1:8080" in lines[0] and "--allow-origin" in lines[0]


def test_origins_by_listening_address() -> None:
    def own(host: str) -> tuple[str, ...]:
        policy = OriginPolicy(host)
        policy.port = 9000
        return policy.origins()

    assert own("127.0.0.1") == ("http://127.0.0.1:9000", "http://localhost:9000")
    assert "http://[::1]:9000" in own("::1") and "http://localhost:9000" in own("localhost")
    assert own("192.168.1.5") == ("http://192.168.1.5:9000",)
    assert "http://127.0.0.1:9000" in own("0.0.0.0") and len(own("0.0.0.0")) > 3


@pytest.mark.parametrize(("text", "normal"), [
    ("http://Proxy.Example", "http://proxy.example:80"),
    ("https://proxy.example/", "https://proxy.example:443"),
    ("http://[::1]:8080", "http://[::1]:8080"),
])
def test_allowed_origins_are_normalized(text: str, normal: str) -> None:
    assert parse_origin(text) == normal


@pytest.mark.parametrize("text", ["proxy.example", "ftp://x", "http://x/path", "http://u@x",
                                  "http://x:99999", "*", ""])
def test_an_allowed_origin_must_be_an_origin(text: str) -> None:
    with pytest.raises(ValueError, match="is not an origin"):
        parse_origin(text)


@pytest.mark.slow
def test_clmpc_serve_refuses_a_bad_allow_origin() -> None:
    proc = subprocess.run([sys.executable, "-m", "clmpc_app", "serve", "--port",
                           str(free_port()), "--allow-origin", "evil.example"],
                          capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: --allow-origin")
    assert "Traceback" not in proc.stderr
