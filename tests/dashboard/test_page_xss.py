"""Text from files never runs script in the dashboard (clmpc_app/dashboard/safe_text.py).

A lesson file (opened as ``clmpc serve FILE`` does, and as a user preset chosen in the Preset
dropdown) and a sweep folder (``results.parquet`` values, the manifest's swept names; the
sweep's own name is validated as a plain name when it is read) carry a list of
payloads: script tags, ``<iframe srcdoc>``, ``<object data>``, ``onerror`` / ``onload``
attributes, ``javascript:`` and ``data:`` links and images. In a real headless Chromium on
the real dashboard: no payload runs (each would set ``window.__pwned``), the page reports no
CSP violation (so none even tried: the policy of :mod:`clmpc_app.dashboard.headers` is a
second wall, not the one these tests lean on), no element with an ``on…`` attribute, no
frame or plugin element and no ``javascript:``/``data:`` link appears, and each payload's
literal text is visible on the page.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from helpers import chromium, dashboard_on, require_chromium, wait_for

from clmpc_app.config import lessons
from clmpc_app.dashboard.safe_text import markdown, plain, safe_url
from clmpc_app.dashboard.sweep_browser import attach

VIEWPORT = {"width": 1366, "height": 900}
#: Each sets window.__pwned (or the parent's) if it ever runs.
PAYLOADS = (
    "<script>window.__pwned = 'script'</script>",
    "<iframe srcdoc=\"<script>parent.__pwned = 'srcdoc'</script>\"></iframe>",
    "<object data=\"data:text/html,<script>parent.__pwned = 'object'</script>\"></object>",
    "<img src=x onerror=\"window.__pwned = 'img'\">",
    "<svg onload=\"window.__pwned = 'svg'\"></svg>",
    "[click me](javascript:window.__pwned='link')",
    "[click me](JavaScript\\:window.__pwned='escaped')",
    "![pic](x\" onerror=\"window.__pwned='imgattr')",
    "![pic](data:image/svg+xml,<svg onload=alert(1)>)",
    "<a href=\"javascript:window.__pwned='a'\">a link</a>",
)

#: What the page must not contain anywhere after rendering the payloads.
SCAN = """() => {
    const bad = [];
    for (const el of document.body.querySelectorAll('*')) {
        for (const attr of el.attributes) {
            if (/^on/i.test(attr.name)) bad.push(el.tagName + ' ' + attr.name);
            if (/^(href|src|data|srcdoc)$/i.test(attr.name) &&
                /^\\s*(javascript|data:text)/i.test(attr.value)) {
                bad.push(el.tagName + ' ' + attr.name);
            }
        }
        if (/^(IFRAME|OBJECT|EMBED|SCRIPT|FRAME)$/.test(el.tagName)) bad.push(el.tagName);
    }
    return bad;
}"""


def lesson_toml(name: str) -> str:
    """A lesson file whose title, summary and step text carry the payloads."""
    step = "\n\n".join((f"{PAYLOADS[4]} first line", *PAYLOADS,
                         "`code < with & entities > and <b>tags</b>`"))
    return "\n".join((
        f'name = "{name}"',
        f"description = {json.dumps(PAYLOADS[0])}",
        'controller = "clmpc"',
        "[sim]",
        "duration = 10.0",
        "[command]",
        "segments = [[1.0, 5.0, 20.0]]",
        "[lesson]",
        f"title = {json.dumps('Title ' + PAYLOADS[0] + ' ' + PAYLOADS[3])}",
        f"summary = {json.dumps('Summary ' + PAYLOADS[1] + ' ' + PAYLOADS[5])}",
        "[[lesson.steps]]",
        f"text = '''\n{step}\n'''",
        'until = "t >= 1"',
    )) + "\n"


def open_page(browser: Any, url: str, problems: list[str]) -> Any:
    page = browser.new_context(viewport=VIEWPORT).new_page()
    page.on("console", lambda m: problems.append(m.text)
            if "Content Security Policy" in m.text else None)
    page.on("pageerror", lambda e: problems.append(str(e)))
    page.on("dialog", lambda d: (problems.append(f"dialog {d.message}"), d.dismiss()))
    page.goto(url)
    page.get_by_text(re.compile(r"^t = \d+\.\d{2} s")).first.wait_for(timeout=30_000)
    return page


def body_text(page: Any) -> str:
    return " ".join(page.evaluate("() => document.body.innerText").split())


def assert_inert(page: Any, problems: list[str], literal: list[str]) -> None:
    """No payload ran, nothing dangerous is in the page, and each literal text reads."""
    for text in literal:
        flat = " ".join(text.split())
        assert wait_for(lambda flat=flat: flat in body_text(page), 15.0), \
            f"not visible as text: {flat!r}"
    page.wait_for_timeout(500)  # give an onerror / onload / srcdoc the time to fire
    assert page.evaluate("() => window.__pwned") is None
    assert page.evaluate(SCAN) == []
    assert problems == []


@pytest.mark.browser
@pytest.mark.slow
def test_a_lesson_file_shows_its_payloads_as_text(tmp_path: Path) -> None:
    require_chromium()
    path = tmp_path / "evil_lesson.toml"
    path.write_text(lesson_toml("evil_lesson"))
    lesson = lessons.load(str(path))
    assert lesson is not None
    problems: list[str] = []
    with dashboard_on("paper", playing=False) as (_runner, dash), chromium() as browser:
        dash.lesson.open(lesson)   # what clmpc serve evil_lesson.toml does
        page = open_page(browser, dash.url, problems)
        assert_inert(page, problems, [
            "Title " + PAYLOADS[0] + " " + PAYLOADS[3],          # the title, plain text
            "Summary " + PAYLOADS[1] + " " + PAYLOADS[5],        # the summary
            *PAYLOADS[:6], PAYLOADS[7], PAYLOADS[9],             # the step's paragraphs
            "![pic](data:image/svg+xml,<svg onload=alert(1)>)",
            "[click me](JavaScript\\:window.__pwned='escaped')".replace("\\:", ":"),
            "code < with & entities > and <b>tags</b>",          # a code span reads as written
            PAYLOADS[4] + " first line",                         # the step note in Events
        ])


@pytest.mark.browser
@pytest.mark.slow
def test_a_user_preset_lesson_chosen_in_the_dropdown_shows_its_payloads_as_text(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    require_chromium()
    monkeypatch.setenv("CLMPC_PRESET_DIR", str(tmp_path))
    (tmp_path / "evil_user.toml").write_text(lesson_toml("evil_user"))
    problems: list[str] = []
    with dashboard_on("paper", playing=False) as (_runner, dash), chromium() as browser:
        page = open_page(browser, dash.url, problems)
        assert "evil_user" in dash.panel.presets.preset.options
        assert dash.panel.presets.load_preset("evil_user")   # the Preset dropdown's callback
        assert wait_for(lambda: dash.lesson.view.lesson is not None, 10.0)
        assert_inert(page, problems, [PAYLOADS[1], PAYLOADS[2], PAYLOADS[3], PAYLOADS[6]
                                      .replace("\\:", ":")])


SWEEP = """\
name = "evil"
base = "paper"
seed = 1
[set]
"sim.duration" = 6.0
[grid]
"switch.eps_tol" = [0.03, 0.4]
"description" = ["a", "b"]
"""


@pytest.fixture(scope="module")
def sweep_folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A finished two-run sweep whose results and manifest are then edited by hand."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    root = tmp_path_factory.mktemp("evil_sweep")
    (root / "evil.toml").write_text(SWEEP)
    proc = subprocess.run([sys.executable, "-m", "clmpc_app", "sweep", str(root / "evil.toml"),
                           "--out", str(root / "out"), "--workers", "1", "--quiet"],
                          capture_output=True, text=True, timeout=300,
                          env={**os.environ, "PYTHONPATH": os.getcwd()})
    assert proc.returncode == 0, proc.stderr
    out = root / "out"
    table = pq.read_table(out / "results.parquet")
    texts = [PAYLOADS[3], PAYLOADS[1]] * (table.num_rows // 2)  # a swept text key's cells
    table = table.set_column(table.column_names.index("description"), "description",
                             pa.array(texts))
    pq.write_table(table, out / "results.parquet")
    return out


@pytest.mark.browser
@pytest.mark.slow
def test_the_sweep_table_shows_file_values_and_keys_as_text(sweep_folder: Path) -> None:
    require_chromium()
    problems: list[str] = []
    with dashboard_on("paper", playing=False) as (_runner, dash), chromium() as browser:
        attach(dash, sweep_folder)
        page = open_page(browser, dash.url, problems)
        assert_inert(page, problems, [PAYLOADS[1], PAYLOADS[3]])


def test_swept_names_that_are_no_parameter_keys_never_reach_the_page(sweep_folder: Path,
                                                                      tmp_path: Path) -> None:
    """A manifest whose swept names were edited into payloads is refused by the sweep
    reader with one line naming the file (the table's keys are parameter keys, and
    :func:`plain` escapes them all the same)."""
    import shutil

    from clmpc_app.dashboard.sweep_browser import SweepCatalog
    from clmpc_app.sweep.spec import SweepError

    out = tmp_path / "out"
    shutil.copytree(sweep_folder, out)
    manifest = json.loads((out / "manifest.json").read_text())
    manifest["swept"] = [*manifest["swept"], PAYLOADS[4], "a|b"]
    (out / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(SweepError, match=r"manifest\.json: damaged manifest: 'swept'"):
        SweepCatalog(out)
    assert plain("a|b <i>") == "a\\|b \\<i\\>"


# ------------------------------------------------------------------ the sanitiser alone
@pytest.mark.parametrize("url, safe", [
    ("http://x.example/a", True), ("https://x.example", True), ("page.html#top", True),
    ("/abs/path", True), ("javascript:alert(1)", False), ("JavaScript:x", False),
    ("java\\script:x", False), (" data:text/html,x", False), ("vbscript:x", False),
    ("java\tscript:x", False), ("&#106;avascript:x", False), ("mailto:a@b", False),
])
def test_only_http_and_relative_urls_are_safe(url: str, safe: bool) -> None:
    assert safe_url(url) is safe


def test_markdown_keeps_markdown_but_no_html() -> None:
    assert markdown("**bold** & <i>x</i>") == "**bold** &amp; &lt;i&gt;x&lt;/i&gt;"
    assert markdown("[ok](https://x.example)") == "[ok](https://x.example)"
    assert markdown("[bad](javascript:x)") == "[bad\\]\\(javascript:x)"
    assert markdown("[r]: javascript:x") == "\\[r\\]: javascript:x"
    assert markdown("`a<b`") == "<code>a\\<b</code>"
    assert plain("a|b *c* <d>") == "a\\|b \\*c\\* \\<d\\>"


def test_no_image_path_from_a_file_reaches_viser_s_disk_reader(tmp_path: Path) -> None:
    """viser reads a markdown image path that is not http(s)/data: from the server's disk
    and embeds the file in the page; after the sanitiser viser finds no such image."""
    from viser._gui_handles import _parse_markdown

    secret = tmp_path / "secret.png"
    import imageio.v3 as iio
    import numpy as np

    iio.imwrite(secret, np.zeros((2, 2, 3), dtype=np.uint8))
    text = f"see ![x]({secret}) and ![y](../{secret.name}) and ![z](\n{secret})"
    with pytest.warns(UserWarning):
        assert "data:image/png;base64" in _parse_markdown(text, None)   # the hole itself
    safe = markdown(text)
    assert _parse_markdown(safe, None) == safe
    assert str(secret) in safe
