"""The layout mirrors the paper's Fig. 1, and the dependency rule holds.

The numerical core (``clmpc_app.core``) has one module per block and imports nothing from the
application, viser or rerun: a change that makes the core reach into the dashboard or the
recorder fails here, not in a review.
"""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CORE = ROOT / "clmpc_app" / "core"

#: Block of Fig. 1 → its module in the core.
BLOCKS = {
    "wing-rock plant": "plant",
    "reference model": "reference_model",
    "adaptive law": "adaptive_law",
    "history stack": "history_stack",
    "derivative estimator": "estimator",
    "MPC": "mpc",
    "supervisor": "supervisor",
    "controller": "controller",
    "closed loop": "closed_loop",
}

FORBIDDEN = ("viser", "rerun", "clmpc_app")   # absolute imports; relative ones stay inside


def imports_of(path: Path) -> list[tuple[str, int]]:
    """(module, level) of every import statement in ``path``."""
    tree = ast.parse(path.read_text(), filename=str(path))
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(alias.name, 0) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            found.append((node.module or "", node.level))
    return found


@pytest.mark.parametrize("block", sorted(BLOCKS))
def test_every_block_has_its_module(block):
    module = CORE / f"{BLOCKS[block]}.py"
    assert module.exists(), f"{block}: {module} missing"
    doc = ast.get_docstring(ast.parse(module.read_text()))
    assert doc, f"{module.name} has no module docstring"


@pytest.mark.parametrize("path", sorted(CORE.glob("*.py")), ids=lambda p: p.name)
def test_the_core_imports_nothing_from_the_application(path):
    for module, level in imports_of(path):
        if level == 0:
            assert module.split(".")[0] not in FORBIDDEN, f"{path.name} imports {module}"
        else:
            assert level == 1, f"{path.name}: relative import leaves the core ({'.' * level}"\
                               f"{module})"


@pytest.mark.slow
def test_importing_the_core_loads_no_ui_or_recorder():
    code = ("import sys, clmpc_app.core, clmpc_app.core.closed_loop; "
            "bad = [m for m in sys.modules if m.split('.')[0] in ('viser', 'rerun') "
            "or m.startswith(('clmpc_app.dashboard', 'clmpc_app.recording', 'clmpc_app.runner'))]; "
            "print(bad); sys.exit(1 if bad else 0)")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          cwd=ROOT, timeout=60)
    assert proc.returncode == 0, proc.stdout + proc.stderr
