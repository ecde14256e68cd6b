"""Record a short run to a rerun file, read it back with numpy, and print what is in it.

Usage::

    python examples/recording_roundtrip.py [OUT_DIR] [--duration 30]

Writes OUT_DIR/run.rrd (default OUT_DIR: a new temporary folder; open the file with
``rerun OUT_DIR/run.rrd``), then reads it with :func:`clmpc_app.outputs.recording.load_recording`
and checks the recorded roll angle against the run's own columns. The layout of a recording
is in docs/contracts.md, "Recordings".
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

from clmpc_app import run
from clmpc_app.config import presets
from clmpc_app.outputs.recording import Recorder, load_recording


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out_dir", nargs="?", type=Path, help="output folder (default: a temp dir)")
    ap.add_argument("--duration", type=float, default=30.0,
                    help="simulated time, s (30: long enough for the switch to MPC)")
    args = ap.parse_args()
    out = args.out_dir or Path(tempfile.mkdtemp(prefix="clmpc-recording-"))
    out.mkdir(parents=True, exist_ok=True)
    path = out / "run.rrd"

    params = presets.load("paper").replace({"sim.duration": args.duration})
    with Recorder.to_file(path, params) as recorder:
        result = run(params, on_record=recorder.log)
    print(f"wrote {path}: {path.stat().st_size / 2**20:.2f} MiB, {len(result.trace)} samples")

    rec = load_recording(path)
    print(f"entities with per-sample data: {len(rec.entities)}")
    for entity in sorted(rec.scalar_entities):    # the others: text, points, 3D, states
        series = rec.scalars(entity)
        print(f"  {entity:24} {len(series.step):5} rows  series {', '.join(series.names)}")
    print(f"timelines: {sorted(set().union(*rec.timelines.values()))}")

    angle = rec.scalars("/roll/angle")
    phi_diff = float(np.max(np.abs(angle.column("phi") - result.columns["phi"])))
    print(f"/roll/angle phi vs the run's column: {len(angle.step)} rows, "
          f"max difference {phi_diff:.3g} deg")
    plans = rec.plans()
    if plans:
        first = plans[0]
        print(f"MPC plans: {len(plans)}, the first at t = {first.t:.2f} s over "
              f"{first.t_ahead[-1]:.2f} s ahead")
    else:
        print("MPC plans: 0")
    print("events:")
    for event in rec.events():
        print(f"  t = {event.t:6.2f} s  {event.level:5}  {event.text}")


if __name__ == "__main__":
    main()
