"""Damaged sweep folders, the folder lock, a run written twice, a huge ``choice`` (issue 21,
item 7).

A damaged folder (a truncated part, a part whose ``run`` is text or out of range, a manifest
missing a key, ``.lock`` a folder) is one ``error:`` line naming the file and what is wrong,
from ``clmpc sweep summary``, ``clmpc serve --sweep`` and ``clmpc sweep``; a resume moves a
bad part to ``parts/rejected/`` with a warning line and runs its runs again, or says what to
delete.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from helpers import free_port

from clmpc_app.cli.command import main
from clmpc_app.dashboard.sweep_browser import SweepCatalog
from clmpc_app.sweep import store, summary
from clmpc_app.sweep.spec import SweepError

#: each test writes and reads a sweep folder with real runs
pytestmark = pytest.mark.slow

SWEEP = """\
name = "damage"
base = "paper"
[set]
"sim.duration" = 2.0
[grid]
"sim.seed" = [0, 1, 2, 3, 4, 5, 6, 7]
"""


@pytest.fixture(scope="module")
def done(tmp_path_factory) -> tuple[Path, Path]:
    """The sweep above, finished, one run per part file."""
    root = tmp_path_factory.mktemp("damage")
    file = root / "damage.toml"
    file.write_text(SWEEP)
    proc = subprocess.run([sys.executable, "-m", "clmpc_app", "sweep", str(file), "--out",
                           str(root / "done"), "--workers", "1", "--batch-size", "1",
                           "--quiet"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    return file, root / "done"


def parts(folder: Path) -> list[Path]:
    return sorted((folder / "parts").glob("part-*.parquet"))


def partial(done: tuple[Path, Path], tmp_path: Path) -> Path:
    """A copy of the finished sweep without its results and its last part (run 7)."""
    folder = tmp_path / "sweep"
    shutil.copytree(done[1], folder)
    (folder / "results.parquet").unlink()
    shutil.rmtree(folder / "summary")
    parts(folder)[-1].unlink()
    return folder


def _with_runs(part: Path, runs: pa.Array) -> None:
    table = pq.read_table(part)
    pq.write_table(table.set_column(0, "run", runs), part)


def truncate(folder: Path) -> Path:
    part = parts(folder)[2]
    part.write_bytes(part.read_bytes()[: part.stat().st_size // 2])
    return part


def run_as_text(folder: Path) -> Path:
    part = parts(folder)[2]
    _with_runs(part, pa.array(["2"]))
    return part


def run_999(folder: Path) -> Path:
    part = parts(folder)[2]
    _with_runs(part, pa.array([999], pa.int64()))
    return part


def run_minus_1(folder: Path) -> Path:
    part = parts(folder)[2]
    _with_runs(part, pa.array([-1], pa.int64()))
    return part


PART_DAMAGE = {
    "truncated": (truncate, "damaged part file: cannot be read (ArrowInvalid"),
    "run is text": (run_as_text, "damaged part file: its 'run' column holds string values"),
    "run 999": (run_999, "damaged part file: holds run 999; the sweep's runs are 0 … 7"),
    "run -1": (run_minus_1, "damaged part file: holds run -1; the sweep's runs are 0 … 7"),
}


def one_error_line(err: str) -> str:
    assert err.startswith("error: ") and err.count("\n") == 1, err
    assert "Traceback" not in err
    return err


@pytest.mark.parametrize("case", sorted(PART_DAMAGE))
def test_a_damaged_part_is_an_error_line_to_readers_and_set_aside_by_a_resume(
        case, done, tmp_path, capsys):
    damage, expected = PART_DAMAGE[case]
    folder = partial(done, tmp_path)
    bad = damage(folder)
    assert main(["sweep", "summary", str(folder)]) == 2
    err = one_error_line(capsys.readouterr().err)
    assert err.startswith(f"error: {bad}: {expected}"), err
    assert err.endswith("; a resume moves it to parts/rejected/ and reruns its runs (or "
                        "delete it)\n"), err
    with pytest.raises(SweepError, match="damaged part file"):
        SweepCatalog(folder)
    assert main(["serve", "--sweep", str(folder), "--port", str(free_port())]) == 2
    assert one_error_line(capsys.readouterr().err).startswith(f"error: {bad}: {expected}")

    assert main(["sweep", str(done[0]), "--out", str(folder), "--workers", "1",
                 "--quiet"]) == 0
    err = capsys.readouterr().err
    assert err.startswith(f"warning: {bad}: {expected.removeprefix('damaged part file: ')}")
    assert f"; moved to {folder / 'parts' / 'rejected'}/ and its runs will run again" in err
    assert err.count("\n") == 1, err
    assert (folder / "parts" / "rejected" / bad.name).exists() and not bad.exists()
    table = pq.read_table(folder / "results.parquet")
    assert table["run"].to_pylist() == list(range(8))      # runs 2 and 7 ran again
    assert table["sim.seed"].to_pylist() == list(range(8))
    assert main(["sweep", "summary", str(folder), "--quiet"]) == 0


def test_a_manifest_missing_a_key_says_what_to_delete(done, tmp_path, capsys):
    folder = partial(done, tmp_path)
    manifest = json.loads((folder / "manifest.json").read_text())
    del manifest["runs"]
    (folder / "manifest.json").write_text(json.dumps(manifest))
    expected = (f"error: {folder / 'manifest.json'}: damaged manifest: missing key 'runs'; "
                f"delete the folder {folder} (or choose another --out) and run the sweep again")
    for args in (["sweep", "summary", str(folder)],
                 ["sweep", str(done[0]), "--out", str(folder), "--workers", "1"],
                 ["serve", "--sweep", str(folder), "--port", str(free_port())],
                 ["run", "--from-sweep", f"{folder}:1"]):
        assert main(args) == 2, args
        assert one_error_line(capsys.readouterr().err) == expected + "\n"
    with pytest.raises(SweepError, match="missing key 'runs'"):
        SweepCatalog(folder)
    for broken, what in (("[]", "a JSON list, not an object"),
                         ('{"name": "x", "hash": "h", "runs": "8", "swept": [], '
                          '"normalized": {}}', "'runs' is '8', not a whole number"),
                         ("{", "cannot be read (JSONDecodeError")):
        (folder / "manifest.json").write_text(broken)
        assert main(["sweep", "summary", str(folder)]) == 2
        assert what in one_error_line(capsys.readouterr().err)


def test_a_lock_that_is_a_folder_says_what_to_delete(done, tmp_path, capsys):
    folder = partial(done, tmp_path)
    (folder / ".lock").unlink(missing_ok=True)
    (folder / ".lock").mkdir()
    assert main(["sweep", str(done[0]), "--out", str(folder), "--workers", "1"]) == 2
    lock = folder / ".lock"
    assert one_error_line(capsys.readouterr().err) == (
        f"error: --out {folder}: .lock is a folder, not a lock file; delete it "
        f"(rmdir {lock}) and run again\n")
    assert lock.is_dir() and len(parts(folder)) == 7          # nothing touched
    (folder / ".lock").rmdir()
    victim = tmp_path / "victim.txt"
    victim.write_text("keep me")
    (folder / ".lock").symlink_to(victim)
    assert main(["sweep", str(done[0]), "--out", str(folder), "--workers", "1"]) == 2
    assert "is a symbolic link, not a lock file" in one_error_line(capsys.readouterr().err)
    assert victim.read_text() == "keep me"      # the pid was not written through the link


def test_a_damaged_results_file_says_what_to_delete(done, tmp_path, capsys):
    folder = tmp_path / "sweep"
    shutil.copytree(done[1], folder)
    results = folder / "results.parquet"
    results.write_bytes(results.read_bytes()[:100])
    assert main(["sweep", "summary", str(folder)]) == 2
    err = one_error_line(capsys.readouterr().err)
    assert err.startswith(f"error: {results}: cannot be read (")
    assert "delete it and run the sweep again" in err
    assert main(["sweep", str(done[0]), "--out", str(folder), "--quiet"]) == 0  # rebuilt
    assert pq.read_table(results)["run"].to_pylist() == list(range(8))


def test_a_second_sweep_on_a_folder_in_use_is_refused(done, tmp_path, capsys):
    long = tmp_path / "long.toml"
    long.write_text(SWEEP.replace("2.0", "20.0").replace("[0, 1, 2, 3, 4, 5, 6, 7]",
                                                         str(list(range(40)))))
    out = tmp_path / "busy"
    proc = subprocess.Popen([sys.executable, "-m", "clmpc_app", "sweep", str(long), "--out",
                             str(out), "--workers", "1", "--batch-size", "1", "--quiet"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while not parts(out) and time.monotonic() < deadline:
            assert proc.poll() is None, proc.communicate()
            time.sleep(0.02)
        assert parts(out), "the first sweep wrote no part"
        before = {p.name for p in parts(out)}
        assert main(["sweep", str(long), "--out", str(out), "--workers", "1"]) == 2
        assert one_error_line(capsys.readouterr().err) == (
            f"error: --out {out}: in use by another clmpc sweep (pid {proc.pid}); wait for it "
            "to finish or stop it\n")
        assert before <= {p.name for p in parts(out)}          # the refusal removed nothing
        assert (out / "manifest.json").exists()
    finally:
        proc.kill()
        proc.communicate()


def test_a_run_written_twice_is_one_row_and_the_same_one_whatever_the_order(tmp_path):
    keys = ("sim.seed",)
    ok = [{"run": 3, "status": "ok", "error": None, "sim.seed": 3, "steps": 10}]
    failed = [{"run": 3, "status": "failed", "error": "WorkerLost: x", "sim.seed": 3},
              {"run": 4, "status": "ok", "error": None, "sim.seed": 4, "steps": 11}]
    a = tmp_path / "part-0000003-aaaaaaaa.parquet"
    b = tmp_path / "part-0000003-bbbbbbbb.parquet"
    pq.write_table(store.rows_table(keys, failed), a)
    pq.write_table(store.rows_table(keys, ok), b)
    for order in ([a, b], [b, a]):
        table = store.merge_tables(keys, order)
        assert table["run"].to_pylist() == [3, 4]
        assert table.to_pylist()[0]["status"] == "failed"     # the part named first wins
        table = store.merge_tables(keys, order, n_runs=5)
        assert table["run"].to_pylist() == [3, 4]


def test_a_run_written_twice_on_disk_gives_one_results_row(done, tmp_path, capsys):
    folder = tmp_path / "sweep"
    shutil.copytree(done[1], folder)
    first = parts(folder)[0]
    shutil.copy(first, folder / "parts" / (first.name[:13] + "00000000.parquet"))
    (folder / "results.parquet").unlink()
    assert main(["sweep", str(done[0]), "--out", str(folder), "--quiet"]) == 0
    assert capsys.readouterr().err == ""
    assert pq.read_table(folder / "results.parquet")["run"].to_pylist() == list(range(8))


def _huge_manifest(key: str, values: list, n: int) -> dict:
    return {"name": "huge", "hash": "h", "runs": n, "swept": [key],
            "normalized": {"base": {}, "set": {}, "grid": {},
                           "random": {key: {"dist": "choice", "values": values}}}}


def test_the_summary_of_a_choice_over_a_million_values_has_a_few_groups(tmp_path, capsys):
    n = 200
    values = list(range(1_000_000))
    rows = [{"run": i, "status": "ok", "error": None, "sim.seed": values[i * 4999],
             "w_err_final": float(i)} for i in range(n)]
    folder = tmp_path / "huge"
    (folder / "parts").mkdir(parents=True)
    (folder / "manifest.json").write_text(json.dumps(_huge_manifest("sim.seed", values, n)))
    pq.write_table(store.rows_table(["sim.seed"], rows), folder / "parts" / "part-0.parquet")
    assert main(["sweep", "summary", str(folder), "--quiet"]) == 0
    data = json.loads((folder / "summary" / "summary.json").read_text())
    groups = data["tables"]["sim.seed"]["groups"]
    assert len(groups) == summary.MAX_BINS and sum(g["runs"] for g in groups) == n


def test_a_text_choice_with_many_values_keeps_the_most_frequent_and_one_more_group():
    n, key = 300, "name"
    values = [f"v{i}" for i in range(100_000)]
    picks = ["v5"] * 100 + [f"v{i}" for i in range(200)]
    rows = [{"run": i, "status": "ok", "error": None, key: picks[i]} for i in range(n)]
    table = store.rows_table([key], rows)
    data = summary.compute(table, _huge_manifest(key, values, n))
    groups = data["tables"][key]["groups"]
    assert len(groups) == summary.MAX_LEVELS
    assert groups[0]["value"] == "v5" and groups[0]["runs"] == 101
    assert groups[-1]["value"] == f"… and {100_000 - (summary.MAX_LEVELS - 1)} more"
    assert sum(g["runs"] for g in groups) == n


def test_a_damaged_summary_is_written_anew_and_a_file_in_its_place_is_an_error_line(
        done, tmp_path, capsys):
    folder = tmp_path / "sweep"
    shutil.copytree(done[1], folder)
    (folder / "summary" / "summary.json").write_text("{")    # newer than results.parquet
    assert main(["sweep", str(done[0]), "--out", str(folder), "--quiet"]) == 0
    assert json.loads((folder / "summary" / "summary.json").read_text())["runs"] == 8
    shutil.rmtree(folder / "summary")
    (folder / "summary").write_text("not a folder")
    assert main(["sweep", "summary", str(folder)]) == 2
    assert one_error_line(capsys.readouterr().err).startswith(
        f"error: {folder / 'summary'}: cannot create the summary folder (FileExistsError")
