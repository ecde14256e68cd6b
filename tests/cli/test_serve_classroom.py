"""``clmpc serve --classroom`` as a user starts it: the two links, the token file, bad input."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

import pytest
from helpers import ROOT, free_port

#: each test starts `clmpc serve --classroom` in a subprocess
pytestmark = pytest.mark.slow

LINK = re.compile(r"^\s+(teacher|student): (http://\S+)$", re.M)


def clmpc(*args: str, timeout: float = 60) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-m", "clmpc_app", *args], capture_output=True,
                          text=True, timeout=timeout, env=env)


def start(*args: str) -> tuple[subprocess.Popen[str], dict[str, str]]:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-m", "clmpc_app", "serve", "--classroom",
                             "--paused", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)
    out = ""
    deadline = time.monotonic() + 60
    assert proc.stdout is not None
    while len(LINK.findall(out)) < 2:
        line = proc.stdout.readline()
        if not line or time.monotonic() > deadline:
            proc.kill()
            raise AssertionError(f"no links; stdout {out!r}, stderr {proc.communicate()[1]!r}")
        out += line
    return proc, dict(LINK.findall(out))


def stop(proc: subprocess.Popen[str]) -> tuple[int, str]:
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=30)
    return proc.returncode, err


def code(url: str) -> int:
    class NoRedirect(urllib.request.HTTPRedirectHandler):
        def redirect_request(self, *args: object, **kwargs: object) -> None:
            return None

    try:
        with urllib.request.build_opener(NoRedirect).open(url, timeout=10) as response:
            return int(response.status)
    except urllib.error.HTTPError as exc:
        return exc.code


def test_a_class_starts_with_two_links_and_a_token_file_keeps_them(tmp_path: Path) -> None:
    tokens = tmp_path / "class.json"
    port = free_port()
    proc, links = start("--port", str(port), "--token-file", str(tokens), "--max-private", "2")
    try:
        assert (tokens.stat().st_mode & 0o777) == 0o600
        kept = json.loads(tokens.read_text())
        assert links["teacher"].endswith(f"?token={kept['teacher']}")
        assert links["student"].endswith(f"?token={kept['student']}")
        assert code(links["teacher"]) == 303 and code(links["student"]) == 303
        bare = links["teacher"].split("?")[0]
        assert code(bare) == 403
        assert code(links["student"].split("?")[0]) == 403
    finally:
        rc, err = stop(proc)
    assert rc == 0
    assert kept["teacher"] not in err and kept["student"] not in err
    assert "refused a HTTP request for / to the teacher page" in err
    proc, again = start("--port", str(port), "--token-file", str(tokens))
    stop(proc)
    assert again == links
    proc, fresh = start("--port", str(port))
    stop(proc)
    assert fresh["teacher"] != links["teacher"] and fresh["student"] != links["student"]


@pytest.mark.parametrize(("args", "message"), [
    (["--max-private", "3"], "error: --max-private needs --classroom"),
    (["--token-file", "x.json"], "error: --token-file needs --classroom"),
    (["--classroom", "--max-private", "-1"], "error: --max-private must be from 0 to 64"),
    (["--classroom", "--record", "a.rrd"], "error: --record cannot be used with --classroom"),
])
def test_bad_classroom_options_are_one_line_and_status_2(args: list[str], message: str) -> None:
    done = clmpc("serve", *args)
    assert done.returncode == 2
    assert done.stderr.startswith(message) and done.stderr.count("\n") == 1, done.stderr


def test_a_token_file_others_can_read_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "class.json"
    path.write_text(json.dumps({"teacher": "a" * 43, "student": "b" * 43}))
    path.chmod(0o644)
    done = clmpc("serve", "--classroom", "--port", str(free_port()), "--token-file", str(path))
    assert done.returncode == 2
    assert done.stderr.startswith("error: --token-file:") and "chmod 600" in done.stderr
    assert done.stderr.count("\n") == 1


def test_a_class_may_listen_on_every_interface_without_the_warning() -> None:
    proc, links = start("--host", "0.0.0.0", "--port", str(free_port()))
    try:
        assert code(links["student"]) == 303          # the printed address answers
        assert code(links["student"].split("?")[0]) == 403
    finally:
        rc, err = stop(proc)
    assert rc == 0
    assert "warning: listening" not in err
