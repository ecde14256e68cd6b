"""The documentation stands alone and matches the code.

- The README's set-up commands are the ones CI runs, and its preset table is complete.
- Every link and repository path in README.md and docs/*.md stays inside the repository and
  names something that exists; no tracked file points outside the repository.
- docs/parameters.md is exactly what tools/gen_docs.py generates from the parameter spec.
- docs/ names every export column, metrics key, recorded entity, CLI flag and core module the
  code has, and the example preset of docs/contracts.md loads.
"""

from __future__ import annotations

import importlib.util
import re
import subprocess
from pathlib import Path
from types import ModuleType

import pytest

from clmpc_app.analysis import metrics
from clmpc_app.cli import command as cli
from clmpc_app.config import presets
from clmpc_app.core import closed_loop
from clmpc_app.core.params import SPECS
from clmpc_app.core.records import COLUMNS
from clmpc_app.outputs.recording import layout

ROOT = Path(__file__).resolve().parent.parent
DOCS = sorted((ROOT / "docs").glob("*.md"))
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]

#: Top-level entries of the repository a path in the docs may start with.
REPO_DIRS = ("clmpc_app", "tests", "bench", "tools", "presets", "static", "docs", "examples",
             ".ci")
PATH_RE = re.compile(r"(?<![\w./~$-])((?:\.\./|\./)*(?:" + "|".join(re.escape(d) for d in REPO_DIRS)
                     + r")/[\w./*-]*)")
LINK_RE = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
CODE_SPAN_RE = re.compile(r"`([^`\n]+)`")
MODULE_FILE_RE = re.compile(r"^[a-z_][a-z0-9_]*\.py$")


def readme_commands() -> list[str]:
    text = (ROOT / "README.md").read_text()
    section = text.split("## Set-up: two commands", 1)[1].split("\n## ", 1)[0]
    return re.findall(r"```bash\n(.+?)\n```", section)


def test_readme_has_the_two_setup_commands():
    install_and_serve, tests = readme_commands()
    assert "clmpc serve" in install_and_serve and "pip install" in install_and_serve
    assert "pytest" in tests


def test_ci_runs_exactly_the_readme_test_command():
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    assert readme_commands()[1] in ci


def test_ci_runs_ruff_after_the_install():
    """CI lints the whole tree, with the ruff the ``[test]`` extra installs."""
    ci = [line.strip() for line in (ROOT / ".ci" / "run").read_text().splitlines()]
    install = next(i for i, line in enumerate(ci) if line == readme_commands()[1])
    assert "python -m ruff check ." in ci[install + 1:]


def test_readme_describes_every_builtin_preset():
    """Every built-in preset has a row in the README's table (lessons, ``lesson_*``, are
    guided tours rather than scenarios and are documented with the lessons)."""
    text = (ROOT / "README.md").read_text()
    names = [n for n in presets.builtin_names() if not n.startswith("lesson_")]
    assert "paper" in names
    assert [n for n in names if f"| `{n}` |" not in text] == []


def test_readme_points_at_the_architecture_page():
    text = (ROOT / "README.md").read_text()
    section = text.split("\n## Architecture", 1)[1].split("\n## ", 1)[0]
    assert "(docs/architecture.md)" in section


# ---------------------------------------------------------------------- links and paths
def slug(heading: str) -> str:
    """GitHub's anchor for a markdown heading."""
    text = re.sub(r"[`*_]", "", heading.strip().lower())
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def anchors(page: Path) -> set[str]:
    return anchors_of(page.read_text(encoding="utf-8"))


def anchors_of(text: str) -> set[str]:
    text = strip_code_blocks(text)
    return {slug(m.group(1)) for m in re.finditer(r"^#{1,6}\s+(.+?)\s*$", text, re.M)}


def strip_code_blocks(text: str) -> str:
    return re.sub(r"^```.*?^```", "", text, flags=re.S | re.M)


def link_problems(page: Path, text: str | None = None) -> list[str]:
    """Every markdown link of ``page`` (or of ``text``, as if it were ``page``) that leaves
    the repository or points at nothing."""
    problems = []
    text = strip_code_blocks(page.read_text(encoding="utf-8") if text is None else text)
    for target in LINK_RE.findall(text):
        where = f"{page.relative_to(ROOT)}: link ({target})"
        if re.match(r"^[a-z][a-z0-9+.-]*:", target, re.I) or target.startswith("//"):
            problems.append(f"{where} leaves the repository")
            continue
        file_part, _, anchor = target.partition("#")
        dest = (page.parent / file_part).resolve() if file_part else page
        if not file_part:  # an anchor on the page itself
            if anchor not in anchors_of(text):
                problems.append(f"{where}: no heading #{anchor} on this page")
            continue
        if not dest.is_relative_to(ROOT):
            problems.append(f"{where} points outside the repository")
        elif not dest.exists():
            problems.append(f"{where} names a file that does not exist")
        elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
            problems.append(f"{where}: no heading #{anchor} in {dest.relative_to(ROOT)}")
    return problems


def path_problems(page: Path, text: str | None = None) -> list[str]:
    """Every repository path written in ``page`` (prose, code spans, code blocks) that
    points outside the repository or at nothing; bare module names must exist too."""
    problems = []
    text = page.read_text(encoding="utf-8") if text is None else text
    for raw in PATH_RE.findall(text):
        path = raw.rstrip(".,;:")
        if re.search(r"(?<![a-z])[A-Z]{3,}(?![a-z])", path):  # a placeholder: lesson_NAME.toml
            continue
        base = page.parent if path.startswith(("../", "./")) else ROOT
        dest = (base / path).resolve()
        if "*" in path:  # a pattern such as presets/lesson_*.toml must match something
            if not any(base.glob(path)):
                problems.append(f"{page.relative_to(ROOT)}: {path} matches no file")
        elif not dest.is_relative_to(ROOT):
            problems.append(f"{page.relative_to(ROOT)}: {path} points outside the repository")
        elif not dest.exists():
            problems.append(f"{page.relative_to(ROOT)}: {path} does not exist")
    names = {Path(p).name for p in tracked_files()}
    for span in CODE_SPAN_RE.findall(text):
        if MODULE_FILE_RE.match(span) and span not in names:
            problems.append(f"{page.relative_to(ROOT)}: `{span}` names no file of the repo")
    return problems


def tracked_files() -> list[str]:
    try:
        out = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True,
                             check=True).stdout
        files = [f for f in out.splitlines() if (ROOT / f).is_file()]
    except (OSError, subprocess.CalledProcessError):  # not a git checkout: walk the tree
        skip = {".git", "build", "dist", "__pycache__", ".pytest_cache", ".ruff_cache",
                ".hypothesis", ".venv"}
        files = [str(p.relative_to(ROOT)) for p in ROOT.rglob("*")
                 if p.is_file() and not skip & set(p.relative_to(ROOT).parts)]
    # the docs written in this checkout count even before they are committed
    return sorted(set(files) | {str(p.relative_to(ROOT)) for p in PAGES})


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_links_stay_in_the_repository_and_exist(page):
    assert link_problems(page) == []


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_repository_paths_exist(page):
    assert path_problems(page) == []


def test_the_link_checks_catch_bad_links():
    """The checks themselves: an external link, a missing file, a missing anchor, a path
    outside the repository and a stale module name are all reported; good ones are not."""
    page = ROOT / "docs" / "probe.md"  # never written: the text is checked as if it were
    text = ("# Probe\n\n[web](https://example.org) [gone](missing.md) "
            "[anchor](contracts.md#no-such-heading) [ok](contracts.md#presets) "
            "[up](../../elsewhere/x.md) [self](#probe) [code](../clmpc_app/core/plant.py)\n\n"
            "See `clmpc_app/simulation.py`, `learning_gone.py`, `plant.py`, presets/*.toml, "
            "presets/nothing_*.toml, presets/lesson_NAME.toml and tools/gen_docs.py.\n")
    links = link_problems(page, text)
    paths = path_problems(page, text)
    assert len(links) == 4, links
    assert any("leaves the repository" in p for p in links)
    assert any("does not exist" in p for p in links)
    assert any("no heading #no-such-heading" in p for p in links)
    assert any("outside the repository" in p for p in links)
    assert len(paths) == 3, paths
    assert any("presets/nothing_*.toml matches no file" in p for p in paths)
    assert any("clmpc_app/simulation.py does not exist" in p for p in paths)
    assert any("`learning_gone.py`" in p for p in paths)


def test_no_tracked_file_points_outside_the_repository():
    banned = [b".." + b"/shared", b"DESIGN" + b".md"]
    offenders = []
    for name in tracked_files():
        data = (ROOT / name).read_bytes()
        offenders += [f"{name}: {b.decode()}" for b in banned if b in data]
    assert offenders == []


# ---------------------------------------------------------------------- generated parameters
def gen_docs() -> ModuleType:
    spec = importlib.util.spec_from_file_location("gen_docs", ROOT / "tools" / "gen_docs.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_parameters_doc_is_the_generated_text():
    committed = (ROOT / "docs" / "parameters.md").read_text(encoding="utf-8")
    assert committed == gen_docs().render(), (
        "docs/parameters.md is out of date: run python tools/gen_docs.py")


def test_parameters_doc_lists_every_key_with_its_default_and_retunes():
    text = (ROOT / "docs" / "parameters.md").read_text(encoding="utf-8")
    rows = {line.split(" | ")[0].strip("| `"): line for line in text.splitlines()
            if line.startswith("| `")}
    assert [s.key for s in SPECS if s.key not in rows] == []
    for spec in SPECS:
        line = rows[spec.key]
        assert gen_docs().toml_value(spec.default).replace("|", "\\|") in line
        if spec.live:
            assert "live → " + ", ".join(spec.retunes) in line
        else:
            assert "on Reset" in line


# ---------------------------------------------------------------------- contracts in docs/
def contracts_section(heading: str) -> str:
    """The text of the section ``## heading`` of docs/contracts.md."""
    text = (ROOT / "docs" / "contracts.md").read_text(encoding="utf-8")
    return text.split(f"\n## {heading}\n", 1)[1].split("\n## ", 1)[0]


def feature_pages() -> str:
    """The docs pages a feature adds for its own contracts (every page but the four core
    ones): a contract documented there counts as documented."""
    core = {"architecture.md", "contracts.md", "paper-reading.md", "parameters.md"}
    return "\n".join(p.read_text(encoding="utf-8") for p in DOCS if p.name not in core)


def backticked(text: str) -> set[str]:
    """The backticked names in ``text``; "`W0` … `W5`" names W0, W1, ..., W5."""
    names = set(re.findall(r"`([^`]+)`", text))
    for m in re.finditer(r"`([A-Za-z_]+)0` … `\1(\d)`", text):
        names |= {f"{m.group(1)}{i}" for i in range(int(m.group(2)) + 1)}
    return names


def table_names(text: str, column: int = 0) -> set[str]:
    """The backticked names in one cell of every table row of ``text``."""
    names: set[str] = set()
    for row in text.splitlines():
        cells = row.split(" | ")
        if row.startswith("| `") and len(cells) > column:
            names |= backticked(cells[column])
    return names


def test_docs_name_every_export_column():
    names = table_names(contracts_section("Export columns"))
    assert [c for c in COLUMNS if c not in names] == []


def test_docs_name_every_metrics_key():
    params = presets.load("paper").replace({"sim.duration": 1.0})
    keys = metrics.compute(closed_loop.run(params))
    text = contracts_section("Metrics JSON") + feature_pages()
    assert [k for k in keys if f"`{k}`" not in text] == []


def test_docs_name_every_recorded_entity_and_series():
    text = contracts_section("Recordings")
    missing = [s.path for s in layout.SERIES if s.path not in table_names(text)]
    series = table_names(text, column=1)
    missing += [f"{s.path}: {n}" for s in layout.SERIES for n in s.names if n not in series]
    missing += [p for p in (layout.EVENTS, layout.PLAN, layout.PLAN_GUIDES, layout.PARAMS_DOC,
                            layout.TIMELINE_STEP, layout.TIMELINE_TIME)
                if f"`{p}`" not in text]
    assert missing == []


def test_docs_name_every_command_and_flag():
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if a.choices and isinstance(a.choices, dict))
    text = contracts_section("Command line") + feature_pages()
    prose = strip_code_blocks(text)
    missing = []
    for name, subparser in sub.choices.items():
        if f"`clmpc {name}" not in prose:
            missing.append(f"clmpc {name}: not described")
        for action in subparser._actions:
            missing += [f"clmpc {name} {o}" for o in action.option_strings
                        if o.startswith("--") and o != "--help"
                        and not re.search(re.escape(o) + r"\b", text)]
    assert missing == []


def test_architecture_names_every_core_module():
    text = (ROOT / "docs" / "architecture.md").read_text(encoding="utf-8")
    modules = [p.name for p in (ROOT / "clmpc_app" / "core").glob("*.py")
               if p.name != "__init__.py"]
    assert [m for m in modules if f"`{m}`" not in text] == []


def test_architecture_names_every_application_module():
    """A newcomer finds every module of the application in the architecture page (the
    sweep package's own modules are described in the package)."""
    text = (ROOT / "docs" / "architecture.md").read_text(encoding="utf-8")
    app = ROOT / "clmpc_app"
    modules = [p for p in (*app.glob("*.py"), *app.glob("*/*.py"),
                           *app.glob("outputs/recording/*.py"))
               if p.name != "__init__.py" and p.parent.name not in ("core", "sweep")]
    missing = [str(p.relative_to(app)) for p in modules
               if not re.search(r"(?<![\w/])" + re.escape(p.name), text)]
    missing += [d.name for d in app.iterdir()
                if (d / "__init__.py").is_file() and d.name != "core"
                and f"`{d.name}/`" not in text]
    assert missing == []


def test_contracts_example_preset_loads():
    text = (ROOT / "docs" / "contracts.md").read_text(encoding="utf-8")
    section = text.split("\n## Presets", 1)[1].split("\n## ", 1)[0]
    (example,) = re.findall(r"```toml\n(.+?)```", section, re.S)
    params = presets.from_toml(example, "docs/contracts.md")
    assert params["switch.eps_tol"] == 0.02
    assert params["plant.changes"][0][0] == 60.0
    assert params["command.segments"] == ((5.0, 10.0, 30.0), (15.0, 20.0, -30.0))
