"""``clmpc sweep --scheduler ADDRESS`` where ADDRESS is not a Dask scheduler (issue 21, item 6).

The client is the real command in a subprocess with a real ``distributed``: no mocks. An HTTP
server (``http.server`` on 127.0.0.1, in a thread) accepts the connection and never answers
Dask's handshake, which held the client for 996 s; a closed port, schemes that are no Dask
scheme, ``tls://`` without certificates. Each must be one ``error:`` line, exit status 2,
within the connect timeout, with no sweep folder left and no "Exception ignored" at exit.
"""

from __future__ import annotations

import http.server
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

#: each test starts a sweep in a subprocess or waits on a socket
pytestmark = pytest.mark.slow

pytest.importorskip("distributed")

SWEEP = """\
name = "sched"
base = "paper"
[set]
"sim.duration" = 1.0
[grid]
"sim.seed" = [1, 2]
"""

#: What a process start and the distributed import may take on a busy 2-core machine, s.
SLACK = 20.0


class Server:
    """A real HTTP server on 127.0.0.1; ``connected`` is set when a client connects."""

    def __init__(self) -> None:
        connected = self.connected = threading.Event()

        class Handler(http.server.SimpleHTTPRequestHandler):
            def setup(self) -> None:
                connected.set()
                super().setup()

            def log_message(self, *args: object) -> None:
                pass

        self.httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.httpd.daemon_threads = True
        self.port = self.httpd.server_address[1]
        self.thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)
        self.thread.start()

    def close(self) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()


@pytest.fixture
def http_server() -> Iterator[Server]:
    server = Server()
    yield server
    server.close()


def closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def env(**extra: str) -> dict[str, str]:
    out = {k: v for k, v in os.environ.items() if not k.startswith("DASK_DISTRIBUTED__COMM")}
    return {**out, **extra}


def start(tmp_path: Path, address: str, *args: str, **extra: str) -> subprocess.Popen:
    file = tmp_path / "s.toml"
    file.write_text(SWEEP)
    return subprocess.Popen([sys.executable, "-m", "clmpc_app", "sweep", str(file), "--out",
                             str(tmp_path / "out"), "--scheduler", address, *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=env(**extra))


def refused(tmp_path: Path, address: str, expected: str | tuple[str, ...], timeout: float = 2.0,
            **extra: str) -> None:
    """The command with ``address`` is one error line with ``expected``, exit 2, in time."""
    t0 = time.monotonic()
    proc = start(tmp_path, address, "--connect-timeout", f"{timeout:g}", **extra)
    try:
        out, err = proc.communicate(timeout=timeout + 2 * SLACK)
    finally:
        proc.kill()
    elapsed = time.monotonic() - t0
    assert proc.returncode == 2, err
    assert err.startswith("error: --scheduler ") and err.count("\n") == 1, err
    assert any(e in err for e in ([expected] if isinstance(expected, str) else expected)), err
    assert "Exception ignored" not in err and "Traceback" not in err
    assert not out
    assert elapsed < timeout + SLACK, elapsed
    assert not (tmp_path / "out").exists(), "a sweep folder was left behind"


def test_an_http_server_is_not_a_scheduler(tmp_path, http_server):
    refused(tmp_path, f"tcp://127.0.0.1:{http_server.port}",
            "no Dask scheduler answered within 2 s (--connect-timeout)")
    assert http_server.connected.is_set()   # it did connect: the handshake got no answer


def test_an_http_address_is_an_unknown_scheme(tmp_path, http_server):
    refused(tmp_path, f"http://127.0.0.1:{http_server.port}",
            "unknown scheme 'http'; a Dask scheduler listens on tcp://, tls://, ws://, wss://")
    assert not http_server.connected.is_set()   # refused before connecting


def test_a_closed_port(tmp_path):
    # distributed retries a refused connection; on a loaded machine the deadline may end it
    refused(tmp_path, f"tcp://127.0.0.1:{closed_port()}",
            ("cannot connect to a Dask scheduler (OSError: Timed out trying to connect",
             "no Dask scheduler answered within 2 s"))


@pytest.mark.parametrize("address, expected", [
    ("x://foo", "unknown scheme 'x'"),
    ("ucx://127.0.0.1:8786", "unknown scheme 'ucx'"),
    ("inproc://127.0.0.1/1/2", "an inproc:// scheduler lives inside one Python process"),
    ("tcp://", "no host"),
    ("localhost:8786", "expected an address like tcp://HOST:8786"),
])
def test_schemes_that_are_not_dask_schemes_are_refused_up_front(tmp_path, address, expected):
    refused(tmp_path, address, expected)


def test_tls_without_certificates_is_a_clear_error(tmp_path, http_server):
    refused(tmp_path, f"tls://127.0.0.1:{http_server.port}",
            "tls:// needs the client's certificates; set distributed.comm.tls.ca-file")
    missing = str(tmp_path / "missing.pem")
    refused(tmp_path, f"tls://127.0.0.1:{http_server.port}",
            "cannot load the TLS certificates of the Dask configuration (FileNotFoundError",
            DASK_DISTRIBUTED__COMM__TLS__CA_FILE=missing,
            DASK_DISTRIBUTED__COMM__TLS__CLIENT__CERT=missing)
    assert not http_server.connected.is_set()


def test_sigterm_while_connecting_ends_the_sweep_at_once(tmp_path, http_server):
    proc = start(tmp_path, f"tcp://127.0.0.1:{http_server.port}", "--connect-timeout", "300")
    try:
        assert http_server.connected.wait(2 * SLACK), "the client never connected"
        time.sleep(0.3)   # into the handshake, which waits for an answer
        t0 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        _out, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert time.monotonic() - t0 < 5.0
    assert proc.returncode == 130, err
    assert err == "interrupted by SIGTERM before any run finished; nothing was written\n", err
    assert not (tmp_path / "out").exists()


def test_the_connect_timeout_is_checked():
    from clmpc_app.cli.command import main

    for bad in ("0", "-1", "nan", "3601"):
        assert main(["sweep", "x.toml", "--scheduler", "tcp://h:1", "--connect-timeout",
                     bad]) == 2
