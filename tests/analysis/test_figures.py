"""``clmpc figures``: the paper's Figs. 2–5 as PNG and SVG plus index.html, from a preset or an
exported run; bad input is one ``error:`` line with status 2."""

from __future__ import annotations

import re
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import assert_same_value

from clmpc_app.analysis import figures, metrics
from clmpc_app.config import presets
from clmpc_app.core.closed_loop import run
from clmpc_app.outputs import export

NAMES = [f"{n}.{ext}" for n in figures.FIGURES for ext in ("png", "svg")]


def clmpc(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "clmpc_app", *args], capture_output=True,
                          text=True, timeout=300, cwd=cwd)


def png_size(data: bytes) -> tuple[int, int]:
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR"
    return struct.unpack(">II", data[16:24])


def check_folder(out: Path) -> str:
    """The 8 figure files and index.html exist, are non-empty, and the PNGs have their size."""
    assert sorted(p.name for p in out.iterdir()) == sorted([*NAMES, "index.html"])
    for name in figures.FIGURES:
        png = (out / f"{name}.png").read_bytes()
        assert png_size(png) == figures.png_size(name), name
        svg = (out / f"{name}.svg").read_text()
        assert "<svg" in svg and svg.rstrip().endswith("</svg>") and len(svg) > 10_000, name
    page = (out / "index.html").read_text()
    for name in figures.FIGURES:
        assert f'src="{name}.png"' in page and f'href="{name}.svg"' in page
    return page


def table_row(page: str, label: str) -> list[str]:
    row = re.search(rf"<tr><td>{re.escape(label)}</td>(.*?)</tr>", page)
    assert row, label
    return re.findall(r"<td>(.*?)</td>", row.group(1))


@pytest.fixture(scope="module")
def paper_run():
    result = run(presets.load("paper"))
    return result, metrics.compute(result)


@pytest.mark.slow
def test_figures_of_the_paper_preset(tmp_path, paper_run):
    out = tmp_path / "figs"
    res = clmpc("figures", "paper", "--out", str(out))
    assert res.returncode == 0, res.stderr
    assert "wrote 9 files" in res.stdout
    page = check_folder(out)
    _, m = paper_run
    assert table_row(page, "switches to MPC") == [", ".join(f"{t:.2f} s" for t in
                                                             m["switch_times"])]
    assert table_row(page, "max |p|") == [f"{m['max_abs_p']:.1f} deg/s"]
    svg = (out / "fig2_performance.svg").read_text()
    for label in ("φ plant", "φ_rm reference model", "r command", "±p_max constraint",
                  "switch to MPC"):
        assert label in svg, label
    assert "adaptive controller and MPC" in (out / "fig4_phase.svg").read_text()


@pytest.mark.slow
def test_figures_of_an_exported_run_match_the_preset(tmp_path, paper_run):
    result, m = paper_run
    npz = tmp_path / "run.npz"
    export.write_columns(npz, result.columns)
    out = tmp_path / "from_npz"
    res = clmpc("figures", str(npz), "--out", str(out), "--quiet")
    assert res.returncode == 0, res.stderr
    assert res.stdout == ""
    page = check_folder(out)
    # The switches are recovered from the mode column, the metrics from the columns.
    from_file = figures.from_npz(npz, presets.load("paper"))
    got = from_file.metrics
    for key in ("t_full_rank", "switch_times", "switch_back_times", "w_err_at_switch",
                "w_err_final", "rms_cmd_pre", "rms_cmd_post", "frac_within_2deg_post",
                "max_abs_p", "p_excess_max_mpc", "qp_solves", "steps"):
        assert_same_value(got[key], m[key], rel=1e-6, where=key)
    assert table_row(page, "full rank of the history stack") == [f"{m['t_full_rank']:.2f} s"]
    # Same data, same pictures: with the same title both routes give identical files.
    from_file.label, from_file.controller = "paper", "clmpc"
    direct = figures.render(figures.from_result(result, m))
    assert direct["fig3_weights.png"] == figures.render(from_file)["fig3_weights.png"]


@pytest.mark.slow
def test_the_limits_drawn_follow_the_run(tmp_path):
    result = run(presets.load("paper").replace({"sim.duration": 5.0, "limits.p_max": 55.0}))
    fr = figures.from_result(result)
    assert fr.p_max == 55.0
    files = figures.render(fr)
    assert files == figures.render(fr)     # reproducible, byte for byte
    fig = figures.fig2_performance(fr)
    rate = fig.axes[1]
    bounds = sorted({float(y) for line in rate.get_lines() if line.get_linestyle() == "-."
                     for y in np.atleast_1d(line.get_ydata())})
    assert bounds == [-55.0, 55.0]


@pytest.mark.slow
def test_compare_overlays_the_other_controllers(tmp_path):
    out = tmp_path / "cmp"
    res = clmpc("figures", "paper", "--duration", "30", "--compare", "clmrac,mrac",
                "--out", str(out))
    assert res.returncode == 0, res.stderr
    page = check_folder(out)
    assert re.search(r"<tr><th></th><th>clmpc</th><th>clmrac</th><th>mrac</th></tr>", page)
    svg = (out / "fig2_performance.svg").read_text()
    assert "φ clmrac" in svg and "p mrac" in svg
    assert "W (clmrac)" in (out / "fig3_weights.svg").read_text()


@pytest.mark.slow
def test_compare_reads_sibling_exports_of_an_npz(tmp_path):
    base = presets.load("paper").replace({"sim.duration": 20.0})
    export.write_columns(tmp_path / "run.npz", run(base).columns)
    export.write_columns(tmp_path / "run.mrac.npz",
                         run(base.replace({"controller": "mrac"})).columns)
    out = tmp_path / "cmp"
    res = clmpc("figures", str(tmp_path / "run.npz"), "--compare", "mrac", "--out", str(out),
                "--set", "limits.p_max=70")
    assert res.returncode == 0, res.stderr
    page = check_folder(out)
    assert "<th>mrac</th>" in page
    assert "φ mrac" in (out / "fig2_performance.svg").read_text()
    res = clmpc("figures", str(tmp_path / "run.npz"), "--compare", "clmrac",
                "--out", str(out))
    assert res.returncode == 2 and "run.clmrac.npz does not exist" in res.stderr


@pytest.mark.slow
def test_a_lesson_gives_the_figures_of_its_last_run(tmp_path):
    out = tmp_path / "lesson"
    res = clmpc("figures", "lesson_4_constraints", "--out", str(out), "--quiet")
    assert res.returncode == 0, res.stderr
    page = check_folder(out)
    assert "Lesson “Constraints" in page and "last run" in page
    assert "(clmrac)" in page          # the lesson's last run flies CL-MRAC


def _bad_npz(tmp_path: Path) -> dict[str, Path]:
    other = tmp_path / "other.npz"
    np.savez(other, x=np.zeros(3))
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"not a zip file")
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    return {"other": other, "garbage": garbage, "file": a_file}


@pytest.mark.parametrize("args, match", [
    (["no_such_preset"], "unknown preset 'no_such_preset'"),
    (["{dir}/missing.npz"], "no such file"),
    (["{other}"], "not a clmpc export"),
    (["{garbage}"], "cannot read it as an .npz export"),
    (["paper", "--out", "{file}"], "is a file, not a folder"),
    (["paper", "--out", "{dir}/no/such/dir"], "does not exist"),
    (["paper", "--compare", "lqr"], "unknown controller 'lqr'"),
    (["paper", "--compare", "clmpc"], "the preset's own controller"),
    (["paper", "--set", "switch.eps_tl=0.1"], "did you mean 'switch.eps_tol'"),
    (["lesson_3_switch", "--compare", "mrac"], "a lesson changes its controller"),
])
@pytest.mark.slow
def test_bad_input_is_one_error_line(tmp_path, args, match):
    paths = _bad_npz(tmp_path)
    args = [a.format(dir=tmp_path, **paths) for a in args]
    if "--out" not in args:
        args += ["--out", str(tmp_path / "out")]
    res = clmpc("figures", *args)
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), res.stderr
    assert match in lines[0]
    assert not (tmp_path / "out").exists()


def test_npz_accepts_only_the_limits(tmp_path):
    npz = tmp_path / "run.npz"
    export.write_columns(npz, run(presets.load("paper").replace({"sim.duration": 2.0})).columns)
    res = clmpc("figures", str(npz), "--set", "switch.eps_tol=0.1", "--out", str(tmp_path / "o"))
    assert res.returncode == 2 and "only the limits drawn" in res.stderr


@pytest.mark.slow
def test_zip_for_the_dashboard_holds_every_file():
    import io
    import zipfile

    fr = figures.from_result(run(presets.load("paper").replace({"sim.duration": 3.0})))
    files = figures.render(fr)
    with zipfile.ZipFile(io.BytesIO(figures.zip_bytes(files, "paper-figures"))) as zf:
        assert sorted(zf.namelist()) == sorted(f"paper-figures/{n}" for n in files)
        assert zf.read("paper-figures/fig5_input.png") == files["fig5_input.png"]
