"""A dashboard recording on a full disk: the failure is found within a second, said in the
panel, the Record box unticks, no partial file keeps the disk full, and ``clmpc serve``
ends with one error line and exit status 2 (no traceback), also when stopped by SIGTERM.

The full disk is a small tmpfs in a private mount namespace (:func:`helpers.in_small_tmpfs`),
filled after the recording has started. (A disk full before it starts is refused at the
start: "cannot record to …: No space left on device".)
"""

from __future__ import annotations

import shlex
import sys
import textwrap
from pathlib import Path

import pytest
from helpers import FULL, free_port, in_small_tmpfs

PYTHON = shlex.quote(sys.executable)
ROOT = Path(__file__).resolve().parents[2]

pytestmark = pytest.mark.slow

TOGGLE = textwrap.dedent("""
    import sys, time
    from pathlib import Path
    from clmpc_app.config import presets
    from clmpc_app.dashboard import Dashboard
    from clmpc_app.runner import SPEED_FASTEST, Runner
    folder = Path(sys.argv[1])
    # a long run at full speed: the failure is found while samples come, within a second
    runner = Runner(presets.load("paper").replace({"sim.duration": 3600.0})).start()
    dash = Dashboard(runner, port=int(sys.argv[2]))
    view = dash.panel.recording
    view.record_dir = folder
    assert view.start_recording(folder / "r.rrd")
    try:                                   # the disk fills up while the run is recorded
        with open(folder / "fill", "wb") as fh:
            while True:
                fh.write(bytes(65536))
    except OSError:
        pass
    runner.set_speed(SPEED_FASTEST)
    runner.play()
    deadline = time.monotonic() + 60
    while view.failure is None and time.monotonic() < deadline:
        time.sleep(0.05)
    print("failure:", view.failure)
    print("checked:", view.record.value, "recorder:", view.recorder)
    print("message:", dash.panel.messages.line.content)
    print("running:", runner.alive)
    dash.stop(); runner.stop()
""")


def test_the_record_toggle_reports_a_full_disk_and_leaves_no_partial_file(tmp_path):
    (tmp_path / "toggle.py").write_text(TOGGLE)
    out = in_small_tmpfs(tmp_path / "mnt", (
        f'RUST_LOG=off {PYTHON} {shlex.quote(str(tmp_path / "toggle.py"))} "$D" {free_port()}; '
        'echo "rc=$?"; '
        'ls -A "$D"'), size="1m")
    lines = out.stdout.splitlines()
    assert "rc=0" in lines, out
    failure = next(line for line in lines if line.startswith("failure:"))
    assert "No space left on device (ENOSPC)" in failure, out
    assert "checked: False recorder: None" in lines, "the Record box still claims to record"
    message = next(line for line in lines if line.startswith("message:"))
    assert "recording failed" in message and "ENOSPC" in message
    assert "running: True" in lines, "the simulation must go on without its recording"
    assert lines[lines.index("rc=0") + 1:] == ["fill"], "the unfinished recording stays"
    assert "Traceback" not in out.stderr, out.stderr


def _serve(flags: str) -> str:
    """Start ``clmpc serve FLAGS --record $D/r.rrd`` in the background and wait for it."""
    return (f'{PYTHON} -m clmpc_app serve {flags} --record "$D/r.rrd" '
            '> "$HOME_OUT/out" 2> "$HOME_OUT/err" & pid=$!; '
            'for i in $(seq 600); do grep -q "clmpc dashboard:" "$HOME_OUT/out" && break; '
            'sleep 0.1; done; ')


#: SIGTERM, then the exit status, the files left and stderr. Bounded: a process that does not
#: end within 30 s is shown ("hung" and its stacks) and killed, not waited on.
STOP = ('kill -TERM $pid; '
        'for i in $(seq 300); do kill -0 $pid 2>/dev/null || break; sleep 0.1; done; '
        'if kill -0 $pid 2>/dev/null; then echo hung; py-spy dump --native --pid $pid; '
        'kill -KILL $pid; fi; '
        'wait $pid; echo "rc=$?"; ls -A "$D"; echo "--- err"; cat "$HOME_OUT/err"')


#: A client connects (which starts the run at 1×) and waits until every browser is told that the
#: recording failed: the run writes after the disk filled up, so the failure is certain.
WAIT_FOR_FAILURE = textwrap.dedent("""
    import sys
    from bench_load import WireClient
    with WireClient(sys.argv[1]) as client:
        told = client.pump(lambda c: any(n.get("title") == "Recording failed"
                                         for n in c.notifications), 30.0)
    print("told" if told else "not told")
""")


def test_clmpc_serve_stopped_by_sigterm_on_a_full_disk_is_one_error_line(tmp_path):
    (tmp_path / "wait.py").write_text(WAIT_FOR_FAILURE)
    port = free_port()
    bench = shlex.quote(str(ROOT / "bench"))
    script = (_serve(f"--port {port}") + FULL +
              f'PYTHONPATH={bench}:${{PYTHONPATH:-}} {PYTHON} "$HOME_OUT/wait.py" '
              f'ws://127.0.0.1:{port}; ' + STOP)
    out = in_small_tmpfs(tmp_path / "mnt", f'HOME_OUT={shlex.quote(str(tmp_path))}; {script}',
                         size="1m")
    lines = out.stdout.splitlines()
    assert lines[0] == "told", out
    assert "hung" not in lines, "the process did not end after SIGTERM:\n" + out.stdout
    err = lines[lines.index("--- err") + 1:]
    assert "rc=2" in lines, out
    assert lines[lines.index("rc=2") + 1:lines.index("--- err")] == ["fill"], \
        "the partial recording stays on the full disk"
    assert len(err) == 1 and err[0].startswith("error: --record: "), err
    assert "No space left on device (ENOSPC)" in err[0]


def test_clmpc_serve_paused_on_a_full_disk_ends_after_sigterm(tmp_path):
    """Paused, nothing is written after the fill but the recording's last bytes at SIGTERM.
    Whether they fit the tmpfs's last page or not, the process ends (rerun's exit hook could
    wait for ever on a file writer that failed): with the recording whole, or with its error
    line and no file."""
    script = _serve(f"--paused --port {free_port()}") + FULL + STOP
    out = in_small_tmpfs(tmp_path / "mnt", f'HOME_OUT={shlex.quote(str(tmp_path))}; {script}',
                         size="1m")
    lines = out.stdout.splitlines()
    assert "hung" not in lines, "the process did not end after SIGTERM:\n" + out.stdout
    files = lines[1:lines.index("--- err")]
    err = lines[lines.index("--- err") + 1:]
    if lines[0] == "rc=0":
        assert files == ["fill", "r.rrd"] and err == [], out
    else:
        assert lines[0] == "rc=2" and files == ["fill"], out
        assert len(err) == 1 and err[0].startswith("error: --record: "), err
