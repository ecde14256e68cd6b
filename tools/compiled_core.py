"""Build the mypyc-compiled core of this checkout into a directory, for tests and benchmarks.

``build(target)`` runs ``CLMPC_COMPILE=mypyc pip wheel`` on a copy of the repository's
sources (:func:`copy_sources`; without build isolation: setuptools, wheel and mypy come from
the running environment, as the ``[test]`` extra installs them) and unpacks the wheel into
``target``, so that ``PYTHONPATH=target`` imports the compiled ``clmpc_app``.
:func:`unavailable` says why that cannot work here.

pip builds a local project in its own folder (``build/``, ``clmpc.egg-info``) and
``setup.py`` empties ``build/lib*`` first, so two builds of one checkout at the same time
(the compiled core and the wheel test, run by two pytest-xdist workers) would delete or ship
each other's files: every build here works on its own copy.
"""

from __future__ import annotations

import importlib.util
import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def unavailable() -> str | None:
    """Why the compiled core cannot be built here, or None if it can."""
    if importlib.util.find_spec("mypyc") is None:
        return "mypy (mypyc) is not installed"
    if shutil.which(os.environ.get("CC", "cc")) is None:
        return "no C compiler"
    if not (Path(sysconfig.get_paths()["include"]) / "Python.h").exists():
        return "no Python headers"
    return None


#: Not copied by :func:`copy_sources`: version control, build outputs, caches, run outputs.
_NOT_SOURCES = (".git", "build", "dist", "*.egg-info", "__pycache__", "*.py[cod]",
                ".pytest_cache", ".ruff_cache", ".mypy_cache", ".hypothesis", ".venv",
                "recordings", "out", "*.rrd", "*.so")


def copy_sources(dest: Path) -> Path:
    """Copy the checkout's sources (no build outputs, caches or ``.git``) to ``dest``, a
    folder that must not exist yet; return ``dest``."""
    shutil.copytree(ROOT, dest, ignore=shutil.ignore_patterns(*_NOT_SOURCES), symlinks=True)
    return Path(dest)


def build(target: Path, timeout: float = 600.0) -> Path:
    """Compile the core into ``target`` (created); return ``target``.

    Raises
    ------
    RuntimeError
        If the build fails; the message holds pip's output.
    """
    target = Path(target)
    wheels = target / "_wheel"
    wheels.mkdir(parents=True, exist_ok=True)
    src = copy_sources(target / "_src")
    env = {**os.environ, "CLMPC_COMPILE": "mypyc"}
    proc = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", str(src), "--no-deps", "--no-build-isolation",
         "-q", "-w", str(wheels)],
        capture_output=True, text=True, timeout=timeout, env=env, cwd=src)
    found = list(wheels.glob("clmpc-*.whl"))
    if proc.returncode != 0 or not found:
        raise RuntimeError(f"compiled build failed:\n{proc.stdout}\n{proc.stderr}")
    with zipfile.ZipFile(found[0]) as whl:
        whl.extractall(target)
    shutil.rmtree(wheels)
    shutil.rmtree(src)
    return target
