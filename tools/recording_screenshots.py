"""Screenshots of a clmpc recording in rerun's web viewer, one per tab of the default
blueprint, for docs/recordings.md.

Records the paper run (or takes ``--rrd FILE``), opens it with ``rerun --web-viewer`` bound
to 127.0.0.1 in a headless Chromium (software WebGL) at 1600 × 1000, waits until the
viewer has loaded the whole file (the picture stops changing), then clicks through the tabs.

Usage::

    python tools/recording_screenshots.py [--rrd FILE] [--out docs] [--timeout 600]
"""

from __future__ import annotations

import argparse
import hashlib
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from clmpc_app.outputs.recording.layout import TABS
from clmpc_app.outputs.recording.viewer import free_port, viewer_url, wait_listening

ROOT = Path(__file__).resolve().parents[1]
Y_TABS = 428
VIEWPORT = {"width": 1600, "height": 1000}
#: Chromium with software WebGL (SwiftShader): no GPU needed.
ARGS = ["--no-sandbox", "--use-gl=angle", "--use-angle=swiftshader",
        "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist",
        "--disable-background-networking", "--no-first-run", "--disable-sync"]
#: Where the tabs' titles are at 1600 × 1000 (the tab bar below the top row).
TAB_TITLES = ((54, Y_TABS), (138, Y_TABS), (248, Y_TABS), (365, Y_TABS))
FILES = ("recording-tracking.png", "recording-learning.png", "recording-mpc.png",
         "recording-parameters.png")


def _record(folder: Path) -> Path:
    rrd = folder / "paper.rrd"
    subprocess.run([sys.executable, "-m", "clmpc_app", "run", "paper", "--record", str(rrd),
                    "--quiet"], check=True)
    return rrd


def _digest(page: object) -> str:
    return hashlib.sha1(page.screenshot(timeout=120_000)).hexdigest()  # type: ignore[attr-defined]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rrd", type=Path)
    ap.add_argument("--out", type=Path, default=ROOT / "docs")
    ap.add_argument("--timeout", type=float, default=600.0)
    args = ap.parse_args()
    from playwright.sync_api import sync_playwright

    with tempfile.TemporaryDirectory() as tmp:
        rrd = args.rrd or _record(Path(tmp))
        web, grpc = free_port(), free_port()
        proc = subprocess.Popen(
            ["rerun", "--web-viewer", "--bind", "127.0.0.1", "--web-viewer-port", str(web),
             "--port", str(grpc), "--renderer", "webgl", str(rrd)],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            wait_listening(web, 30.0)
            with sync_playwright() as pw:
                browser = pw.chromium.launch(executable_path="/usr/bin/chromium", args=ARGS)
                page = browser.new_page(viewport=VIEWPORT)
                page.goto(viewer_url(web, grpc))
                deadline = time.monotonic() + args.timeout
                last, same = "", 0
                while same < 2 and time.monotonic() < deadline:   # loaded: 3 equal pictures
                    time.sleep(10)
                    now = _digest(page)
                    same = same + 1 if now == last else 0
                    last = now
                print(f"loaded: {same >= 2}", flush=True)
                for i, name in enumerate(FILES):
                    page.mouse.click(*TAB_TITLES[i])
                    time.sleep(8)
                    page.screenshot(path=str(args.out / name), timeout=120_000)
                    print(f"{TABS[i]}: {args.out / name}", flush=True)
                browser.close()
        finally:
            proc.terminate()
            proc.wait(timeout=10)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
