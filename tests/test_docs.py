"""The README's set-up commands are the ones CI runs, and its preset table is complete."""

import re
from pathlib import Path

from clmpc_app import presets

ROOT = Path(__file__).resolve().parent.parent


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


def test_readme_describes_every_builtin_preset():
    text = (ROOT / "README.md").read_text()
    for name in presets.builtin_names():
        assert f"| `{name}` |" in text
