"""Opening a recording in the rerun viewer installed with rerun-sdk (``clmpc view``).

The viewer is rerun-sdk's own ``rerun`` executable (package ``rerun_cli``): the native viewer
(``rerun FILE``) where a display exists, else its web viewer, ``rerun --web-viewer --bind
127.0.0.1 --web-viewer-port W --port G FILE``: both the HTTP server of the viewer (W) and
the gRPC server that streams the file to it (G) bind 127.0.0.1 only, on free ports.
"""

from __future__ import annotations

import os
import shutil
import socket
import sys
import time
from importlib import util
from pathlib import Path
from urllib.parse import quote

LOOPBACK = "127.0.0.1"
#: The first bytes of an ``.rrd`` file (rerun's file header).
RRD_MAGIC = (b"RRF2", b"RRF0", b"RRF1")


class ViewerError(RuntimeError):
    """The file cannot be opened in the viewer (one line, for the ``error:`` message)."""


def check_rrd(path: Path) -> Path:
    """``path`` if it is a readable rerun recording (by its header), else :class:`ViewerError`."""
    if not path.exists():
        raise ViewerError(f"{path}: no such file")
    if not path.is_file():
        raise ViewerError(f"{path}: not a file")
    try:
        with path.open("rb") as f:
            head = f.read(4)
    except OSError as exc:
        raise ViewerError(f"{path}: cannot read: {exc.strerror or exc}") from None
    if head not in RRD_MAGIC:
        why = "empty" if not head else "no rerun header"
        raise ViewerError(f"{path}: not a rerun recording (.rrd): {why}")
    return path


def rerun_executable() -> str:
    """The ``rerun`` executable that comes with rerun-sdk (else the one on PATH)."""
    spec = util.find_spec("rerun_cli")
    if spec is not None and spec.origin:
        exe = Path(spec.origin).parent / ("rerun.exe" if os.name == "nt" else "rerun")
        if exe.is_file():
            return str(exe)
    found = shutil.which("rerun")
    if found is None:
        raise ViewerError("the rerun viewer is not installed (pip install rerun-sdk)")
    return found


def has_display() -> bool:
    """Whether a native window can open (macOS and Windows always; X11 / Wayland if set)."""
    if sys.platform in ("darwin", "win32"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def free_port() -> int:
    """A TCP port free on 127.0.0.1 now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((LOOPBACK, 0))
        return int(s.getsockname()[1])


def wait_listening(port: int, timeout_s: float, alive: object = None) -> bool:
    """Wait until something listens on 127.0.0.1:``port``; False after ``timeout_s`` or once
    ``alive()`` (if given) is false."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            s.settimeout(0.2)
            if s.connect_ex((LOOPBACK, port)) == 0:
                return True
        if callable(alive) and not alive():
            return False
        time.sleep(0.05)
    return False


def viewer_url(web_port: int, grpc_port: int) -> str:
    """The web viewer's address with the file's stream to open."""
    stream = quote(f"rerun+http://{LOOPBACK}:{grpc_port}/proxy", safe="")
    return f"http://{LOOPBACK}:{web_port}/?url={stream}&renderer=webgl"


def native_command(path: Path) -> list[str]:
    """The native viewer on ``path``."""
    return [rerun_executable(), str(path)]


def web_command(path: Path, web_port: int, grpc_port: int) -> list[str]:
    """The web viewer on ``path``, both servers bound to 127.0.0.1."""
    return [rerun_executable(), "--web-viewer", "--bind", LOOPBACK, "--web-viewer-port",
            str(web_port), "--port", str(grpc_port), "--renderer", "webgl", str(path)]
