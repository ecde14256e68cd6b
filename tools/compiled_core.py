"""Build the mypyc-compiled core of this checkout into a directory, for tests and benchmarks.

``build(target)`` runs ``CLMPC_COMPILE=mypyc pip wheel`` on the repository (without build
isolation: setuptools, wheel and mypy come from the running environment, as the ``[test]``
extra installs them) and unpacks the wheel into ``target``, so that ``PYTHONPATH=target``
imports the compiled ``clmpc_app``. :func:`unavailable` says why that cannot work here.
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
    env = {**os.environ, "CLMPC_COMPILE": "mypyc"}
    proc = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", str(ROOT), "--no-deps", "--no-build-isolation",
         "-q", "-w", str(wheels)],
        capture_output=True, text=True, timeout=timeout, env=env, cwd=ROOT)
    found = list(wheels.glob("clmpc-*.whl"))
    if proc.returncode != 0 or not found:
        raise RuntimeError(f"compiled build failed:\n{proc.stdout}\n{proc.stderr}")
    with zipfile.ZipFile(found[0]) as whl:
        whl.extractall(target)
    shutil.rmtree(wheels)
    return target
