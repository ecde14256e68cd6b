"""Classroom mode (issue 26) over real viser servers and real websockets.

One :class:`~clmpc_app.dashboard.classroom.Classroom` on the ``lesson_1_excitation`` lesson:
the teacher's server, the students' server and private runs, each behind its token. The
clients are ``bench/bench_load.py``'s WireClient (viser's wire protocol, decoded), with the
cookie a browser would send; nothing of viser is mocked.
"""

from __future__ import annotations

import os
import threading
import time
import urllib.error
import urllib.request
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import helpers
import numpy as np
import pytest
import websockets
from helpers import bench_module, free_port

from clmpc_app.config import presets
from clmpc_app.core.params import SPEC_BY_KEY
from clmpc_app.core.records import StepRecord
from clmpc_app.dashboard.classroom import Classroom
from clmpc_app.dashboard.controls import control_label
from clmpc_app.dashboard.tokens import ClassTokens, TokenFileError, load_or_create, new_token
from clmpc_app.runner import Runner

#: three viser servers per class, connected students, 1–3 s a test
pytestmark = pytest.mark.slow

bench_load = bench_module("bench_load")
LESSON = "lesson_1_excitation"
TOKENS = ClassTokens(new_token(), new_token())


def wait_for(pred: Callable[[], Any], timeout: float = 10.0) -> Any:
    return helpers.wait_for(pred, timeout, 0.02)


@pytest.fixture(scope="module")
def room(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Classroom, list[str]]]:
    cwd = os.getcwd()
    os.chdir(tmp_path_factory.mktemp("class"))   # where a recording would go
    lines: list[str] = []
    runner = Runner(presets.load(LESSON)).start()
    room = Classroom(runner, TOKENS, port=free_port(), max_private=2, private_timeout_s=1.5,
                     log=lines.append)
    try:
        yield room, lines
    finally:
        runner.stop()
        room.stop()
        os.chdir(cwd)


def cookie(access: Any) -> dict[str, str]:
    return {"Cookie": f"{access.cookie}={access.token}"}


def teacher(room: Classroom) -> Any:
    return bench_load.WireClient(room.teacher.url, headers=cookie(room.teacher_access))


def student(room: Classroom) -> Any:
    return bench_load.WireClient(room.students.url, headers=cookie(room.student_access))


def status(url: str, headers: dict[str, str] | None = None) -> tuple[int, Any]:
    request = urllib.request.Request(url, headers=headers or {})

    class NoRedirect(urllib.request.HTTPRedirectHandler):
        def redirect_request(self, *args: Any, **kwargs: Any) -> None:
            return None

    opener = urllib.request.build_opener(NoRedirect)
    try:
        with opener.open(request, timeout=10) as response:
            return response.status, response.headers
    except urllib.error.HTTPError as exc:
        return exc.code, exc.headers


INPUTS = ("GuiButtonMessage", "GuiCheckboxMessage", "GuiSliderMessage", "GuiNumberMessage",
          "GuiDropdownMessage", "GuiTextMessage", "GuiVector2Message", "GuiVector3Message",
          "GuiButtonGroupMessage", "GuiMultiSliderMessage", "GuiRgbMessage", "GuiRgbaMessage")


def inputs(client: Any) -> dict[str, str]:
    """uuid -> label of every input widget the client was sent."""
    return {u: str(p.get("label")) for u, p in client.props.items()
            if client.types[u] in INPUTS}


def crafted(client: Any, uuid: str) -> Any:
    """A value the widget would take from the teacher: another option, the other end …"""
    kind, props, value = client.types[uuid], client.props[uuid], client.values.get(uuid)
    if kind == "GuiButtonMessage":
        return True
    if kind == "GuiCheckboxMessage":
        return not value
    if kind in ("GuiDropdownMessage", "GuiButtonGroupMessage"):
        options = [o for o in props.get("options", ()) if o != value]
        return options[-1] if options else value
    if kind in ("GuiSliderMessage", "GuiNumberMessage"):
        top = props.get("max")
        if isinstance(top, int | float) and top != value:
            return top
        return (value or 0) + 1
    if kind == "GuiTextMessage":
        return "crafted.rrd" if "record" in str(props.get("label", "")).lower() else "mine"
    if isinstance(value, list | tuple):
        return [v + 1 for v in value]
    return value


# ---------------------------------------------------------------------- tokens
def test_no_token_gets_403_over_http_and_websocket(room: tuple[Classroom, list[str]]) -> None:
    room_, lines = room
    for url in (room_.teacher.url, room_.students.url, room_.teacher.url + "assets/x.js"):
        assert status(url)[0] == 403
        assert status(url + "?token=wrong")[0] == 403
    # a student's cookie does not open the teacher's page, nor a teacher's the students'
    assert status(room_.teacher.url, cookie(room_.student_access))[0] == 403
    assert status(room_.students.url, {"Cookie": f"{room_.student_access.cookie}="
                                                 f"{TOKENS.teacher}"})[0] == 403
    for url, headers in ((room_.teacher.url, {}), (room_.students.url, {}),
                         (room_.teacher.url, cookie(room_.student_access))):
        with pytest.raises(websockets.exceptions.InvalidStatus) as refused:
            bench_load.WireClient(url, timeout=5, headers=headers)
        assert refused.value.response.status_code == 403
    assert any("refused a websocket connection to the teacher page" in line for line in lines)
    assert not any(TOKENS.teacher in line or TOKENS.student in line for line in lines), \
        "a token was logged"


def test_the_link_moves_the_token_into_a_cookie_and_out_of_the_address(
        room: tuple[Classroom, list[str]]) -> None:
    room_, _ = room
    code, headers = status(room_.student_link)
    assert code == 303
    assert headers["Location"] == "/"
    set_cookie = headers["Set-Cookie"]
    assert set_cookie.startswith(f"{room_.student_access.cookie}={TOKENS.student};")
    assert "HttpOnly" in set_cookie and "SameSite=Strict" in set_cookie
    assert status(room_.students.url, cookie(room_.student_access))[0] == 200
    assert status(room_.teacher.url, cookie(room_.teacher_access))[0] == 200


def test_a_token_file_keeps_the_tokens_and_is_private(tmp_path: Path) -> None:
    path = tmp_path / "new" / "class.json"    # its folder is made too
    first = load_or_create(path)
    assert (path.stat().st_mode & 0o777) == 0o600
    assert load_or_create(path) == first
    assert load_or_create(None) != load_or_create(None)   # a new start: new tokens
    path.chmod(0o644)
    with pytest.raises(TokenFileError, match="may be read by others"):
        load_or_create(path)
    path.chmod(0o600)
    path.write_text("{}")
    with pytest.raises(TokenFileError, match="does not hold"):
        load_or_create(path)


# ---------------------------------------------------------------------- roles
def test_the_student_page_follows_with_every_control_disabled(
        room: tuple[Classroom, list[str]]) -> None:
    room_, _ = room
    with student(room_) as c:
        widgets = inputs(c)
        assert len(widgets) > 40
        enabled = [label for u, label in widgets.items()
                   if not c.props[u].get("disabled") and c.types[u] != "GuiButtonGroupMessage"]
        assert enabled == ["My own run"]
        groups = [u for u in widgets if c.types[u] == "GuiButtonGroupMessage"]
        assert all(c.props[u].get("visible") is False for u in groups)
        assert c.status() is not None and c.status_time() is not None


def test_the_student_page_has_no_keyboard_commands(room: tuple[Classroom, list[str]]) -> None:
    """The teacher's page has the keyboard commands (issue 22); the students' page none, and
    a crafted command trigger from a student is refused unread."""
    room_, _ = room
    assert "Reset" in room_.teacher.commands.handles
    assert room_.students.commands.handles == {}
    runner = room_.runner
    generation = runner.snapshot().generation
    refused = room_.students.guards.messages.refused
    with student(room_) as c:
        c.send("CommandTriggerMessage", uuid=room_.teacher.commands.handles["Reset"]._impl.uuid)
        assert wait_for(lambda: room_.students.guards.messages.refused > refused)
    assert runner.snapshot().generation == generation


def test_every_crafted_student_message_is_refused_and_the_run_unchanged(
        room: tuple[Classroom, list[str]]) -> None:
    room_, lines = room
    runner = room_.runner
    runner.pause()
    assert runner.wait_applied()
    before, snap = runner.params, runner.snapshot()
    saved = presets.user_names()
    refused = room_.refused.count
    with student(room_) as c:
        sent = 0
        for uuid, label in inputs(c).items():
            if label == "My own run":
                continue
            c.send("GuiUpdateMessage", uuid=uuid, updates={"value": crafted(c, uuid)})
            c.send("GuiFormSubmitMessage", uuid=c.containers.get(uuid) or "root")
            sent += 1
        assert wait_for(lambda: room_.refused.count - refused >= sent)
        c.pump(lambda _c: False, 1.0)
        assert any(n.get("title") == "Value refused" for n in c.notifications)   # told
        assert "refused" not in room_.students.panel.messages.line.content  # the others not
    assert room_.refused.count - refused == sent
    assert runner.wait_applied()
    after = runner.snapshot()
    assert runner.params == before
    assert (after.t, after.playing, after.generation, after.compared) == \
        (snap.t, snap.playing, snap.generation, snap.compared)
    assert presets.user_names() == saved
    assert not Path("recordings").exists()
    assert not room_.teacher.panel.recording.record.value
    assert room_.teacher.lesson.view.number == 1
    named = {line.split("'")[1] for line in lines if "from student client" in line}
    for action in ("Play", "Reset", "Preset", "Record", "Save preset", "Next"):
        assert any(n.startswith(action) for n in named), action
    assert room_.students.guards.messages.by_type["GuiFormSubmitMessage"] >= 1


def test_a_teacher_change_reaches_the_students(room: tuple[Classroom, list[str]]) -> None:
    room_, _ = room
    label = control_label(SPEC_BY_KEY["limits.p_max"])
    with teacher(room_) as t, student(room_) as s:
        # a number box is a text box since issue 22 (read strictly on the server)
        ut, us = t.find("GuiTextMessage", label), s.find("GuiTextMessage", label)
        old = room_.runner.params["limits.p_max"]
        for new in (old / 2, old):
            text = f"{new:g}"
            t.send("GuiUpdateMessage", uuid=ut, updates={"value": text})
            t.send("GuiFormSubmitMessage", uuid=t.containers[ut])   # Enter
            assert s.pump(lambda c, text=text: c.values.get(us) == text, 10.0)
            assert wait_for(lambda new=new: room_.runner.params["limits.p_max"] == new)
            s.pump(lambda _c: False, 0.3)
            assert s.values[us] == text


def test_the_teacher_sees_the_class_and_can_lock_it(room: tuple[Classroom, list[str]]) -> None:
    room_, _ = room
    with teacher(room_) as t, student(room_) as s, student(room_):
        line = next(u for u, p in t.props.items()
                    if str(p.get("_markdown", "")).startswith("**Class**"))
        assert t.pump(lambda c: "2 students connected" in c.props[line]["_markdown"], 10.0)
        fork = s.button("My own run")
        assert not s.props[fork].get("disabled")
        lock = t.find("GuiCheckboxMessage", "Lock students to my run")
        t.send("GuiUpdateMessage", uuid=lock, updates={"value": True})
        assert wait_for(lambda: room_.locked)
        assert isinstance(room_.fork(99), str) and not room_.private
        assert t.pump(lambda c: "locked" in c.props[line]["_markdown"], 10.0)
        assert s.pump(lambda c: c.props[fork].get("disabled") is True, 10.0)   # and told
        assert any("**locked**" in str(p.get("_markdown", "")) for p in s.props.values())
        t.send("GuiUpdateMessage", uuid=lock, updates={"value": False})
        assert wait_for(lambda: not room_.locked)
        assert s.pump(lambda c: c.props[fork].get("disabled") is False, 10.0)


def test_lesson_next_by_the_teacher_reaches_every_student(
        room: tuple[Classroom, list[str]]) -> None:
    room_, _ = room
    with teacher(room_) as t, student(room_) as s:

        def progress(c: Any) -> str:
            return next((str(p["_markdown"]) for u, p in c.props.items()
                         if c.types[u] == "GuiMarkdownMessage" and
                         "Step" in str(p.get("_markdown", ""))[:40]), "")

        first = progress(s)
        assert first and first == progress(t)
        t.click(t.button("Next"))
        assert wait_for(lambda: room_.teacher.lesson.view.number == 2)
        assert s.pump(lambda c: progress(c) not in ("", first), 10.0)
        t.pump(lambda c: progress(c) != first, 5.0)
        assert progress(s) == progress(t)


# ---------------------------------------------------------------------- private runs
def records_of(runner: Runner, n: int) -> list[StepRecord]:
    seen: list[StepRecord] = []
    unsubscribe = runner.records.subscribe(seen.append)
    try:
        runner.step(n)
        assert runner.wait_applied(30.0)
    finally:
        unsubscribe()
    return seen


def columns(recs: list[StepRecord]) -> np.ndarray:
    return np.array([[r.t, r.phi, r.p, r.delta, r.mode, *r.W] for r in recs])


def test_a_private_run_starts_from_the_teachers_state_at_that_sample(
        room: tuple[Classroom, list[str]]) -> None:
    room_, _ = room
    runner = room_.runner
    runner.pause()
    records_of(runner, 1500)          # the teacher's run is somewhere in its learning
    headless = runner.fork()          # the same state, stepped here without any thread
    run = room_.fork(owner=1001)
    try:
        assert not isinstance(run, str)
        assert run.forked_at == pytest.approx(runner.snapshot().t)
        mine = columns(records_of(run.runner, 400))
        theirs = columns(records_of(runner, 400))
        alone = columns([headless.step() for _ in range(400)])
        assert len(mine) == 400
        np.testing.assert_array_equal(mine, alone)
        np.testing.assert_array_equal(mine, theirs)
        # the student tunes their own run: the teacher's does not change
        before = runner.params
        run.runner.set_params({"limits.p_max": 40.0})
        assert run.runner.wait_applied()
        assert run.runner.params["limits.p_max"] == 40.0
        assert runner.params == before
    finally:
        room_.free(1001)


def test_a_private_run_writes_no_file_and_pauses_then_is_freed(
        room: tuple[Classroom, list[str]]) -> None:
    room_, lines = room
    run = room_.fork(owner=1002)
    assert not isinstance(run, str)
    with bench_load.WireClient(run.dashboard.url, headers=cookie(run.access)) as c:
        assert wait_for(lambda: run.runner.snapshot().playing)   # plays when watched
        for label in ("Record",):
            c.send("GuiUpdateMessage", uuid=c.find("GuiCheckboxMessage", label),
                   updates={"value": True})
        c.click(c.button("Save preset"))
        c.pump(lambda _c: False, 1.0)
        assert not Path("recordings").exists()
        assert not run.dashboard.panel.recording.record.value
        assert any("in a private run: students write no files" in line for line in lines)
        follow = [p["_markdown"] for p in c.props.values()
                  if "Follow the teacher" in str(p.get("_markdown", ""))]
        assert follow and f"]({room_.students.url})" in follow[0]
    assert wait_for(lambda: not run.runner.snapshot().playing)   # its browser left: paused
    assert wait_for(lambda: 1002 not in room_.private, 10.0)     # and freed after 1.5 s


def test_the_limit_on_private_runs_is_told(room: tuple[Classroom, list[str]]) -> None:
    room_, _ = room
    try:
        assert not isinstance(room_.fork(2001), str)
        assert not isinstance(room_.fork(2002), str)
        assert room_.fork(2001) is room_.private[2001]            # the same run again
        told = room_.fork(2003)
        assert isinstance(told, str) and "All 2 private runs are in use" in told
    finally:
        room_.free(2001)
        room_.free(2002)


def test_the_fork_button_gives_the_student_a_link_to_their_run(
        room: tuple[Classroom, list[str]]) -> None:
    room_, _ = room
    with student(room_) as s:
        s.click(s.button("My own run"))
        assert s.pump(lambda c: any("Your own run is ready" in str(p.get("_markdown", ""))
                                    for p in c.props.values()), 15.0)
        assert len(room_.private) == 1
        run = next(iter(room_.private.values()))
        assert any(run.url in str(p.get("_markdown", "")) for p in s.props.values())
    room_.free(run.owner)


def test_connect_leave_and_fork_churn_leave_threads_flat(
        room: tuple[Classroom, list[str]]) -> None:
    room_, _ = room
    for _ in range(3):
        student(room_).close()
    run = room_.fork(3000)
    room_.free(3000)
    time.sleep(1.0)
    base = threading.active_count()
    ports = set()
    for _ in range(3):
        clients = [student(room_) for _ in range(5)]
        for c in clients:
            c.close()
        again = room_.fork(3000)
        assert not isinstance(again, str)
        ports.add(again.dashboard.port)
        room_.free(3000)
    assert not isinstance(run, str) and ports == {run.dashboard.port}   # a freed port is reused
    assert wait_for(lambda: threading.active_count() <= base + 2, 15.0), \
        f"{threading.active_count()} threads, {base} before"
