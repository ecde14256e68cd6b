"""A non-editable install ships the presets and static assets inside the package."""

import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tools"))
import compiled_core  # noqa: E402


@pytest.mark.slow
def test_wheel_contains_presets_static_and_every_subpackage(tmp_path):
    # Built from a copy: pip builds in the project folder, which a compiled build
    # (tests/test_compiled.py, maybe on another xdist worker) must not share.
    src = compiled_core.copy_sources(tmp_path / "src")
    proc = subprocess.run([sys.executable, "-m", "pip", "wheel", str(src), "--no-deps",
                           "--no-build-isolation", "-q", "-w", str(tmp_path)],
                          capture_output=True, text=True, timeout=300, cwd=src)
    assert proc.returncode == 0, proc.stderr
    wheel = next(tmp_path.glob("clmpc-*.whl"))
    names = set(zipfile.ZipFile(wheel).namelist())
    for preset in (ROOT / "presets").glob("*.toml"):
        assert f"clmpc_app/builtin_presets/{preset.name}" in names
    assert "clmpc_app/static/fighter.obj" in names
    assert "clmpc_app/static/pendulum.obj" in names      # the custom_plant example's mesh
    for pkg in (ROOT / "clmpc_app").rglob("__init__.py"):
        rel = pkg.relative_to(ROOT).as_posix()
        assert rel in names, rel
    assert "clmpc_app/config/presets.py" in names and "clmpc_app/cli/command.py" in names
