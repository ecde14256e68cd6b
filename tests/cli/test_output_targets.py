"""An output only ever replaces a regular file: a link to a device, a FIFO or a socket, a
FIFO itself, or a link that loops is refused up front with one ``error:`` line (exit 2),
before the run, and the node is left as it was (issue: outputs replaced devices).

Every node is made in the test's own temporary folder (``os.mknod`` of a character device
with the numbers of ``/dev/null``, ``os.mkfifo``, a bound Unix socket), never the machine's
own ``/dev``.
"""

from __future__ import annotations

import os
import socket
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from clmpc_app.support import atomic

FLAGS = [("--metrics", "m.json"), ("--export", "e.npz"), ("--export", "e.csv"),
         ("--record", "r.rrd")]


def make_node(kind: str, folder: Path) -> Path:
    """A device, FIFO or socket named ``node`` in ``folder``."""
    node = folder / "node"
    if kind == "char device":
        try:
            os.mknod(node, stat.S_IFCHR | 0o666, os.makedev(1, 3))
        except PermissionError:
            pytest.skip("making a device node needs CAP_MKNOD (root outside a restricted "
                        "container)")
    elif kind == "FIFO":
        os.mkfifo(node)
    else:
        sock = socket.socket(socket.AF_UNIX)
        sock.bind(str(node))
        sock.close()
    return node


def run_cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "clmpc_app", *args], capture_output=True,
                          text=True, timeout=120, cwd=cwd)


@pytest.mark.parametrize("kind, word", [("char device", "a character device"),
                                        ("FIFO", "a FIFO (named pipe)"),
                                        ("socket", "a socket")])
@pytest.mark.parametrize("flag, name", FLAGS)
def test_a_link_to_a_node_that_is_no_regular_file_is_refused_up_front(kind, word, flag, name,
                                                                      tmp_path):
    node = make_node(kind, tmp_path)
    mode = os.lstat(node).st_mode
    link = tmp_path / name
    link.symlink_to(node)
    proc = run_cli("run", "paper", "--duration", "1", "--quiet", flag, str(link), cwd=tmp_path)
    assert proc.returncode == 2, proc
    assert proc.stderr.count("\n") == 1 and proc.stderr.startswith("error: "), proc.stderr
    assert f"{flag} {link} (a link to '{node}'): is {word}, not a regular file" in proc.stderr
    assert os.lstat(node).st_mode == mode, "the node was replaced"
    assert link.is_symlink() and sorted(p.name for p in tmp_path.iterdir()) == \
        sorted(["node", name]), "something was written beside them"


@pytest.mark.parametrize("flag, name", FLAGS)
def test_a_fifo_given_directly_is_refused_and_stays_a_fifo(flag, name, tmp_path):
    fifo = tmp_path / name
    os.mkfifo(fifo)
    proc = run_cli("run", "paper", "--duration", "1", "--quiet", flag, str(fifo), cwd=tmp_path)
    assert proc.returncode == 2 and "is a FIFO (named pipe), not a regular file" in proc.stderr
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode)


@pytest.mark.parametrize("flag, name", FLAGS)
def test_a_link_that_loops_is_refused_and_named_so(flag, name, tmp_path):
    a, b = tmp_path / name, tmp_path / f"other{Path(name).suffix}"
    a.symlink_to(b)
    b.symlink_to(a)
    proc = run_cli("run", "paper", "--duration", "1", "--quiet", flag, str(a), cwd=tmp_path)
    assert proc.returncode == 2 and "is a symbolic link that loops" in proc.stderr, proc
    assert a.is_symlink() and b.is_symlink()


def test_every_writer_refuses_what_is_not_a_regular_file(tmp_path):
    """The check is in the writers themselves (AtomicFile, the export's parts folder, the
    recorder), not only in the command line's up-front check."""
    from clmpc_app.config import presets
    from clmpc_app.outputs import export
    from clmpc_app.outputs.recording import Recorder

    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    for name in ("m.json", "e.npz", "e.csv", "r.rrd"):
        (tmp_path / name).symlink_to(fifo)
    with pytest.raises(atomic.NotARegularFile, match="FIFO"):
        atomic.write_text_atomic(tmp_path / "m.json", "{}")
    for name in ("e.npz", "e.csv"):
        with pytest.raises(atomic.NotARegularFile, match="FIFO"):
            export.ColumnWriter(tmp_path / name).write({"t": [0.0]})
    with pytest.raises(atomic.NotARegularFile, match="FIFO"):
        Recorder.to_file(tmp_path / "r.rrd", presets.load("paper"))
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode)
    assert sorted(p.name for p in tmp_path.iterdir()) == \
        ["e.csv", "e.npz", "fifo", "m.json", "r.rrd"], "a temporary file was left"


def test_a_regular_file_through_a_link_is_still_replaced(tmp_path):
    target = tmp_path / "real.json"
    target.write_text("old")
    (tmp_path / "link.json").symlink_to(target)
    assert atomic.write_text_atomic(tmp_path / "link.json", "new") == target
    assert target.read_text() == "new" and (tmp_path / "link.json").is_symlink()
