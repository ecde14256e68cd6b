"""Load test of the live dashboard: many clients connecting and disconnecting while it plays.

The dashboard (a real viser server on 127.0.0.1 and a real :class:`~clmpc_app.runner.Runner`
playing the paper preset at 1×) runs in this process. The clients run elsewhere, so that their
memory and CPU are not counted as the server's:

- ``--clients`` plain websocket clients (default 10) in a worker process (this file run with
  ``--worker``). They speak viser's wire protocol: the subprotocol ``viser-v<version>``, frames
  of zstd-compressed msgpack. First all of them connect and hold together until every one has
  received the full state (the replay, up to viser's ``ReplayDoneMessage``); then each loops:
  connect, read the replay, hold 0.2–1.5 s while reading the live status line, and leave in
  one of three ways (a clean close, a dropped TCP connection, or a close in the middle of the
  replay), until the time is up.
- ``--browsers`` headless Chromium pages (the system ``/usr/bin/chromium`` through Playwright,
  never a downloaded browser), each opening the dashboard, waiting for the status line, holding
  1–3 s and closing, in a loop. Requests that would leave 127.0.0.1 are aborted and counted.

Meanwhile a notifier pops a notification on every connected client twice a second (the path
the switch toasts take), and a monitor samples the server process: RSS, the runner's measured
speed, the number of connected clients, the chart trace and viser's broadcast buffer.
Server-side faults are collected throughout: uncaught thread exceptions, unraisable
exceptions, warnings, log records of level WARNING or above (websockets, asyncio, viser) and
anything written to stderr, plus the runner's error and the dashboard's UI-loop faults.

Afterwards a new client must still get the whole state and a live status line.

Usage::

    python bench/bench_load.py [--seconds 60] [--clients 10] [--browsers 1] [--json FILE]
                               [--compare clmrac,mrac,baseline] [--browser-nice 10]
    python bench/bench_load.py --resets 200 [--toggles 100] [--live]

``tests/dashboard/test_load.py`` runs a shorter version of :func:`run_load` with assertions.

``--resets N`` measures something else: a recorded dashboard (file recording, and with
``--live`` a rerun gRPC stream too) whose Reset button a websocket client presses N times,
then whose Record toggle it switches off and on ``--toggles`` times; the server's thread
count and RSS are sampled after a warm-up and at the end (:func:`run_resets`). It also
measures a bare ``rr.RecordingStream`` opened and disconnected in a loop, with and without
clmpc's :func:`clmpc_app.outputs.recording.streams.close_stream`.
``tests/dashboard/test_recording_leaks.py`` runs it with assertions.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import gc
import io
import json
import logging
import math
import os
import random
import re
import socket
import statistics
import subprocess
import sys
import threading
import time
import urllib.request
import warnings
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import msgspec
import websockets
import zstandard

HERE = Path(__file__).resolve()
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run",
                 "--disable-quic"]
STATUS_RE = re.compile(r"^t = (\d+\.\d{2}) s · (adaptive|MPC)$")
MB = 1024 * 1024


def subprotocol() -> str:
    """The websocket subprotocol viser's server accepts (it rejects other client versions)."""
    from importlib.metadata import version

    return f"viser-v{version('viser')}"


# ---------------------------------------------------------------------- viser wire format
_ZSTD = zstandard.ZstdDecompressor()


def decode_frame(frame: bytes) -> list[dict[str, Any]]:
    """The messages of one server-to-client frame.

    Layout (viser ``infra/_infra.py``, ``_message_producer``): 8 bytes decompressed size,
    8 bytes compressed size (little endian), the zstd-compressed msgpack
    ``{"messages": [...], ...}``, then raw binary buffers (not decoded here).
    """
    size = int.from_bytes(frame[:8], "little")
    compressed = int.from_bytes(frame[8:16], "little")
    inner = _ZSTD.decompress(frame[16:16 + compressed], max_output_size=size)
    return msgspec.msgpack.decode(inner)["messages"]


def encode_message(message_type: str, **fields: Any) -> bytes:
    """A client-to-server message: plain msgpack with a ``type`` key."""
    return msgspec.msgpack.encode({"type": message_type, **fields})


def camera_message() -> bytes:
    """The camera pose a browser sends once it shows the scene; viser lists a client in
    ``get_clients()`` (and sends it notifications) only after the first one."""
    return encode_message("ViewerCameraMessage", wxyz=(1.0, 0.0, 0.0, 0.0),
                          position=(3.0, 3.0, 3.0), fov=1.0, near=0.01, far=1000.0,
                          image_height=800, image_width=1280, look_at=(0.0, 0.0, 0.0),
                          up_direction=(0.0, 0.0, 1.0))


def status_of(message: dict[str, Any]) -> str | None:
    """The status-line text a message carries (a markdown create or update), else None."""
    if message.get("type") == "GuiMarkdownMessage":
        text = message.get("props", {}).get("_markdown")
    elif message.get("type") == "GuiUpdateMessage":
        text = message.get("updates", {}).get("_markdown")
    else:
        return None
    return text if isinstance(text, str) and STATUS_RE.match(text) else None


class WireClient:
    """A blocking viser client that keeps the GUI state it was sent, for tests.

    ``props[uuid]`` holds the latest properties of every GUI element (from its create message
    and every later ``GuiUpdateMessage``); ``types[uuid]`` its message type;
    ``containers[uuid]`` the uuid of the folder, tab or panel it sits in; ``values[uuid]`` the
    value of an input (from its create message and every later update);
    ``notifications`` every notification shown to this client; ``seen`` counts the messages
    received by type.

    Parameters
    ----------
    url
        ``ws://127.0.0.1:PORT`` (an ``http://`` URL is converted).
    timeout
        Seconds to wait for the replay of the full state.
    register
        Send a camera pose after the replay, as a browser does, so that the server lists
        this client and sends it notifications.
    headers
        More handshake headers (a classroom page's ``Cookie``).
    """

    def __init__(self, url: str, timeout: float = 20.0, register: bool = True,
                 headers: dict[str, str] | None = None) -> None:
        from websockets.sync.client import connect

        if url.startswith("http"):
            url = "ws" + url[4:]
        self.ws = connect(url.rstrip("/"), subprotocols=[subprotocol()],  # type: ignore[list-item]
                          max_size=None, open_timeout=timeout, close_timeout=2,
                          additional_headers=headers)
        self.props: dict[str, dict[str, Any]] = {}
        self.types: dict[str, str] = {}
        self.containers: dict[str, str | None] = {}
        self.values: dict[str, Any] = {}
        self.notifications: list[dict[str, Any]] = []
        self.seen: Counter[str] = Counter()
        self.replayed = False
        self.frames = 0
        if not self.pump(lambda c: c.replayed, timeout):
            self.close()
            raise TimeoutError(f"no complete state from {url} within {timeout:g} s")
        if register:
            self.ws.send(camera_message())

    def _apply(self, message: dict[str, Any]) -> None:
        kind = message.get("type", "")
        uuid = message.get("uuid")
        self.seen[kind] += 1
        if kind == "ReplayDoneMessage":
            self.replayed = True
        elif kind == "GuiUpdateMessage" and uuid in self.props:
            updates = message.get("updates", {})
            self.props[uuid].update(updates)
            if "value" in updates:
                self.values[uuid] = updates["value"]
        elif kind.startswith("Gui") and isinstance(message.get("props"), dict) and uuid:
            self.props[uuid] = dict(message["props"])
            self.types[uuid] = kind
            self.containers[uuid] = message.get("container_uuid")
            if "value" in message:
                self.values[uuid] = message["value"]
        elif kind == "NotificationShowMessage":
            self.notifications.append(dict(message.get("props", {})))

    def pump(self, until: Callable[[WireClient], bool], timeout: float) -> bool:
        """Read frames until ``until(self)`` holds (True) or ``timeout`` seconds pass."""
        deadline = time.monotonic() + timeout
        while not until(self):
            left = deadline - time.monotonic()
            if left <= 0:
                return False
            try:
                frame = self.ws.recv(timeout=min(left, 0.5))
            except TimeoutError:
                continue
            self.frames += 1
            for message in decode_frame(frame):  # type: ignore[arg-type]
                self._apply(message)
        return True

    def drain(self) -> None:
        """Read every frame already received (a client that only sends must still read)."""
        while True:
            try:
                frame = self.ws.recv(timeout=0)
            except TimeoutError:
                return
            self.frames += 1
            for message in decode_frame(frame):  # type: ignore[arg-type]
                self._apply(message)

    def find(self, kind: str, label: str) -> str:
        """The uuid of the element of message type ``kind`` labelled ``label``."""
        for uuid, props in self.props.items():
            if self.types[uuid] == kind and props.get("label") == label:
                return uuid
        raise KeyError(f"no {kind} labelled {label!r}")

    def button(self, prefix: str) -> str:
        """The uuid of the button whose label starts with ``prefix``."""
        for uuid, props in self.props.items():
            if self.types[uuid] == "GuiButtonMessage" and str(props.get("label", "")).startswith(
                    prefix):
                return uuid
        raise KeyError(f"no button labelled {prefix}…")

    def click(self, uuid: str) -> None:
        """Press a button, as the browser does (``GuiUpdateMessage`` with ``value: true``)."""
        self.ws.send(encode_message("GuiUpdateMessage", uuid=uuid, updates={"value": True}))

    def send(self, message_type: str, **fields: Any) -> None:
        self.ws.send(encode_message(message_type, **fields))

    def status(self) -> str | None:
        """The status line as this client would show it."""
        for uuid, props in self.props.items():
            text = props.get("_markdown")
            if self.types[uuid] == "GuiMarkdownMessage" and isinstance(text, str) and \
                    STATUS_RE.match(text):
                return text
        return None

    def status_time(self) -> float | None:
        text = self.status()
        m = STATUS_RE.match(text) if text else None
        return float(m.group(1)) if m else None

    def html(self) -> list[str]:
        """Contents of every HTML element (mode badge, message line, event log)."""
        return [str(p.get("content", "")) for u, p in self.props.items()
                if self.types[u] == "GuiHtmlMessage"]

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.ws.close()

    def __enter__(self) -> WireClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# ---------------------------------------------------------------------- worker process
@dataclass
class ClientStats:
    """What the websocket clients saw (the worker's JSON output)."""

    clients: int = 0
    connections: int = 0
    failed_connects: int = 0
    replays: int = 0
    clean_closes: int = 0
    dropped: int = 0
    early_closes: int = 0
    held_together: bool = False
    max_held: int = 0
    status_updates: int = 0
    status_regressions: int = 0
    notifications_received: int = 0
    last_status_t: float = 0.0
    bytes_received: int = 0
    replay_ms: list[float] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)


def _count_live(stats: ClientStats, message: dict[str, Any], last_t: float,
                replayed: bool) -> float:
    """Count a notification, and a status line after the replay; return the last status t."""
    if message["type"] == "NotificationShowMessage":
        stats.notifications_received += 1
    text = status_of(message)
    if text is None or not replayed:
        return last_t
    t = float(STATUS_RE.match(text).group(1))  # type: ignore[union-attr]
    stats.status_updates += 1
    # a status time that goes back (without a Reset) would be a bug
    stats.status_regressions += t < last_t
    stats.last_status_t = max(stats.last_status_t, t)
    return t


async def _leave(ws: Any, how: str, stats: ClientStats) -> None:
    """Close the session ``how`` says: drop the TCP connection, or close cleanly."""
    if how == "drop":
        ws.transport.abort()
        stats.dropped += 1
    else:
        await ws.close()
        stats.clean_closes += how == "clean"
        stats.early_closes += how == "early"


async def _clients(url: str, n: int, seconds: float, seed: int) -> ClientStats:
    stats = ClientStats(clients=n)
    deadline = time.monotonic() + seconds
    proto = subprotocol()
    barrier = asyncio.Barrier(n)
    held = 0

    async def session(rng: random.Random, how: str, hold: float,
                      together: bool = False) -> None:
        nonlocal held
        t0 = time.monotonic()
        try:
            ws = await websockets.connect(url, subprotocols=[proto],  # type: ignore[list-item]
                                          max_size=None, open_timeout=10, close_timeout=2)
        except Exception as exc:
            stats.failed_connects += 1
            stats.errors.append(f"connect: {type(exc).__name__}: {exc}")
            return
        stats.connections += 1
        held += 1
        stats.max_held = max(stats.max_held, held)
        try:
            replayed, last_t = False, -1.0
            end = math.inf
            while time.monotonic() < end:
                try:
                    frame = await asyncio.wait_for(ws.recv(), timeout=10.0)
                except TimeoutError:
                    stats.errors.append("no frame from the server for 10 s")
                    break
                stats.bytes_received += len(frame)
                if how == "early":  # leave in the middle of the replay
                    break
                for message in decode_frame(frame):  # type: ignore[arg-type]
                    if message["type"] == "ReplayDoneMessage" and not replayed:
                        replayed = True
                        stats.replays += 1
                        stats.replay_ms.append((time.monotonic() - t0) * 1e3)
                        await ws.send(camera_message())
                        if together:
                            await asyncio.wait_for(barrier.wait(), timeout=30.0)
                            stats.held_together = True
                        end = time.monotonic() + hold
                    last_t = _count_live(stats, message, last_t, replayed)
        except Exception as exc:
            stats.errors.append(f"session: {type(exc).__name__}: {exc}")
        finally:
            held -= 1
            await _leave(ws, how, stats)

    async def client(i: int) -> None:
        rng = random.Random(seed * 1000 + i)
        await session(rng, "clean", 1.0, together=True)
        while time.monotonic() < deadline:
            how = rng.choices(("clean", "drop", "early"), (0.5, 0.25, 0.25))[0]
            await session(rng, how, min(rng.uniform(0.2, 1.5),
                                        max(0.0, deadline - time.monotonic())))
            await asyncio.sleep(rng.uniform(0.0, 0.2))

    await asyncio.gather(*(client(i) for i in range(n)))
    return stats


def worker_main(url: str, n: int, seconds: float, seed: int) -> int:
    stats = asyncio.run(_clients(url, n, seconds, seed))
    print(json.dumps(asdict(stats)), flush=True)
    return 0


# ---------------------------------------------------------------------- server-side faults
class _Tee(io.TextIOBase):
    def __init__(self, inner: Any, sink: Callable[[str], None]) -> None:
        self._inner, self._sink = inner, sink

    def write(self, s: str) -> int:
        self._sink(s)
        return self._inner.write(s)

    def flush(self) -> None:
        self._inner.flush()

    def __getattr__(self, name: str) -> Any:
        return getattr(self._inner, name)


class _ListHandler(logging.Handler):
    def __init__(self, out: list[str]) -> None:
        super().__init__(logging.WARNING)
        self._out = out

    def emit(self, record: logging.LogRecord) -> None:
        text = f"log {record.name} {record.levelname}: {record.getMessage()}"
        if record.exc_info and record.exc_info[1] is not None:
            text += f" ({type(record.exc_info[1]).__name__}: {record.exc_info[1]})"
        self._out.append(text)


@contextlib.contextmanager
def capture_faults() -> Iterator[list[str]]:
    """Collect every sign of a fault in this process while the block runs.

    Yields the list that receives them: uncaught thread exceptions, unraisable exceptions,
    warnings that the filters let through, log records of level WARNING or above, and each
    non-empty line written to stderr.
    """
    faults: list[str] = []
    lock = threading.Lock()
    partial: list[str] = []

    def on_stderr(s: str) -> None:
        with lock:
            partial.append(s)
            text = "".join(partial)
            *lines, rest = text.split("\n")
            partial[:] = [rest]
            faults.extend(f"stderr: {line}" for line in lines if line.strip())

    def on_thread(args: threading.ExceptHookArgs) -> None:
        faults.append(f"thread {getattr(args.thread, 'name', '?')}: "
                      f"{args.exc_type.__name__}: {args.exc_value}")
        old_thread(args)

    def on_unraisable(args: Any) -> None:
        faults.append(f"unraisable: {args.exc_type.__name__}: {args.exc_value}")
        old_unraisable(args)

    def on_warning(message: Any, category: type[Warning], filename: str, lineno: int,
                   file: Any = None, line: str | None = None) -> None:
        faults.append(f"warning {category.__name__}: {message} ({filename}:{lineno})")

    old_thread, old_unraisable, old_stderr = threading.excepthook, sys.unraisablehook, sys.stderr
    old_warning = warnings.showwarning
    handler = _ListHandler(faults)
    warnings.showwarning = on_warning  # after the filters: what would be shown is a fault
    threading.excepthook = on_thread
    sys.unraisablehook = on_unraisable
    sys.stderr = _Tee(old_stderr, on_stderr)  # type: ignore[assignment]
    logging.getLogger().addHandler(handler)
    try:
        yield faults
    finally:
        logging.getLogger().removeHandler(handler)
        sys.stderr = old_stderr
        sys.unraisablehook = old_unraisable
        threading.excepthook = old_thread
        warnings.showwarning = old_warning
        if "".join(partial).strip():
            faults.append(f"stderr: {''.join(partial)}")


# ---------------------------------------------------------------------- browsers
@dataclass
class BrowserStats:
    pages: int = 0
    page_errors: list[str] = field(default_factory=list)
    blocked: list[str] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)


def browser_main(url: str, seconds: float, seed: int) -> int:
    """One headless Chromium opening and closing the dashboard in a loop (a worker process)."""
    stats = BrowserStats()
    _browse(url, time.monotonic() + seconds, seed, stats)
    print(json.dumps(asdict(stats)), flush=True)
    return 0


def _browse(url: str, deadline: float, seed: int, stats: BrowserStats) -> None:
    from playwright.sync_api import sync_playwright

    rng = random.Random(seed)

    def guard(route: Any) -> None:
        target = route.request.url
        if urlsplit(target).hostname == "127.0.0.1" or target.startswith(("data:", "blob:")):
            route.continue_()
        else:
            stats.blocked.append(target)
            route.abort()

    try:
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            try:
                while time.monotonic() < deadline - 4.0:
                    context = browser.new_context(viewport={"width": 1280, "height": 800})
                    try:
                        context.route("**/*", guard)
                        page = context.new_page()
                        page.on("pageerror", lambda exc: stats.page_errors.append(str(exc)))
                        page.goto(url, timeout=20_000)
                        page.get_by_text(STATUS_RE).wait_for(timeout=20_000)
                        stats.pages += 1
                        hold = min(rng.uniform(1.0, 3.0), deadline - time.monotonic() - 1.0)
                        page.wait_for_timeout(max(0.0, hold) * 1e3)
                    finally:
                        context.close()
            finally:
                browser.close()
    except Exception as exc:
        stats.errors.append(f"{type(exc).__name__}: {exc}")


# ---------------------------------------------------------------------- the load run
@dataclass
class LoadResult:
    """Figures of one load run (see :func:`run_load`)."""

    seconds: float
    clients: int
    browsers: int
    connections: int
    replays: int
    clean_closes: int
    dropped: int
    early_closes: int
    failed_connects: int
    held_together: bool
    max_held_clients: int
    max_server_clients: int
    server_clients_after: int
    browser_pages: int
    browser_blocked: list[str]
    browser_errors: list[str]
    status_updates: int
    status_regressions: int
    replay_ms_p50: float
    replay_ms_max: float
    notifications: int
    notifications_received: int
    sim_t_start: float
    sim_t_end: float
    pace: float
    measured_speed_min: float
    measured_speed_mean: float
    slips: int
    finished: bool
    rss_start_mb: float
    rss_before_mb: float
    rss_peak_mb: float
    rss_after_mb: float
    rss_timeline_mb: list[float]
    py_objects_before: int
    py_objects_after: int
    connection_objects_before: int
    connection_objects_after: int
    trace_rows_max: int
    broadcast_before: int
    broadcast_max: int
    broadcast_after: int
    runner_error: str | None
    runner_alive: bool
    ui_errors: int
    new_client_ok: bool
    http_ok: bool
    client_errors: list[str]
    exceptions: list[str]

    @property
    def rss_growth_mb(self) -> float:
        return self.rss_after_mb - self.rss_before_mb


def _rss_mb() -> float:
    import psutil

    return psutil.Process().memory_info().rss / MB


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _broadcast_size(server: Any) -> int:
    """Messages viser keeps to replay to every new client (private API; -1 if unknown)."""
    buf = getattr(getattr(server, "_websock_server", None), "_broadcast_buffer", None)
    return len(getattr(buf, "message_from_id", ())) if buf is not None else -1


def _wait(pred: Callable[[], bool], timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.05)
    return True


def _spawn_clients(url: str, clients: int, seconds: float, seed: int,
                   nice: int = 0) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, str(HERE), "--worker", "--url", url, "--clients", str(clients),
         "--seconds", str(seconds), "--seed", str(seed)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        preexec_fn=(lambda: os.nice(nice)) if nice else None)


#: The objects every connection has of its own: viser's handle, camera, connection state and
#: outgoing buffer, and everything of the websockets package.
CONNECTION_CLASSES = frozenset({"ClientHandle", "CameraHandle", "_CameraHandleState",
                                "WebsockClientConnection", "_ClientHandleState",
                                "AsyncMessageBuffer"})


def _per_connection(o: object) -> bool:
    cls = type(o)
    module = str(getattr(cls, "__module__", ""))
    return module.split(".", 1)[0] == "websockets" or (
        module.startswith("viser") and cls.__name__ in CONNECTION_CLASSES)


def _py_objects() -> tuple[int, int]:
    """gc-tracked objects: all of them, and those every connection has of its own.

    A connection the server forgot leaves its client handle, camera, connection state and
    buffer behind (about eight objects, :data:`CONNECTION_CLASSES`); the total also moves with
    caches, the chart's rolling history and the GUI elements a running dashboard replaces, so
    a leak is judged on the second figure.
    """
    gc.collect()
    objects = gc.get_objects()
    per_connection = sum(1 for o in objects if _per_connection(o))
    return len(objects), per_connection


def run_load(seconds: float = 60.0, clients: int = 10, browsers: int = 0, seed: int = 0,
             warmup: float = 5.0, notify_every: float = 0.5,
             compare: tuple[str, ...] = (), browser_nice: int = 0) -> LoadResult:
    """Run the load described in the module docstring; return its figures.

    The clients first load the server for ``warmup`` seconds (one-time costs: viser's file
    cache, lazy imports, the allocator's high-water mark for as many connections as there are
    clients); "before" figures are taken after it, so that growth during the measured
    ``seconds`` means memory that is never given back. Nothing is asserted here;
    ``tests/dashboard/test_load.py`` and :func:`main` judge the result. ``compare`` runs those
    controllers in lockstep with the main run (the dashboard's Compare folder).
    ``browser_nice`` lowers the CPU priority (``os.nice``) of the load generators, the
    browsers and the measured websocket clients' process: a headless Chromium rendering the
    page in software takes about 1.5 cores, so five of them on the server's own two cores
    measure the co-located browsers more than the server; in use, viewers' browsers run on
    their own machines.
    """
    from clmpc_app.config import presets
    from clmpc_app.dashboard import Dashboard
    from clmpc_app.runner import Runner

    rss_start = _rss_mb()
    params = presets.load("paper").replace(
        {"sim.duration": min(3600.0, math.ceil(seconds + warmup + 60.0))})
    objects_before = objects_after = 0
    samples: list[tuple[float, float, int, int, int]] = []
    stats = ClientStats()
    bstats = [BrowserStats() for _ in range(browsers)]
    notified = 0
    with capture_faults() as faults:
        runner = Runner(params, playing=True, compared=compare).start()
        dash = Dashboard(runner, port=_free_port())
        ws_url = f"ws://127.0.0.1:{dash.port}"
        try:
            # Warm-up: a page request, one client, then the clients for `warmup` seconds.
            with urllib.request.urlopen(dash.url, timeout=10) as resp:
                resp.read()
            WireClient(ws_url).close()
            if warmup > 0:
                _spawn_clients(ws_url, clients, warmup, seed + 1).communicate(
                    timeout=warmup + 60)
                _wait(lambda: not dash.server.get_clients(), 10.0)
            time.sleep(0.5)
            objects_before, conn_objects_before = _py_objects()
            rss_before = _rss_mb()
            broadcast_before = _broadcast_size(dash.server)
            snap0, w0 = runner.snapshot(), time.monotonic()
            deadline = w0 + seconds
            worker = _spawn_clients(ws_url, clients, seconds, seed, browser_nice)
            pages = [subprocess.Popen(
                [sys.executable, str(HERE), "--browser-worker", "--url", dash.url, "--seconds",
                 str(seconds), "--seed", str(seed + i)],
                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                preexec_fn=(lambda: os.nice(browser_nice)) if browser_nice else None)
                for i in range(browsers)]
            next_note = time.monotonic()
            while worker.poll() is None and time.monotonic() < deadline + 60.0:
                snap = runner.snapshot()
                samples.append((_rss_mb(), snap.measured_speed, len(dash.server.get_clients()),
                                len(dash.history), _broadcast_size(dash.server)))
                if notify_every > 0 and time.monotonic() >= next_note:
                    next_note += notify_every
                    dash.panel.messages.notify_all("Load test", f"t = {snap.t:.2f} s", "blue",
                                          min_interval=0.0)
                    notified += 1
                time.sleep(0.1)
            if worker.poll() is None:
                worker.kill()
            out, err = worker.communicate(timeout=30)
            for i, page in enumerate(pages):
                try:
                    page_out, _ = page.communicate(timeout=60)
                    bstats[i] = BrowserStats(**json.loads(page_out.strip().splitlines()[-1]))
                except Exception as exc:
                    page.kill()
                    page.communicate()
                    bstats[i].errors.append(f"browser worker: {type(exc).__name__}: {exc}")
            snap1, w1 = runner.snapshot(), time.monotonic()
            try:
                stats = ClientStats(**json.loads(out.strip().splitlines()[-1]))
            except (ValueError, IndexError, TypeError):
                stats = ClientStats(errors=[f"worker exit {worker.returncode}: {err[-2000:]}"])
            if worker.returncode != 0:
                stats.errors.append(f"worker exit {worker.returncode}: {err[-2000:]}")
            clients_gone = _wait(lambda: not dash.server.get_clients(), 10.0)
            time.sleep(0.5)
            objects_after, conn_objects_after = _py_objects()
            rss_after = _rss_mb()
            broadcast_after = _broadcast_size(dash.server)
            # The server still serves: a new client gets the whole state and a live status.
            new_client_ok = False
            try:
                with WireClient(ws_url) as probe:
                    t_a = probe.status_time()
                    new_client_ok = t_a is not None and probe.pump(
                        lambda c: (c.status_time() or 0.0) >= t_a + 0.2, 5.0)  # type: ignore
            except Exception as exc:
                faults.append(f"new client: {type(exc).__name__}: {exc}")
            try:
                with urllib.request.urlopen(dash.url, timeout=10) as resp:
                    http_ok = resp.status == 200 and b"<html" in resp.read(2000).lower()
            except Exception as exc:
                http_ok = False
                faults.append(f"http: {type(exc).__name__}: {exc}")
            snap_end = runner.snapshot()
            runner_error, runner_alive, ui_errors = snap_end.error, runner.alive, dash.ui_errors
            if not clients_gone:
                faults.append(f"{len(dash.server.get_clients())} clients still connected")
        finally:
            runner.stop()
            dash.stop()
    speeds = [s[1] for s in samples]
    return LoadResult(
        seconds=seconds, clients=clients, browsers=browsers,
        connections=stats.connections, replays=stats.replays,
        clean_closes=stats.clean_closes, dropped=stats.dropped,
        early_closes=stats.early_closes, failed_connects=stats.failed_connects,
        held_together=stats.held_together, max_held_clients=stats.max_held,
        max_server_clients=max((s[2] for s in samples), default=0),
        server_clients_after=0 if clients_gone else -1,
        browser_pages=sum(b.pages for b in bstats),
        browser_blocked=[u for b in bstats for u in b.blocked],
        browser_errors=[e for b in bstats for e in b.errors + b.page_errors],
        status_updates=stats.status_updates, status_regressions=stats.status_regressions,
        replay_ms_p50=statistics.median(stats.replay_ms) if stats.replay_ms else math.nan,
        replay_ms_max=max(stats.replay_ms, default=math.nan),
        notifications=notified, notifications_received=stats.notifications_received,
        sim_t_start=snap0.t, sim_t_end=snap1.t, pace=(snap1.t - snap0.t) / (w1 - w0),
        measured_speed_min=min(speeds, default=math.nan),
        measured_speed_mean=statistics.fmean(speeds) if speeds else math.nan,
        slips=snap1.slips - snap0.slips, finished=snap1.finished,
        rss_start_mb=rss_start, rss_before_mb=rss_before,
        rss_peak_mb=max([rss_before, rss_after, *(s[0] for s in samples)]),
        rss_after_mb=rss_after, rss_timeline_mb=[round(s[0], 1) for s in samples[::10]],
        py_objects_before=objects_before, py_objects_after=objects_after,
        connection_objects_before=conn_objects_before,
        connection_objects_after=conn_objects_after,
        trace_rows_max=max((s[3] for s in samples), default=0),
        broadcast_before=broadcast_before,
        broadcast_max=max((s[4] for s in samples), default=-1),
        broadcast_after=broadcast_after, runner_error=runner_error, runner_alive=runner_alive,
        ui_errors=ui_errors, new_client_ok=new_client_ok, http_ok=http_ok,
        client_errors=stats.errors, exceptions=list(faults))


def _quarters(series: list[float]) -> str:
    if not series:
        return "—"
    n = len(series)
    values = (series[min(n - 1, q * n // 4)] for q in range(5))
    return "at 0/25/50/75/100 %: " + " / ".join(f"{v:.1f}" for v in values) + " MB"


def table(r: LoadResult) -> str:
    rows = [
        ("duration", f"{r.seconds:g} s, {r.clients} websocket clients, {r.browsers} browsers"),
        ("connections made", f"{r.connections} websocket ({r.replays} full replays; closes: "
                             f"{r.clean_closes} clean, {r.dropped} dropped, {r.early_closes} "
                             f"mid-replay; {r.failed_connects} failed) + {r.browser_pages} "
                             "browser pages"),
        ("clients held at once", f"{r.max_held_clients} (client side), {r.max_server_clients} "
                                 f"(server side); all {r.clients} together: "
                                 f"{'yes' if r.held_together else 'NO'}"),
        ("replay to a new client", f"p50 {r.replay_ms_p50:.0f} ms, max {r.replay_ms_max:.0f} ms"),
        ("live status updates", f"{r.status_updates} received, {r.status_regressions} going back"),
        ("notifications", f"{r.notifications} to every connected client, "
                          f"{r.notifications_received} received"),
        ("sim measured speed", f"{r.pace:.3f}× over the run (t {r.sim_t_start:.1f} → "
                               f"{r.sim_t_end:.1f} s); sampled min {r.measured_speed_min:.3f}×, "
                               f"mean {r.measured_speed_mean:.3f}×"),
        ("slips", str(r.slips)),
        ("RSS", f"start {r.rss_start_mb:.1f} MB, after warm-up {r.rss_before_mb:.1f} MB, peak "
                f"{r.rss_peak_mb:.1f} MB, after {r.rss_after_mb:.1f} MB "
                f"(growth {r.rss_growth_mb:+.1f} MB)"),
        ("RSS during the load", _quarters(r.rss_timeline_mb)),
        ("Python objects", f"{r.py_objects_before} before, {r.py_objects_after} after "
                           f"({r.py_objects_after - r.py_objects_before:+d}, gc-tracked); "
                           f"of the connections' own classes {r.connection_objects_before} → "
                           f"{r.connection_objects_after}"),
        ("bounded buffers", f"run history ≤ {r.trace_rows_max} rows; viser replay buffer "
                            f"{r.broadcast_before} → max {r.broadcast_max} → "
                            f"{r.broadcast_after} messages"),
        ("after the load", f"server clients {r.server_clients_after}; new client "
                           f"{'ok' if r.new_client_ok else 'FAILED'}; HTTP "
                           f"{'ok' if r.http_ok else 'FAILED'}; runner "
                           f"{'alive' if r.runner_alive else 'DEAD'}, error {r.runner_error}"),
        ("exceptions", f"{len(r.exceptions)} server-side, {len(r.client_errors)} client-side, "
                       f"{len(r.browser_errors)} browser, {r.ui_errors} UI loop; "
                       f"{len(r.browser_blocked)} non-loopback requests blocked"),
    ]
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"{k.ljust(width)} | {v}" for k, v in rows)


@dataclass
class ResetResult:
    """Figures of :func:`run_resets`: thread counts and RSS of this (the server) process."""

    resets: int
    toggles: int
    live: bool
    files: int
    threads_start: int
    threads_before: int
    threads_after_resets: int
    threads_after: int
    rss_before_mb: float
    rss_after_resets_mb: float
    rss_after_mb: float
    runner_error: str | None
    unanswered: int
    bare_threads_per_stream: float
    released_threads_per_stream: float

    @property
    def thread_growth(self) -> int:
        return self.threads_after - self.threads_before

    @property
    def rss_growth_mb(self) -> float:
        return self.rss_after_mb - self.rss_before_mb


def _threads() -> int:
    import psutil

    return psutil.Process().num_threads()


def bare_stream_threads(n: int, release: bool, folder: Path) -> float:
    """Threads left per ``rr.RecordingStream`` opened on a file, flushed and disconnected."""
    import rerun as rr

    from clmpc_app.outputs.recording.streams import close_stream

    gc.collect()
    before = _threads()
    for i in range(n):
        stream = rr.RecordingStream("clmpc_bench", recording_id=f"bare-{release}-{i}")
        stream.set_sinks(rr.FileSink(folder / f"bare-{i}.rrd"))
        stream.log("/x", rr.Scalars([float(i)]))
        if release:
            close_stream([stream])
        else:
            stream.flush()
            stream.disconnect()
        del stream
        gc.collect()
    return (_threads() - before) / n


def run_resets(resets: int = 100, toggles: int = 50, live: bool = False,
               warmup: int = 10) -> ResetResult:
    """Press Reset ``resets`` times and Record off/on ``toggles`` times on a recorded dashboard.

    The presses come from a websocket client, as from a browser; the dashboard records to a
    file in a temporary folder (and with ``live`` serves a rerun gRPC stream). "Before"
    figures are taken after ``warmup`` Resets.
    """
    import tempfile

    from clmpc_app.config import presets
    from clmpc_app.dashboard import Dashboard
    from clmpc_app.outputs.recording import Recorder
    from clmpc_app.runner import Runner

    threads_start = _threads()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        runner = Runner(presets.load("paper"), playing=True, speed=5.0).start()
        dash = Dashboard(runner, port=_free_port(), record_dir=folder)
        stream = Recorder.serve_grpc(0, runner.params) if live else None
        if stream is not None:
            dash.attach_recorder(stream)
        try:
            assert dash.panel.recording.start_recording("session.rrd")
            with WireClient(f"ws://127.0.0.1:{dash.port}") as client:
                reset, record = client.button("Reset"), client.find("GuiCheckboxMessage",
                                                                    "Record")

                unanswered = 0

                def press_reset() -> None:
                    nonlocal unanswered
                    generation = runner.snapshot().generation
                    client.click(reset)
                    unanswered += not _wait(
                        lambda: runner.snapshot().generation > generation, 10.0)
                    time.sleep(0.01)  # a few samples of the new run
                    client.drain()

                for _ in range(warmup):
                    press_reset()
                gc.collect()
                threads_before, rss_before = _threads(), _rss_mb()
                for _ in range(resets):
                    press_reset()
                gc.collect()
                threads_resets, rss_resets = _threads(), _rss_mb()
                for _ in range(toggles):
                    for on in (False, True):
                        client.send("GuiUpdateMessage", uuid=record, updates={"value": on})
                        unanswered += not _wait(
                            lambda on=on: (dash.panel.recording.recorder is not None) is on, 10.0)
                        client.drain()
                gc.collect()
                threads_after, rss_after = _threads(), _rss_mb()
            error = runner.snapshot().error
        finally:
            runner.stop()
            dash.stop()
            if stream is not None:
                stream.close()
        files = len(list(folder.glob("*.rrd")))
        released = bare_stream_threads(20, True, folder)
        bare = bare_stream_threads(20, False, folder)
    return ResetResult(resets, toggles, live, files, threads_start, threads_before,
                       threads_resets, threads_after, rss_before, rss_resets, rss_after, error,
                       unanswered, bare, released)


def reset_table(r: ResetResult) -> str:
    rows = [
        ("load", f"{r.resets} Resets, then {r.toggles} Record off/on toggles, recording to a "
                 f"file{' and a live gRPC stream' if r.live else ''}; {r.files} .rrd files"),
        ("threads", f"{r.threads_start} at start, {r.threads_before} after warm-up, "
                    f"{r.threads_after_resets} after the Resets, {r.threads_after} after the "
                    f"toggles ({r.thread_growth:+d})"),
        ("RSS", f"{r.rss_before_mb:.1f} MB after warm-up, {r.rss_after_resets_mb:.1f} MB after "
                f"the Resets, {r.rss_after_mb:.1f} MB after the toggles "
                f"({r.rss_growth_mb:+.1f} MB)"),
        ("bare rr.RecordingStream", f"{r.bare_threads_per_stream:+.1f} threads per stream "
                                    "after flush() + disconnect(); "
                                    f"{r.released_threads_per_stream:+.1f} with close_stream"),
        ("runner error", f"{r.runner_error}; {r.unanswered} presses not answered in 10 s"),
    ]
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"{k.ljust(width)} | {v}" for k, v in rows)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="length of the load")
    ap.add_argument("--clients", type=int, default=10, help="websocket clients")
    ap.add_argument("--browsers", type=int, default=1,
                    help="headless Chromium pages (0 without Chromium)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", type=Path, help="also write the figures as JSON")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--browser-worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--url", help=argparse.SUPPRESS)
    ap.add_argument("--resets", type=int, default=0,
                    help="instead: press Reset N times on a recorded dashboard (run_resets)")
    ap.add_argument("--toggles", type=int, default=50, help="with --resets: Record toggles")
    ap.add_argument("--live", action="store_true", help="with --resets: also a gRPC stream")
    ap.add_argument("--compare", default="",
                    help="controllers compared in lockstep, e.g. clmrac,mrac,baseline")
    ap.add_argument("--browser-nice", type=int, default=0,
                    help="run the browsers and clients at this nice level (e.g. 10)")
    args = ap.parse_args(argv)
    if args.resets:
        resets = run_resets(args.resets, args.toggles, args.live)
        print(f"clmpc recorded dashboard, Resets and Record toggles ({os.cpu_count()} CPUs)")
        print(reset_table(resets))
        if args.json:
            args.json.write_text(json.dumps(asdict(resets), indent=2) + "\n")
        return 0 if resets.runner_error is None else 1
    if args.worker:
        return worker_main(args.url, args.clients, args.seconds, args.seed)
    if args.browser_worker:
        return browser_main(args.url, args.seconds, args.seed)
    if args.browsers and not os.path.exists(CHROMIUM):
        print(f"note: {CHROMIUM} not found, running without browsers", file=sys.stderr)
        args.browsers = 0
    compare = tuple(c for c in args.compare.split(",") if c)
    result = run_load(args.seconds, args.clients, args.browsers, args.seed, compare=compare,
                      browser_nice=args.browser_nice)
    also = f", compared with {', '.join(compare)}" if compare else ""
    if args.browser_nice:
        also += f", load generators at nice {args.browser_nice}"
    print(f"clmpc dashboard load ({os.cpu_count()} CPUs, paper preset at 1×{also}, 127.0.0.1)")
    print(table(result))
    for line in (result.exceptions + result.client_errors + result.browser_errors)[:20]:
        print(f"  {line}")
    if args.json:
        args.json.write_text(json.dumps(asdict(result), indent=2) + "\n")
    clean = (not result.exceptions and not result.client_errors and not result.browser_errors
             and result.runner_error is None and result.new_client_ok)
    return 0 if clean else 1


if __name__ == "__main__":
    sys.exit(main())
