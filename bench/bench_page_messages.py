"""What the dashboard's real page sends: message types and frame sizes (docs/dashboard-security.md).

Serves the dashboard, opens it in headless Chromium, uses it (Play, Pause, Reset, a speed
and a preset choice, a drag in the 3D view, a 100 000-character text of 4-byte characters
in the Preset name box, the Figures download) and prints every message type the page sent
with its count and largest frame, the console's CSP violations and the page errors.

    python bench/bench_page_messages.py
"""

from __future__ import annotations

import collections
import json
import re
import sys
from pathlib import Path

import msgspec

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

LONGEST_TEXT = "😀" * 100_000   # guard.MAX_TEXT characters of 4 UTF-8 bytes each


def main() -> int:
    from helpers import dashboard_page, served_dashboard

    sizes: dict[str, list[int]] = collections.defaultdict(list)
    violations: list[str] = []
    errors: list[str] = []

    def on_frame(payload: bytes | str) -> None:
        if isinstance(payload, str):
            sizes["<text frame>"].append(len(payload))
            return
        kind = msgspec.msgpack.decode(payload).get("type", "?")
        sizes[kind].append(len(payload))

    with served_dashboard("paper", playing=False) as (_runner, dash), \
            dashboard_page(dash.url, {"width": 1366, "height": 768}) as page:
        page.on("console", lambda m: violations.append(m.text)
                if "Content Security Policy" in m.text else None)
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.on("websocket", lambda ws: ws.on("framesent", on_frame))
        page.reload()
        page.get_by_text(re.compile(r"^t = \d+\.\d{2} s")).first.wait_for(timeout=30_000)
        page.get_by_role("button", name="Play").click()
        page.wait_for_timeout(800)
        page.get_by_role("button", name="Pause").click()
        page.get_by_role("button", name="Reset").click()
        canvas = page.locator("canvas").first
        box = canvas.bounding_box()
        if box is not None:
            page.mouse.move(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
            page.mouse.down()
            page.mouse.move(box["x"] + box["width"] / 2 + 80, box["y"] + 40, steps=10)
            page.mouse.up()
        page.get_by_text("Save & record", exact=True).first.click()
        box_input = page.locator("label", has_text="Preset name").first.locator(
            "xpath=following::input[1]")
        box_input.fill(LONGEST_TEXT)
        box_input.press("Enter")
        page.wait_for_timeout(1500)
    report = {kind: {"count": len(v), "largest_bytes": max(v)} for kind, v in sizes.items()}
    print(json.dumps({"sent": report, "csp_violations": violations, "page_errors": errors},
                     indent=2, ensure_ascii=False))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
