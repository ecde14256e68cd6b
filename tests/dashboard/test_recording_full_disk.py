"""A dashboard recording on a full disk: the failure is found within a second, said in the
panel, the Record box unticks and no partial file keeps the disk full. (``clmpc serve
--record`` stopped by SIGTERM on a full disk prints its one error line and returns 2, but
its process can then hang at exit in rerun's own cleanup: not tested, see the issue.)

The full disk is a small tmpfs in a private mount namespace (:func:`helpers.in_small_tmpfs`),
filled after the recording has started. (A disk full before it starts is refused at the
start: "cannot record to …: No space left on device".)
"""

from __future__ import annotations

import shlex
import sys
import textwrap

from helpers import free_port, in_small_tmpfs

PYTHON = shlex.quote(sys.executable)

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
