"""Build parameters in Python, run them, and compare with the paper preset.

Usage::

    python examples/custom_preset.py [OUT_DIR]

The custom run is the paper's scenario with a looser switch test (ε_tol = 0.1 rad/s² instead of
0.03: the switch comes earlier, with the weights further from W*) and a heavier MPC penalty on
input changes (r_Δu = 0.05 instead of 0.01). The script prints both runs side by side and saves
the custom parameters as a preset file in OUT_DIR (default: a new temporary folder), which
``clmpc run OUT_DIR/custom.toml`` replays.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from clmpc_app import Params, run
from clmpc_app.analysis import metrics
from clmpc_app.config import presets

#: The overrides, as dotted keys of docs/parameters.md.
OVERRIDES = {
    "name": "custom",
    "description": "The paper run with a looser switch test and a smoother MPC.",
    "switch.eps_tol": 0.1,
    "mpc.r_du": 0.05,
}

ROWS = (
    ("t_full_rank", "full rank at [s]"),
    ("switch_times", "switches to MPC at [s]"),
    ("w_err_at_switch", "|W - W*| at the switch"),
    ("w_err_final", "|W - W*| at the end"),
    ("rms_cmd_post", "RMS(phi - r) after the switch [deg]"),
    ("max_abs_p", "max |p| [deg/s]"),
)


def show(value: object) -> str:
    if isinstance(value, float):
        return f"{value:.3f}"
    if isinstance(value, list):
        return "[" + ", ".join(f"{v:.2f}" for v in value) + "]"
    return str(value)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out_dir", nargs="?", type=Path, help="output folder (default: a temp dir)")
    args = ap.parse_args()
    out = args.out_dir or Path(tempfile.mkdtemp(prefix="clmpc-custom-"))
    out.mkdir(parents=True, exist_ok=True)

    paper = presets.load("paper")
    custom = Params({**paper.as_dict(), **OVERRIDES})   # validated like a preset file
    print("custom overrides:", ", ".join(f"{k} = {v}" for k, v in custom.changed().items()
                                         if k not in ("name", "description")))

    m_paper = metrics.compute(run(paper))
    m_custom = metrics.compute(run(custom))
    print(f"{'':38} {'paper':>14} {'custom':>14}")
    for key, label in ROWS:
        print(f"{label:38} {show(m_paper[key]):>14} {show(m_custom[key]):>14}")

    path = out / "custom.toml"
    path.write_text(presets.to_toml(custom, only_changed=True))
    assert presets.load(str(path)) == custom, "the saved preset reproduces the parameters"
    print(f"wrote {path} (replay: clmpc run {path})")


if __name__ == "__main__":
    main()
