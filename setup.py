"""Optional compiled core; the project itself is described in pyproject.toml.

``pip install .`` installs pure Python. ``CLMPC_COMPILE=mypyc pip install .`` compiles the
per-sample modules (the same sources) to C extensions with mypyc; it needs a C compiler and
makes the paper run about 1.3× faster (README, "Benchmarks"). Any other value of
CLMPC_COMPILE is an error, so a typo cannot silently give the pure build.
"""

import os
import shutil
from pathlib import Path

from setuptools import setup

#: The core modules that run every sample. mpc.py is numpy and OSQP calls, which mypyc would not
#: speed up; the rest of the package (CLI, dashboard, recorder) is not on the hot path.
COMPILED = [
    "clmpc_app/core/plant.py",
    "clmpc_app/core/command.py",
    "clmpc_app/core/reference_model.py",
    "clmpc_app/core/supervisor.py",
    "clmpc_app/core/history_stack.py",
    "clmpc_app/core/estimator.py",
    "clmpc_app/core/adaptive_law.py",
    "clmpc_app/core/controller.py",
    "clmpc_app/core/records.py",
    "clmpc_app/core/closed_loop.py",
]

mode = os.environ.get("CLMPC_COMPILE", "").strip().lower()
if mode not in ("", "mypyc"):
    raise SystemExit(f"CLMPC_COMPILE={mode!r}: allowed are 'mypyc' or unset (pure Python)")
# setuptools reuses build/lib between builds: a pure build after a compiled one would ship the
# stale extensions (which import before the .py files). Start every build from empty.
for stale in Path(__file__).resolve().parent.glob("build/lib*"):
    shutil.rmtree(stale, ignore_errors=True)

ext_modules = []
if mode == "mypyc" and not os.environ.get("CLMPC_NO_COMPILE"):
    from mypyc.build import mypycify

    ext_modules = mypycify(COMPILED, opt_level="3")

setup(ext_modules=ext_modules)
