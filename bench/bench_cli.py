"""Benchmark 4: whole-process time of ``clmpc run paper --quiet`` (imports included).

Usage: ``python bench/bench_cli.py [--repeats N]``

Also reports the import time of the package's CLI entry alone, and checks that a headless
run imports neither viser nor rerun.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time


def timed(cmd: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=5)
    n = ap.parse_args().repeats
    run = [sys.executable, "-m", "clmpc_app", "run", "paper", "--quiet"]
    imp = [sys.executable, "-c", "import clmpc_app.cli"]
    py = [sys.executable, "-c", "pass"]
    timed(run)
    rows = {"python -c pass": [timed(py) for _ in range(n)],
            "import clmpc_app.cli": [timed(imp) for _ in range(n)],
            "clmpc run paper --quiet": [timed(run) for _ in range(n)]}
    print(f"{'command':28}{'best s':>9}{'median s':>10}")
    for name, ts in rows.items():
        print(f"{name:28}{min(ts):9.3f}{statistics.median(ts):10.3f}")
    probe = ("import sys, clmpc_app.cli as c; c.main(['run', 'paper', '--quiet', '--duration', "
             "'1']); print(sorted(m for m in ('viser', 'rerun') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                         check=True).stdout.strip()
    print(f"UI modules imported by a headless run: {out}")
