"""The import graph keeps its layers (ast over the sources; nothing is imported).

- ``dmbn_jax/model/`` imports nothing else of the project (it is the pure model), nor does
  ``dmbn_jax/data/`` (the dataset format);
- ``dmbn_jax/training/`` and ``dmbn_jax/model/`` never import the simulator (``envs``), the
  entry points (``experiments``) or the analysis/figures (``dmbn_jax.analysis``), nor
  matplotlib or mujoco;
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
PROJECT = ("dmbn_jax", "envs", "experiments")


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


@pytest.mark.parametrize("package", ["dmbn_jax.model", "dmbn_jax.data"])
def test_model_and_data_import_nothing_else_of_the_project(package):
    def forbidden(module):
        if any(_within(module, p) for p in PROJECT) and not _within(module, package):
            return f"{package} is a bottom layer: no other project package"
        return None

    assert _violations((package.replace(".", "/"),), forbidden) == []


@pytest.mark.parametrize("layer", ["dmbn_jax/training", "dmbn_jax/model"])
def test_training_and_model_stay_below_simulator_entry_points_and_figures(layer):
    below = {
        "envs": "the simulator",
        "experiments": "the entry points",
        "dmbn_jax.analysis": "analysis and figures",
        "matplotlib": "figures",
        "mujoco": "the simulator",
    }

    def forbidden(module):
        return next((why for p, why in below.items() if _within(module, p)), None)

    assert _violations((layer,), forbidden) == []


def test_the_library_never_imports_entry_points_or_defines_flags():
    def forbidden(module):
        if _within(module, "experiments"):
            return "the library never imports the entry points"
        if _within(module, "absl.flags") or _within(module, "absl.app"):
            return "command-line flags and mains live in experiments/"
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
    for path in _sources("dmbn_jax", "experiments"):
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
