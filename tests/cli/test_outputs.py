"""Output files of ``clmpc run``: failures are ``error:`` lines, writes are atomic, modes kept.

A full disk is made for real: a small tmpfs mounted in a private mount namespace
(``unshare --user --map-root-user --mount``, or ``unshare --mount`` as root), where the run
writes its outputs. Where no namespace can be made (containers without user namespaces), the
same tests run with a file-size limit (``RLIMIT_FSIZE``: writes fail with EFBIG, an OSError
like ENOSPC), so the behaviour is tested everywhere; only the tmpfs variant is skipped, with
the reason.
"""

from __future__ import annotations

import json
import os
import resource
import shlex
import shutil
import stat
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import FULL, in_small_tmpfs

from clmpc_app.cli.command import main
from clmpc_app.cli.errors import MAX_ERROR_CHARS, error_line
from clmpc_app.config import presets
from clmpc_app.core.params import ParamError, Params
from clmpc_app.outputs import export
from clmpc_app.support import atomic

CLMPC = f"{shlex.quote(sys.executable)} -m clmpc_app"


def one_error_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert "Traceback" not in err
    return lines[0]


def with_file_size_limit(limit: int, args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    """``clmpc ARGS`` with RLIMIT_FSIZE = ``limit`` bytes (Python ignores SIGXFSZ, so a write
    past it fails with EFBIG)."""
    def limit_size() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    return subprocess.run([sys.executable, "-m", "clmpc_app", *args], capture_output=True,
                          text=True, timeout=180, cwd=cwd, preexec_fn=limit_size,
                          env={**os.environ, "PYTHONDONTWRITEBYTECODE": "1"})




# ------------------------------------------------------------------------- a full disk
@pytest.mark.slow
@pytest.mark.parametrize("flag, name", [("--metrics", "m.json"), ("--export", "e.npz"),
                                        ("--export", "e.csv")])
def test_enospc_is_an_error_line_and_the_previous_file_survives(flag, name, tmp_path):
    fill = FULL if flag == "--metrics" else ""   # an export does not fit in 256 KiB anyway
    out = in_small_tmpfs(tmp_path / "mnt", (
        f'printf previous > "$D/{name}"; {fill}'
        f'{CLMPC} run paper --quiet {flag} "$D/{name}"; echo "rc=$?"; '
        f'echo "content=$(cat "$D/{name}")"; ls -A "$D"'), size="256k")
    lines = out.stdout.splitlines()
    assert "rc=2" in lines, out
    line = one_error_line(out.stderr)
    assert f"{flag} {tmp_path / 'mnt' / name}: cannot write: No space left on device (ENOSPC)" \
        in line and "the previous file is unchanged" in line
    assert "content=previous" in lines
    left = set(lines[lines.index("content=previous") + 1:])
    assert left <= {name, "fill"}, f"temporary files left behind: {left}"


@pytest.mark.slow
def test_enospc_on_every_output_at_once_stops_the_run_with_one_line(tmp_path):
    """The first output to fail (the recording or the export, both written during the run)
    stops the run; the partial files are removed, nothing is left behind."""
    out = in_small_tmpfs(tmp_path / "mnt", (
        FULL + f'{CLMPC} run paper --quiet --metrics "$D/m.json" --export "$D/e.npz" '
        f'--record "$D/r.rrd"; echo "rc=$?"; ls -A "$D"'), size="64k")
    assert "rc=2" in out.stdout.splitlines(), out
    line = one_error_line(out.stderr)
    assert ("--record" in line or "--export" in line) and "No space left on device" in line
    assert set(out.stdout.splitlines()[1:]) <= {"fill"}


@pytest.mark.slow
def test_a_record_on_a_full_disk_is_an_error_line(tmp_path):
    """rerun reports a failed file sink as a RuntimeError when the recording is closed; its own
    log lines are silenced (RUST_LOG=off unless set), so stderr holds our one line."""
    out = in_small_tmpfs(tmp_path / "mnt", (
        f'{CLMPC} run paper --quiet --record "$D/r.rrd"; echo "rc=$?"; ls -A "$D"'),
        size="128k")
    lines = out.stdout.splitlines()
    assert lines[0] == "rc=2", out
    line = one_error_line(out.stderr)
    assert "--record" in line and "No space left on device (ENOSPC)" in line, line
    assert "no file was written" in line
    assert lines[1:] == [], f"the unfinished recording stays on the full disk: {lines[1:]}"


@pytest.mark.slow
@pytest.mark.parametrize("flag, name, limit", [("--metrics", "m.json", 256),
                                               ("--export", "e.npz", 100_000),
                                               ("--export", "e.csv", 100_000)])
def test_efbig_is_an_error_line_and_the_previous_file_survives(flag, name, limit, tmp_path):
    """The same as the ENOSPC case, made with RLIMIT_FSIZE (works without namespaces)."""
    target = tmp_path / name
    target.write_text("previous")
    out = with_file_size_limit(limit, ["run", "paper", "--quiet", flag, str(target)], tmp_path)
    assert out.returncode == 2, out.stderr
    line = one_error_line(out.stderr)
    assert f"{flag} {target}: cannot write: File too large (EFBIG)" in line
    assert target.read_text() == "previous"
    assert sorted(p.name for p in tmp_path.iterdir()) == [name]


# ------------------------------------------------------------------------- unwritable places
@pytest.mark.slow
def test_a_read_only_file_system_is_refused_up_front(tmp_path):
    out = in_small_tmpfs(tmp_path / "mnt", (
        'printf previous > "$D/m.json"; mount -o remount,ro "$D"; '
        f'{CLMPC} run paper --quiet --metrics "$D/m.json"; echo "rc=$?"; cat "$D/m.json"'),
        size="64k")
    assert out.stdout.splitlines() == ["rc=2", "previous"], out
    assert "is not writable (read-only file system)" in one_error_line(out.stderr)


def unprivileged() -> list[str]:
    """A command prefix under which permission bits apply (root without DAC override)."""
    if os.geteuid() != 0:
        return []
    if shutil.which("setpriv") is None:
        pytest.skip("running as root and setpriv (util-linux) is not installed")
    return ["setpriv", "--bounding-set=-dac_override,-dac_read_search"]


@pytest.mark.slow
def test_no_permission_is_refused_up_front(tmp_path):
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o500)
    out = subprocess.run([*unprivileged(), sys.executable, "-m", "clmpc_app", "run", "paper",
                          "--quiet", "--metrics", str(folder / "m.json")],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 2, out.stderr
    assert f"folder '{folder}' is not writable (no permission)" in one_error_line(out.stderr)


@pytest.mark.slow
def test_no_permission_at_write_time_is_an_error_line(tmp_path):
    """The folder becomes read-only during the run: the export's rename and the metrics'
    temporary file then fail with EACCES; the previous files stay."""
    import time

    m, e = tmp_path / "m.json", tmp_path / "e.csv"
    m.write_text("old metrics")
    e.write_text("old export")
    proc = subprocess.Popen([*unprivileged(), sys.executable, "-m", "clmpc_app", "run",
                             "paper", "--duration", "300", "--quiet", "--metrics", str(m),
                             "--export", str(e)], stderr=subprocess.PIPE, text=True)
    try:   # the first chunk is 8192 of the 30 001 samples: most of the run is still ahead
        deadline = time.monotonic() + 60
        while not list(tmp_path.glob(".e.csv.*.tmp")):     # the export is being written
            assert proc.poll() is None and time.monotonic() < deadline
            time.sleep(0.02)
        tmp_path.chmod(0o500)
        _out, err = proc.communicate(timeout=120)
    finally:
        tmp_path.chmod(0o700)
    assert proc.returncode == 2, err
    line = one_error_line(err)
    assert "--metrics" in line and "Permission denied (EACCES)" in line
    assert "(also failed: --export)" in line
    assert m.read_text() == "old metrics" and e.read_text() == "old export"
    # The export's temporary file cannot be removed from a folder that is not writable.
    left = sorted(p.name for p in tmp_path.iterdir() if p not in (m, e))
    assert len(left) == 1 and left[0].startswith(".e.csv.") and left[0].endswith(".tmp")


# ------------------------------------------------------------------------- atomic writes
def test_a_failed_export_leaves_no_temporary_files_and_the_old_export(tmp_path):
    target = tmp_path / "e.npz"
    target.write_bytes(b"old")
    writer = export.ColumnWriter(target)
    writer.write({c: np.zeros(5) for c in export.COLUMNS})
    assert len(list(tmp_path.iterdir())) == 2          # the target and the .parts folder
    writer.discard()
    assert target.read_bytes() == b"old" and list(tmp_path.iterdir()) == [target]


@pytest.mark.slow
@pytest.mark.parametrize("suffix, partial", [(".csv", ".tmp"), (".npz", ".parts")])
def test_sigkill_mid_run_leaves_the_previous_export_and_metrics(suffix, partial, tmp_path):
    """The partial export stays beside the target: ``.e.csv.XXXXXXXX.tmp``, or for an npz
    the folder of its column files, ``.e.npz.XXXXXXXX.parts``."""
    import signal
    import time

    m, e = tmp_path / "m.json", tmp_path / f"e{suffix}"
    m.write_text("old metrics")
    e.write_text("old export")
    proc = subprocess.Popen([sys.executable, "-m", "clmpc_app", "run", "paper", "--duration",
                             "3000", "--quiet", "--metrics", str(m), "--export", str(e)])
    deadline = time.monotonic() + 120.0       # mid-run: its first chunk is in the partial
    while not any(tmp_path.glob(f".e{suffix}.*{partial}")) and time.monotonic() < deadline:
        assert proc.poll() is None
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    assert m.read_text() == "old metrics" and e.read_text() == "old export"
    left = [p for p in tmp_path.iterdir() if p not in (m, e)]
    assert [p.name.startswith(f".e{suffix}.") and p.name.endswith(partial) for p in left] \
        == [True]


def test_streamed_exports_equal_a_single_write(tmp_path):
    from clmpc_app.core.closed_loop import run

    cols = run(presets.load("paper").replace({"sim.duration": 3.0})).columns
    for suffix in (".npz", ".csv"):
        one = export.write_columns(tmp_path / f"one{suffix}", cols, complete=False)
        w = export.ColumnWriter(tmp_path / f"many{suffix}")
        for i in range(0, len(cols["t"]), 7):
            w.write({k: v[i:i + 7] for k, v in cols.items()})
        many = w.close(complete=False)
        if suffix == ".csv":
            assert one.read_text() == many.read_text()
            assert one.read_text().startswith("# incomplete")
        else:
            a, b = np.load(one), np.load(many)
            assert a.files == b.files and int(b["complete"]) == 0
            for k in a.files:
                np.testing.assert_array_equal(a[k], b[k])


# ------------------------------------------------------------------------- modes and links
def test_new_files_follow_the_umask_and_replaced_files_keep_their_mode(tmp_path):
    old = os.umask(0o027)
    try:
        new = atomic.write_text_atomic(tmp_path / "new.json", "{}")
        assert stat.S_IMODE(new.stat().st_mode) == 0o640
        kept = tmp_path / "kept.csv"
        kept.write_text("x")
        kept.chmod(0o604)
        export.write_columns(kept, {c: np.zeros(2) for c in export.COLUMNS})
        assert stat.S_IMODE(kept.stat().st_mode) == 0o604 and kept.read_text() != "x"
        private = tmp_path / "private.json"
        private.write_text("secret")
        private.chmod(0o600)
        f = atomic.AtomicFile(private)          # the new content, while it is written
        assert stat.S_IMODE(f.tmp.stat().st_mode) == 0o600
        f.write(b"new secret")
        assert stat.S_IMODE(f.commit().stat().st_mode) == 0o600
        npz = tmp_path / "e.npz"
        export.write_columns(npz, {c: np.zeros(2) for c in export.COLUMNS})
        assert stat.S_IMODE(npz.stat().st_mode) == 0o640
    finally:
        os.umask(old)


def test_a_symlinked_output_is_followed_and_stays_a_link(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "runs").mkdir()
    real = tmp_path / "runs" / "latest.json"
    real.write_text("old")
    real.chmod(0o600)
    link = tmp_path / "m.json"
    link.symlink_to(real)
    assert main(["run", "paper", "--duration", "1", "--quiet", "--metrics", str(link)]) == 0
    assert link.is_symlink() and os.readlink(link) == str(real)
    assert json.loads(real.read_text())["steps"] == 101
    assert stat.S_IMODE(real.stat().st_mode) == 0o600
    dangling = tmp_path / "d.json"
    dangling.symlink_to(tmp_path / "runs" / "new.json")
    assert main(["run", "paper", "--duration", "1", "--quiet", "--metrics", str(dangling)]) == 0
    assert dangling.is_symlink() and (tmp_path / "runs" / "new.json").is_file()
    broken = tmp_path / "b.json"
    broken.symlink_to(tmp_path / "nowhere" / "x.json")
    assert main(["run", "paper", "--quiet", "--metrics", str(broken)]) == 2
    assert "(a link to" in one_error_line(capsys.readouterr().err)


# ------------------------------------------------------------------------- small ones
def test_error_lines_are_cut_at_a_few_hundred_characters(capsys):
    key = "k" * 100_000
    assert main(["run", "paper", "--set", f"{key}=1"]) == 2
    assert len(one_error_line(capsys.readouterr().err)) <= MAX_ERROR_CHARS
    assert main(["run", "a/" * 50_000 + "x.toml"]) == 2       # the path is in the message
    line = one_error_line(capsys.readouterr().err)
    assert len(line) == MAX_ERROR_CHARS and line.startswith("error: preset file 'a/a/")
    assert line.count("…") >= 1 and line.endswith("x.toml'")
    assert error_line("a\nb\x1b[31m") == "error: a\\nb\\x1b[31m"
    # the start and the end (the reason) stay, the middle goes
    assert error_line("x" * 1000 + " because", 50) == (
        "error: " + "x" * 26 + "…" + "x" * 8 + " because")


def test_save_user_refuses_a_name_with_a_trailing_newline(tmp_path, monkeypatch):
    monkeypatch.setenv("CLMPC_PRESET_DIR", str(tmp_path))
    for bad in ("mine\n", "mine\n\n", "\nmine", "mi\nne"):
        with pytest.raises(ParamError, match="is not allowed"):
            presets.save_user(Params(), bad)
    assert list(tmp_path.iterdir()) == []
    assert presets.save_user(Params(), "mine").name == "mine.toml"


def test_a_name_too_long_is_an_error_line_that_shows_the_reason(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    for path in ("a" * 300 + ".json", "a/" * 3000 + "m.json"):
        assert main(["run", "paper", "--metrics", path]) == 2
        line = one_error_line(capsys.readouterr().err)
        assert line.endswith(".json: File name too long") and len(line) < MAX_ERROR_CHARS
