"""A client that sends what viser cannot read (clmpc_app/dashboard/frames.py): a real viser
server and a real websocket client. The connection is closed with 1007 and one log line, no
traceback; the server, its other clients and the simulation go on."""

from __future__ import annotations

from collections.abc import Iterator

import msgspec
import pytest
from helpers import bench_module, dashboard_on, wait_for
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from clmpc_app.dashboard import Dashboard
from clmpc_app.dashboard.frames import CLOSE_MALFORMED, MalformedFrames, from_consumer

bench_load = bench_module("bench_load")
MALFORMED = {
    "not msgpack": b"\xc1\xff\x00garbage",
    "a text frame": "hello",
    "an unknown message type": msgspec.msgpack.encode({"type": "NoSuchMessage"}),
    "a list, not a message": msgspec.msgpack.encode([1, 2, 3]),
    "a message without its fields": msgspec.msgpack.encode({"type": "GuiUpdateMessage"}),
}


@pytest.fixture(scope="module")
def dash() -> Iterator[Dashboard]:
    with dashboard_on("paper") as (_runner, d):
        yield d


def replay(ws) -> list[dict]:
    messages: list[dict] = []
    while not any(m.get("type") == "ReplayDoneMessage" for m in messages):
        messages += bench_load.decode_frame(ws.recv(timeout=10))
    return messages


def client(d: Dashboard):
    return connect(f"ws://127.0.0.1:{d.port}", subprotocols=[bench_load.subprotocol()],
                   open_timeout=10, max_size=None)


@pytest.mark.parametrize("what", list(MALFORMED))
def test_a_malformed_message_closes_its_connection_with_one_line(
        dash: Dashboard, what: str, capfd: pytest.CaptureFixture[str]) -> None:
    closed = dash.frames.closed
    with client(dash) as bystander, client(dash) as ws:
        replay(bystander)
        replay(ws)
        ws.send(MALFORMED[what])
        with pytest.raises(ConnectionClosed) as info:
            while True:
                ws.recv(timeout=10)
        assert info.value.rcvd is not None and info.value.rcvd.code == CLOSE_MALFORMED
        assert wait_for(lambda: dash.frames.closed == closed + 1, 5.0)
        err = capfd.readouterr().err
        assert "sent a message viser cannot read" in err and "Traceback" not in err
        assert "connection handler failed" not in err
        # the other client is still served, and a new one gets the whole state
        bystander.ping().wait(5.0)
        with client(dash) as late:
            assert any(bench_load.status_of(m) for m in replay(late))
    assert dash.runner.error is None


def test_only_the_decoders_errors_count_as_malformed() -> None:
    def _message_consumer() -> None:
        raise ValueError("bad frame")

    def elsewhere() -> None:
        raise ValueError("a bug")

    for fn, expected in ((_message_consumer, True), (elsewhere, False)):
        try:
            fn()
        except ValueError as exc:
            assert from_consumer(exc) is expected


def test_closed_connections_are_logged_then_counted() -> None:
    lines: list[str] = []
    frames = MalformedFrames(log=lines.append)
    for _ in range(250):
        frames.report(("127.0.0.1", 5000), ValueError("bad\nframe"))
    assert frames.closed == 250 and len(lines) == 20 + 2  # the first 20, the 100th, 200th
    assert lines[0].startswith("clmpc dashboard: closed a websocket connection from "
                               "127.0.0.1:5000") and "ValueError: bad frame" in lines[0]
