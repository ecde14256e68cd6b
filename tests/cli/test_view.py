"""``clmpc view FILE.rrd``: the rerun viewer installed with rerun-sdk, headless here (no
display: its web viewer on 127.0.0.1, the address printed, serving HTTP, stopped by
SIGTERM), and one ``error:`` line with exit status 2 for a file it cannot open."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import urllib.request
from pathlib import Path

import psutil
import pytest

from clmpc_app.cli.command import main
from clmpc_app.config import presets
from clmpc_app.core.closed_loop import run
from clmpc_app.outputs.recording import Recorder

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def rrd(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("view") / "short.rrd"
    params = presets.load("paper").replace({"sim.duration": 0.5})
    with Recorder.to_file(path, params) as rec:
        run(params, on_record=rec.log)
    return path


def _error(capsys: pytest.CaptureFixture[str]) -> str:
    out = capsys.readouterr()
    assert out.out == ""
    lines = out.err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), out.err
    return lines[0]


def test_missing_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["view", str(tmp_path / "none.rrd")]) == 2
    assert _error(capsys).endswith("none.rrd: no such file")


def test_a_folder(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["view", str(tmp_path)]) == 2
    assert _error(capsys).endswith(": not a file")


@pytest.mark.parametrize("content, why", [(b"", "empty"), (b"name,t\n1,2\n", "no rerun header")])
def test_not_a_recording(tmp_path: Path, capsys: pytest.CaptureFixture[str], content: bytes,
                         why: str) -> None:
    path = tmp_path / "x.rrd"
    path.write_bytes(content)
    assert main(["view", str(path)]) == 2
    assert _error(capsys).endswith(f"x.rrd: not a rerun recording (.rrd): {why}")


def test_unreadable_file(rrd: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str],
                         monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "locked.rrd"
    path.write_bytes(rrd.read_bytes())
    if os.geteuid() != 0:
        path.chmod(0)
    else:   # root reads any file: the open fails as it would for a user
        real_open = Path.open

        def denied(self: Path, *a: object, **k: object):
            if self == path:
                raise PermissionError(13, "Permission denied", str(self))
            return real_open(self, *a, **k)

        monkeypatch.setattr(Path, "open", denied)
    assert main(["view", str(path)]) == 2
    assert _error(capsys).endswith("locked.rrd: cannot read: Permission denied")


def _listening(procs: list[psutil.Process]) -> list:
    """The listening TCP sockets of ``procs`` (a process that ended meanwhile has none)."""
    out = []
    for p in procs:
        try:
            out += [c for c in p.net_connections("tcp") if c.status == psutil.CONN_LISTEN]
        except (psutil.NoSuchProcess, FileNotFoundError):
            continue
    return out


@pytest.mark.slow
def test_headless_opens_the_web_viewer_on_loopback(rrd: Path) -> None:
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    proc = subprocess.Popen([sys.executable, "-m", "clmpc_app", "view", str(rrd)], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()   # type: ignore[union-attr]
        m = re.fullmatch(r"rerun web viewer: (http://127\.0\.0\.1:(\d+)/\?url=rerun%2Bhttp"
                         r"%3A%2F%2F127\.0\.0\.1%3A(\d+)%2Fproxy&renderer=webgl)\n", line)
        assert m, line
        with urllib.request.urlopen(f"http://127.0.0.1:{m.group(2)}/", timeout=10) as resp:
            assert resp.status == 200
            assert b"<html" in resp.read(4096).lower()
        viewer = psutil.Process(proc.pid).children(recursive=True)
        assert viewer, "the rerun viewer runs as a child"
        ports = {c.laddr for c in _listening(viewer)}
        assert {int(m.group(2)), int(m.group(3))} <= {a.port for a in ports}
        assert {a.ip for a in ports} == {"127.0.0.1"}, "nothing listens beyond loopback"
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=20) == 0
        assert not any(p.is_running() and p.status() != psutil.STATUS_ZOMBIE for p in viewer)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
