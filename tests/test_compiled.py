"""The optional mypyc-compiled core (CLMPC_COMPILE=mypyc) behaves exactly like the sources.

One build of this checkout, then the core's own tests and every preset run against it in a
fresh interpreter whose ``clmpc_app`` is the compiled one.
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from clmpc_app.config import presets
from clmpc_app.core.closed_loop import run

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tools"))
import compiled_core  # noqa: E402

pytestmark = pytest.mark.slow

#: The core's tests, run unchanged against the compiled build, except those marked
#: ``patches_core`` (methods of compiled classes cannot be replaced).
CORE_TESTS = ["core/test_plant.py", "core/test_history_stack.py", "core/test_estimator.py",
              "core/test_adaptive_law.py", "core/test_supervisor.py", "core/test_closed_loop.py",
              "core/test_paper_reference.py", "runner/test_runner.py",
              "outputs/test_recording.py"]

PROBE = """
import hashlib, json, sys
import numpy as np
import clmpc_app.core.closed_loop as simulation
from clmpc_app.config import presets
from clmpc_app.core.closed_loop import run
out = {"module": simulation.__file__, "runs": {}}
for name in presets.builtin_names():
    cols = run(presets.load(name)).columns
    out["runs"][name] = {k: hashlib.sha256(np.ascontiguousarray(cols[k]).tobytes()).hexdigest()
                         for k in cols if k != "qp_us"}
json.dump(out, sys.stdout)
"""


@pytest.fixture(scope="module")
def compiled_site(tmp_path_factory: pytest.TempPathFactory) -> Path:
    why = compiled_core.unavailable()
    if why is not None:
        pytest.skip(f"compiled core not buildable here: {why}")
    return compiled_core.build(tmp_path_factory.mktemp("compiled"))


def compiled_env(site: Path) -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(site), "PYTHONDONTWRITEBYTECODE": "1"}


def test_compiled_build_gives_the_same_records_as_the_sources(compiled_site: Path,
                                                               tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True,
                          env=compiled_env(compiled_site), cwd=tmp_path, timeout=600)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["module"].endswith(".so"), "the probe must have run the compiled core"
    assert sorted(out["runs"]) == sorted(presets.builtin_names())
    for name, compiled in out["runs"].items():   # bit for bit: sha256 of each column's bytes
        cols = run(presets.load(name)).columns
        sources = {k: hashlib.sha256(np.ascontiguousarray(cols[k]).tobytes()).hexdigest()
                   for k in cols if k != "qp_us"}
        differ = sorted(k for k in sources if compiled.get(k) != sources[k])
        assert not differ and compiled.keys() == sources.keys(), f"{name}: {differ}"


def test_core_tests_pass_against_the_compiled_build(compiled_site: Path,
                                                    tmp_path: Path) -> None:
    # Run from outside the checkout so that the sources cannot shadow the compiled modules.
    tests = [str(ROOT / "tests" / t) for t in CORE_TESTS]
    probe = ("import clmpc_app.core.closed_loop as s, sys; "
             "sys.exit(0 if s.__file__.endswith('.so') else 1)")
    env = compiled_env(compiled_site)
    assert subprocess.run([sys.executable, "-c", probe], env=env, cwd=tmp_path).returncode == 0
    proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                           "--rootdir", str(tmp_path), "-c", os.devnull,
                           "-m", "not patches_core", *tests],
                          capture_output=True, text=True, env=env, cwd=tmp_path, timeout=900)
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-2000:]
    assert " passed" in proc.stdout and " failed" not in proc.stdout
