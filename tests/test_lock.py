"""The lock (requirements/ci.txt, docs/dependencies.md) matches pyproject.toml.

- Every dependency of the project and of its ``test`` extra is pinned in the lock, and the
  pinned version is one pyproject.toml allows (a lock that pyproject.toml has moved away from
  must be refreshed, not edited).
- Every pin carries hashes (``pip install --require-hashes`` refuses the file otherwise), and
  the project itself is not in the lock (it is installed with ``--no-deps``).
- The README's test command, which CI runs verbatim, installs through the lock.
"""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

from packaging.markers import default_environment
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

ROOT = Path(__file__).resolve().parent.parent
LOCK = ROOT / "requirements" / "ci.txt"


def lock_pins() -> dict[str, str]:
    pins = {}
    for line in LOCK.read_text().splitlines():
        m = re.match(r"^([A-Za-z0-9_.\-]+)==(\S+)", line)
        if m:
            pins[canonicalize_name(m.group(1))] = m.group(2).rstrip("\\").strip()
    return pins


def declared() -> list[Requirement]:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    env = {**default_environment(), "extra": "test"}
    names = project["dependencies"] + project["optional-dependencies"]["test"]
    reqs = [Requirement(r) for r in names]
    return [r for r in reqs if r.marker is None or r.marker.evaluate(env)]


def test_every_declared_dependency_is_pinned_within_its_range():
    pins = lock_pins()
    problems = []
    for req in declared():
        name = canonicalize_name(req.name)
        if name not in pins:
            problems.append(f"{req}: not in the lock")
        elif not req.specifier.contains(pins[name], prereleases=True):
            problems.append(f"{req}: the lock pins {pins[name]}")
    assert problems == [], "refresh the lock (docs/dependencies.md): " + "; ".join(problems)


def test_every_pin_has_hashes_and_the_project_is_not_locked():
    text = LOCK.read_text()
    blocks = re.split(r"\n(?=[A-Za-z0-9])", text.split("\n", 2)[-1])
    unhashed = [b.split()[0] for b in blocks if "==" in b and "--hash=sha256:" not in b]
    assert unhashed == []
    assert "clmpc" not in lock_pins()
    assert not re.search(r"^(-e|\.|file:)", text, re.M)


def readme_test_command() -> str:
    """The README's test command (the second command of its set-up section, as
    tests/test_docs.py reads it and .ci/run runs it)."""
    text = (ROOT / "README.md").read_text()
    section = text.split("## Set-up: two commands", 1)[1].split("\n## ", 1)[0]
    return re.findall(r"```bash\n(.+?)\n```", section)[1]


def test_the_readme_test_command_installs_through_the_lock():
    command = readme_test_command()
    assert "--require-hashes -r requirements/ci.txt" in command
    assert "--no-deps" in command  # the project itself: its dependencies come from the lock
    assert command.index("requirements/ci.txt") < command.index("pytest")
