"""Run a preset headless, write its metrics and samples, and print the main figures.

Usage::

    python examples/headless_run.py [OUT_DIR] [--preset paper] [--duration S]

OUT_DIR (default: a new temporary folder) receives ``metrics.json`` (docs/contracts.md,
"Metrics JSON") and ``samples.npz`` (one row per sample, "Export columns"). The same as
``clmpc run PRESET --metrics OUT_DIR/metrics.json --export OUT_DIR/samples.npz``, through the
Python API.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

from clmpc_app import run
from clmpc_app.analysis import metrics
from clmpc_app.config import presets
from clmpc_app.outputs import export


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out_dir", nargs="?", type=Path, help="output folder (default: a temp dir)")
    ap.add_argument("--preset", default="paper", help="preset name or .toml path (paper)")
    ap.add_argument("--duration", type=float, help="simulated time, s (the preset's)")
    args = ap.parse_args()
    out = args.out_dir or Path(tempfile.mkdtemp(prefix="clmpc-headless-"))
    out.mkdir(parents=True, exist_ok=True)

    params = presets.load(args.preset)
    if args.duration is not None:
        params = params.replace({"sim.duration": args.duration})
    result = run(params)
    m = metrics.compute(result)

    (out / "metrics.json").write_text(json.dumps(m, indent=2) + "\n")
    export.write_columns(out / "samples.npz", result.columns, complete=not result.diverged)

    cols = result.columns
    print(f"preset {m['preset']} ({m['controller']}): {m['steps']} samples, "
          f"{m['duration_s']:.2f} s simulated in {m['wall_s']:.3f} s")
    print(f"full rank at: {m['t_full_rank']} s")
    print(f"switches to MPC at: {m['switch_times']}")
    print(f"switches back at: {m['switch_back_times']}")
    print(f"|W - W*| at the end: {m['w_err_final']:.3f}")
    print(f"max |p|: {m['max_abs_p']:.1f} deg/s (bound {params['limits.p_max']:g})")
    print(f"RMS(phi - r): {m['rms_cmd']:.2f} deg")
    print(f"final W: {[round(float(cols[f'W{i}'][-1]), 4) for i in range(6)]}")
    print(f"wrote {out / 'metrics.json'} and {out / 'samples.npz'}")


if __name__ == "__main__":
    main()
