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
            "or m.startswith(('clmpc_app.dashboard', 'clmpc_app.outputs.recording', "
            "'clmpc_app.runner'))]; "
            "print(bad); sys.exit(1 if bad else 0)")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          cwd=ROOT, timeout=60)
    assert proc.returncode == 0, proc.stdout + proc.stderr


# ------------------------------------------------------------------ the application's layers
#: The layers of docs/architecture.md, top to bottom (pyproject's import-linter contract says
#: the same; test_the_layer_contract_names_these_layers keeps the two in step).
LAYERS = ("cli", "dashboard", "tune", "sweep", "runner", "outputs", "analysis", "config",
          "support", "core")
#: Libraries slow to import or needed by one command only: a function may import a module of
#: ours that loads one of them, so that the other commands start without it.
HEAVY = ("viser", "rerun", "matplotlib", "distributed", "optuna")


@pytest.fixture(scope="module")
def graph():
    grimp = pytest.importorskip("grimp")
    return grimp.build_graph("clmpc_app", include_external_packages=True)


def test_the_layer_contract_holds():
    """import-linter's contracts (pyproject.toml): every package imports only from the layers
    below it, function-level imports included; only the dashboard imports viser."""
    from importlinter.cli import lint_imports

    assert lint_imports(config_filename=str(ROOT / "pyproject.toml"), no_cache=True) == 0


def test_the_layer_contract_names_these_layers():
    import tomllib

    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]
    layers = next(c for c in config["contracts"] if c["type"] == "layers")["layers"]
    assert tuple(layers) == tuple(f"clmpc_app.{name}" for name in LAYERS)
    packages = {p.name for p in (ROOT / "clmpc_app").iterdir() if (p / "__init__.py").exists()}
    assert packages == set(LAYERS), "every package is in exactly one layer"
    modules = {p.stem for p in (ROOT / "clmpc_app").glob("*.py")}
    assert modules == {"__init__", "__main__"}, "no module outside the layers"


def test_no_import_cycles(graph):
    """No two modules of ours import each other, directly or round a loop (function-level
    imports count: hiding an import in a function does not break a cycle)."""
    ours = sorted(m for m in graph.modules if m.startswith("clmpc_app."))
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    cycles = []

    def visit(v: str) -> None:       # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in graph.find_modules_directly_imported_by(v):
            if not w.startswith("clmpc_app."):
                continue
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                cycles.append(sorted(component))

    for m in ours:
        if m not in index:
            visit(m)
    assert not cycles, cycles


def _app_modules() -> list[Path]:
    return sorted((ROOT / "clmpc_app").rglob("*.py"))


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _absolute(path: Path, node: ast.ImportFrom) -> str:
    if not node.level:
        return node.module or ""
    package = _module_name(path).split(".")
    if path.name != "__init__.py":
        package = package[:-1]
    package = package[:len(package) - (node.level - 1)]
    return ".".join(package + ([node.module] if node.module else []))


@pytest.mark.parametrize("path", _app_modules(), ids=lambda p: str(p.relative_to(ROOT)))
def test_no_private_name_crosses_a_module(path):
    """``from .x import _name`` and ``x._name`` on a module of ours are refused: a name with
    a leading underscore belongs to its module."""
    tree = ast.parse(path.read_text())
    modules = set()               # local names bound to a module of ours
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            target = _absolute(path, node)
            if not target.startswith("clmpc_app"):
                continue
            for alias in node.names:
                assert not (alias.name.startswith("_") and not alias.name.startswith("__")), \
                    f"line {node.lineno}: imports {target}.{alias.name}"
                if (ROOT / Path(*f"{target}.{alias.name}".split("."))).with_suffix(".py") \
                        .exists():
                    modules.add(alias.asname or alias.name)
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) \
                and node.value.id in modules:
            assert not (node.attr.startswith("_") and not node.attr.startswith("__")), \
                f"line {node.lineno}: uses {node.value.id}.{node.attr}"


def test_function_level_imports_only_defer_heavy_libraries(graph):
    """An import of ours inside a function is there only to keep a heavy library (viser,
    rerun, matplotlib, Dask, Optuna) out of the commands that do not need it, never to dodge a
    cycle."""
    bad = []
    for path in _app_modules():
        for fn in ast.walk(ast.parse(path.read_text())):
            if not isinstance(fn, ast.FunctionDef | ast.AsyncFunctionDef):
                continue
            for node in ast.walk(fn):
                if not isinstance(node, ast.ImportFrom):
                    continue
                target = _absolute(path, node)
                if not target.startswith("clmpc_app"):
                    continue
                # importing a module runs its packages' __init__ first
                loaded = [".".join(target.split(".")[:i])
                          for i in range(2, target.count(".") + 2)]
                if not any(graph.chain_exists(importer=m, imported=lib, as_packages=True)
                           for m in loaded for lib in HEAVY):
                    bad.append(f"{path.relative_to(ROOT)}:{node.lineno} imports {target}")
    assert not bad, bad
