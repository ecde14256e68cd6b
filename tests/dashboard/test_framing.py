"""Clickjacking and the page's own policy (clmpc_app/dashboard/headers.py), in real Chromium.

Every HTTP response carries ``Content-Security-Policy`` (``frame-ancestors 'self'``) and
``X-Frame-Options: SAMEORIGIN``. A page served from another port that frames the dashboard
gets no dashboard in its frame; the dashboard itself loads and runs under the policy with no
CSP violation and no page error.
"""

from __future__ import annotations

import http.server
import re
import threading
import urllib.error
import urllib.request
from collections.abc import Iterator
from typing import Any

import pytest
from helpers import chromium, dashboard_on, free_port, require_chromium, wait_for

from clmpc_app.dashboard.headers import content_security_policy, script_hashes

VIEWPORT = {"width": 1366, "height": 768}


def headers_of(url: str, extra: dict[str, str] | None = None) -> tuple[int, Any]:
    try:
        with urllib.request.urlopen(urllib.request.Request(url, headers=extra or {}),
                                    timeout=10) as resp:
            return resp.status, resp.headers
    except urllib.error.HTTPError as exc:
        return exc.code, exc.headers


@pytest.fixture
def framing_site() -> Iterator[Any]:
    """An HTTP server on another port whose page frames the URL it is given."""
    port = free_port()
    pages: dict[str, bytes] = {}

    class Handler(http.server.BaseHTTPRequestHandler):
        def do_GET(self) -> None:
            body = pages.get(self.path, b"")
            self.send_response(200)
            self.send_header("Content-Type", "text/html")
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, *args: Any) -> None:
            pass

    server = http.server.ThreadingHTTPServer(("127.0.0.1", port), Handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()

    def frame(url: str) -> str:
        pages["/"] = (f'<html><body><h1>other site</h1><iframe id="f" src="{url}" '
                      'width="900" height="600"></iframe></body></html>').encode()
        return f"http://127.0.0.1:{port}/"

    try:
        yield frame
    finally:
        server.shutdown()
        server.server_close()


def test_every_response_carries_the_policy_and_x_frame_options() -> None:
    with dashboard_on("paper", playing=False) as (_runner, dash):
        for path, extra, status in (("/", {}, 200), ("/no-such-file", {}, 404),
                                    ("/", {"Origin": "http://evil.example"}, 403)):
            got, headers = headers_of(dash.url.rstrip("/") + path, extra)
            assert got == status, path
            assert headers["X-Frame-Options"] == "SAMEORIGIN"
            policy = headers["Content-Security-Policy"]
            assert policy == content_security_policy()
            assert "frame-ancestors 'self'" in policy and "default-src 'self'" in policy
            assert "'unsafe-inline'" not in policy.split("script-src", 1)[1].split(";")[0]


def test_the_script_hashes_cover_viser_s_page() -> None:
    from clmpc_app.dashboard.headers import INDEX

    hashes = script_hashes(INDEX.read_text(encoding="utf-8"))
    assert len(hashes) == 2 and all(h.startswith("'sha256-") for h in hashes)


@pytest.mark.browser
@pytest.mark.slow
def test_another_site_cannot_frame_the_dashboard(framing_site: Any) -> None:
    require_chromium()
    with dashboard_on("paper", playing=True) as (_runner, dash), chromium() as browser:
        page = browser.new_context(viewport=VIEWPORT).new_page()
        blocked: list[str] = []
        page.on("console", lambda m: blocked.append(m.text)
                if "frame-ancestors" in m.text or "X-Frame-Options" in m.text else None)
        page.goto(framing_site(dash.url))
        page.get_by_text("other site").wait_for(timeout=10_000)
        assert wait_for(lambda: blocked, 10.0), "Chromium did not refuse the frame"
        page.wait_for_timeout(1000)
        for frame in page.frames[1:]:
            text = frame.evaluate("() => document.body ? document.body.innerText : ''")
            assert not re.search(r"t = \d+\.\d{2} s", text), text
        assert dash.server.get_clients() == {}     # no dashboard connected from the frame


@pytest.mark.browser
@pytest.mark.slow
def test_the_dashboard_runs_under_its_policy_with_no_violation() -> None:
    require_chromium()
    with dashboard_on("paper", playing=True) as (runner, dash), chromium() as browser:
        page = browser.new_context(viewport=VIEWPORT).new_page()
        problems: list[str] = []
        page.on("console", lambda m: problems.append(m.text)
                if "Content Security Policy" in m.text else None)
        page.on("pageerror", lambda e: problems.append(str(e)))
        page.goto(dash.url)
        status = page.get_by_text(re.compile(r"^t = \d+\.\d{2} s")).first
        status.wait_for(timeout=30_000)
        first = status.inner_text()
        assert wait_for(lambda: status.inner_text() != first, 10.0)   # it runs and updates
        assert page.locator("canvas").count() >= 1                    # 3D view and charts
        page.get_by_role("button", name="Pause").click()
        assert wait_for(lambda: not runner.snapshot().playing, 10.0)  # it steers
        page.wait_for_timeout(1500)
        assert problems == []
        assert dash.guards.messages.refused == 0   # the page sends only allowed messages
