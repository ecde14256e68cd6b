"""Benchmark: scheduled true-plant changes (``plant.changes``), end to end.

Usage: ``python bench/bench_changes.py [--counts 2000,50000] [--duration 5]``

For each count N, writes a preset with N changes spread over a run of ``--duration`` seconds
and times, in a fresh process each, ``clmpc run FILE --quiet --metrics M.json`` (imports,
preset loading and validation of the schedule included), and in this process the three parts
alone: loading the preset, setting the simulation up, the run. Validation is once per
schedule and each change costs O(1) in the loop, so every figure grows linearly with N.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from clmpc_app.config import presets
from clmpc_app.core.closed_loop import Simulation, run
from clmpc_app.core.params import PAPER_W


def schedule_file(folder: Path, n: int, duration: float) -> Path:
    """A preset of ``n`` changes at evenly spaced times in [0, duration)."""
    lines = []
    for i in range(n):
        t = duration * i / n
        w = ", ".join(f"{x * (1.0 + 0.01 * (i % 5)):.6g}" for x in PAPER_W)
        lines.append(f"  {{ t = {t:.9g}, W = [{w}] }},")
    path = folder / f"changes_{n}.toml"
    path.write_text(f'name = "changes_{n}"\n[sim]\nduration = {duration}\n[command]\n'
                    f"segments = [[0.5, {duration}, 20.0]]\n[plant]\nchanges = [\n"
                    + "\n".join(lines) + "\n]\n", encoding="utf-8")
    return path


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--counts", default="2000,50000")
    ap.add_argument("--duration", type=float, default=5.0)
    args = ap.parse_args()
    counts = [int(c) for c in args.counts.split(",")]
    print(f"{'changes':>8}{'file MB':>9}{'load s':>9}{'setup s':>9}{'run s':>8}"
          f"{'clmpc run s':>13}  applied")
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        for n in counts:
            path = schedule_file(folder, n, args.duration)
            t0 = time.perf_counter()
            params = presets.load(str(path))
            t1 = time.perf_counter()
            Simulation(params)
            t2 = time.perf_counter()
            result = run(params)
            t3 = time.perf_counter()
            applied = sum(e.kind == "plant_change" for e in result.trace.events)
            m = folder / "m.json"
            t4 = time.perf_counter()
            subprocess.run([sys.executable, "-m", "clmpc_app", "run", str(path), "--quiet",
                            "--metrics", str(m)], check=True)
            t5 = time.perf_counter()
            assert json.loads(m.read_text())["steps"] == len(result.trace)
            print(f"{n:>8}{path.stat().st_size / 1e6:>9.2f}{t1 - t0:>9.3f}{t2 - t1:>9.3f}"
                  f"{t3 - t2:>8.3f}{t5 - t4:>13.3f}  {applied}")


if __name__ == "__main__":
    main()
