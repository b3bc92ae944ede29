"""The import graph keeps its layers (ast over the sources; nothing is imported).

- no import circle anywhere in the project: a module's imports at module level AND inside
  functions (a lazy import hides a circle from Python, not from this test), ``from pkg import
  x`` counting as an import of ``pkg`` and of ``pkg.x``;
- ``dmbn_jax/io/`` (file and console utilities) and ``dmbn_jax/model/`` (the pure model) import
  nothing else of the project; ``dmbn_jax/data/`` (the dataset format) only ``dmbn_jax.io``;
- ``dmbn_jax/training/`` and ``dmbn_jax/model/`` never import the simulator (``envs``), the
  entry points (``experiments``, ``benchmarks``), the analysis, figures or mirror study
  (``dmbn_jax.analysis``, ``dmbn_jax.figures``, ``dmbn_jax.mirror``), nor matplotlib or
  mujoco;
- the simulator (``envs``) is imported only by the mirror study (``dmbn_jax/mirror/``), the
  entry points (``experiments/``, ``benchmarks/``) and itself;
- the library (``dmbn_jax/``) never imports the entry points and defines no command-line flags
  or matplotlib backend (absl flags and ``matplotlib.use`` belong to ``experiments/``);
- a project import inside a function says why on its line or the line above (``# lazy: ...``).

There is no allow-list: a new exception needs a change here with its reason written down.
"""

from __future__ import annotations

import ast
import pathlib

import pytest

REPO = pathlib.Path(__file__).resolve().parents[1]
PROJECT = ("dmbn_jax", "envs", "experiments", "benchmarks")
ENTRY_POINTS = ("experiments", "benchmarks")


def _module_name(path: pathlib.Path, root: pathlib.Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _sources(*roots: str) -> list[pathlib.Path]:
    return sorted(p for root in roots for p in (REPO / root).rglob("*.py"))


def _imports(path: pathlib.Path, root: pathlib.Path = REPO) -> list[tuple[int, str, bool]]:
    """(line, imported module, inside a function) of every import of ``path``, relative ones
    resolved; ``importlib.import_module('<literal>')`` counts as an import too."""
    tree = ast.parse(path.read_text(), filename=str(path))
    package = _module_name(path, root)
    if path.name != "__init__.py":
        package = package.rpartition(".")[0]
    found: list[tuple[int, str, bool]] = []

    def visit(node: ast.AST, in_function: bool) -> None:
        if isinstance(node, ast.Import):
            found.extend((node.lineno, a.name, in_function) for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            found.append((node.lineno, module, in_function))
            # `from pkg import submodule` imports pkg.submodule as well.
            found.extend((node.lineno, f"{module}.{a.name}", in_function) for a in node.names)
        elif (
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Attribute)
            and node.func.attr == "import_module"
            and node.args
            and isinstance(node.args[0], ast.Constant)
            and isinstance(node.args[0].value, str)
        ):
            found.append((node.lineno, node.args[0].value, in_function))
        inner = in_function or isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef)
        for child in ast.iter_child_nodes(node):
            visit(child, inner)

    visit(tree, False)
    return found


def _within(module: str, prefix: str) -> bool:
    return module == prefix or module.startswith(prefix + ".")


def _violations(roots: tuple[str, ...], forbidden) -> list[str]:
    out = []
    for path in _sources(*roots):
        for line, module, _ in _imports(path):
            reason = forbidden(module)
            if reason:
                out.append(f"{path.relative_to(REPO)}:{line} imports {module} ({reason})")
    return out


def import_graph(root: pathlib.Path = REPO) -> dict[str, set[str]]:
    """Module -> the project modules it imports (at module level or in a function)."""
    paths = {
        _module_name(p, root): p
        for top in PROJECT
        for p in sorted((root / top).rglob("*.py"))
        if (root / top).is_dir()
    }
    return {
        name: {m for _, m, _ in _imports(path, root) if m in paths and m != name}
        for name, path in paths.items()
    }


def import_circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    circles = []
    for start in sorted(graph):
        if start in index:
            continue
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = len(index)
        stack.append(start)
        on_stack.add(start)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = len(index)
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph[child]))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    top = stack.pop()
                    on_stack.discard(top)
                    component.append(top)
                    if top == node:
                        break
                if len(component) > 1:
                    circles.append(sorted(component))
    return circles


def test_no_import_circle_anywhere():
    assert import_circles(import_graph()) == []


def test_the_circle_finder_finds_circles(tmp_path):
    """A lazy import closing a circle counts; a chain without one does not."""
    pkg = tmp_path / "dmbn_jax" / "analysis"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from dmbn_jax.analysis import b\n")
    (pkg / "b.py").write_text("def f():\n    from dmbn_jax.analysis.a import g  # lazy: test\n")
    (pkg / "c.py").write_text("from dmbn_jax.analysis import a\n")
    assert import_circles(import_graph(tmp_path)) == [
        ["dmbn_jax.analysis.a", "dmbn_jax.analysis.b"]
    ]
    (pkg / "b.py").write_text("import numpy\n")
    assert import_circles(import_graph(tmp_path)) == []


def _envs_forbidden(path: pathlib.Path, module: str) -> str | None:
    name = _module_name(path, REPO)
    allowed = ("envs", "dmbn_jax.mirror", *ENTRY_POINTS)
    if _within(module, "envs") and not any(_within(name, p) for p in allowed):
        return "only the mirror study and the entry points import the simulator"
    return None


def test_the_simulator_is_imported_only_by_the_mirror_study_and_entry_points():
    found = [
        f"{p.relative_to(REPO)}:{line} imports {m}"
        for p in _sources(*PROJECT)
        for line, m, _ in _imports(p)
        if _envs_forbidden(p, m)
    ]
    assert found == []


def test_the_simulator_rule_fails_on_a_library_module():
    assert _envs_forbidden(REPO / "dmbn_jax" / "analysis" / "horizon.py", "envs.scene")
    assert _envs_forbidden(REPO / "dmbn_jax" / "training" / "loop.py", "envs")
    assert not _envs_forbidden(REPO / "dmbn_jax" / "mirror" / "study.py", "envs.scene")
    assert not _envs_forbidden(REPO / "benchmarks" / "collect_speed.py", "envs.render")
    assert not _envs_forbidden(REPO / "experiments" / "exp_mirror.py", "envs.collect")


@pytest.mark.parametrize(
    "package, may_import",
    [("dmbn_jax.model", ()), ("dmbn_jax.io", ()), ("dmbn_jax.data", ("dmbn_jax.io",))],
)
def test_bottom_layers_import_nothing_else_of_the_project(package, may_import):
    def forbidden(module):
        inside = any(_within(module, p) for p in (package, *may_import))
        if any(_within(module, p) for p in PROJECT) and not inside:
            return f"{package} is a bottom layer: of the project only {may_import or 'itself'}"
        return None

    assert _violations((package.replace(".", "/"),), forbidden) == []


@pytest.mark.parametrize("layer", ["dmbn_jax/training", "dmbn_jax/model"])
def test_training_and_model_stay_below_simulator_entry_points_and_figures(layer):
    below = {
        "envs": "the simulator",
        "experiments": "the entry points",
        "benchmarks": "the entry points",
        "dmbn_jax.analysis": "analysis",
        "dmbn_jax.figures": "figures",
        "dmbn_jax.mirror": "the mirror study",
        "matplotlib": "figures",
        "mujoco": "the simulator",
    }

    def forbidden(module):
        return next((why for p, why in below.items() if _within(module, p)), None)

    assert _violations((layer,), forbidden) == []


def test_the_library_never_imports_entry_points_or_defines_flags():
    def forbidden(module):
        if any(_within(module, p) for p in ENTRY_POINTS):
            return "the library never imports the entry points"
        if _within(module, "absl.flags") or _within(module, "absl.app"):
            return "command-line flags and mains live in the entry points"
        if _within(module, "matplotlib.pyplot"):
            return "pyplot picks a backend; the library draws on matplotlib.figure.Figure"
        return None

    violations = _violations(("dmbn_jax",), forbidden)
    for path in _sources("dmbn_jax"):
        for node in ast.walk(ast.parse(path.read_text())):
            if (
                isinstance(node, ast.Call)
                and isinstance(node.func, ast.Attribute)
                and node.func.attr == "use"
                and isinstance(node.func.value, ast.Name)
                and node.func.value.id == "matplotlib"
            ):
                violations.append(
                    f"{path.relative_to(REPO)}:{node.lineno} sets a matplotlib backend"
                )
    assert violations == []


def test_project_imports_inside_functions_state_a_reason():
    missing = []
    for path in _sources("dmbn_jax", *ENTRY_POINTS):
        lines = path.read_text().splitlines()
        for line, module, in_function in _imports(path):
            if not in_function or not any(_within(module, p) for p in PROJECT):
                continue
            here, above = lines[line - 1], lines[line - 2] if line > 1 else ""
            if "# lazy:" not in here and "# lazy:" not in above:
                missing.append(f"{path.relative_to(REPO)}:{line} imports {module} in a function")
    assert sorted(set(missing)) == []


def test_the_checker_sees_every_kind_of_import(tmp_path):
    """The walker itself: absolute, relative, in-function and importlib imports are found."""
    pkg = tmp_path / "dmbn_jax" / "model"
    pkg.mkdir(parents=True)
    (pkg / "bad.py").write_text(
        "import importlib\n"
        "from ..training import loop\n"
        "def f():\n"
        "    import envs.collect\n"
        "    return importlib.import_module('experiments.train')\n"
    )
    found = {(m, f) for _, m, f in _imports(pkg / "bad.py", tmp_path)}
    assert ("dmbn_jax.training", False) in found
    assert ("dmbn_jax.training.loop", False) in found
    assert ("envs.collect", True) in found
    assert ("experiments.train", True) in found
