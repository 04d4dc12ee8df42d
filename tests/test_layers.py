"""The house's shape holds: layers import one way, no import cycles, no private names across modules.

Read from the source with ``ast`` (nothing is imported): every ``import`` of a project module
(``hmbench``, ``hmbench_estimators``, ``hmbench_datasets``) at module level or in a
function, except those under ``if TYPE_CHECKING:`` and the lazy ones in a package's
``__getattr__`` (``hmbench.predict``/``run``, the moved modules' old names).
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
#: Import name -> source folder (pyproject.toml's package-dir).
PACKAGES = {"hmbench": ROOT / "hmbench", "hmbench_estimators": ROOT / "estimators",
            "hmbench_datasets": ROOT / "datasets"}
#: The core's layers, lowest first: a module may import only its own layer or a lower one.
LAYERS = ("contract", "results", "engine", "front")


def layer(module: str) -> str | None:
    """The core layer of a ``hmbench`` module (None outside the core)."""
    parts = module.split(".")
    if parts[0] != "hmbench":
        return None
    if len(parts) > 1 and parts[1] in ("cli", "api"):
        return "front"
    if len(parts) > 1 and parts[1] in ("engine", "results"):
        return parts[1]
    return "contract"


def module_files() -> dict[str, Path]:
    """Every project module by its import name."""
    found: dict[str, Path] = {}
    for package, folder in PACKAGES.items():
        for path in sorted(folder.rglob("*.py")):
            relative = path.relative_to(folder).with_suffix("")
            parts = [p for p in relative.parts if p != "__init__"]
            found[".".join([package, *parts])] = path
    return found


@dataclass(frozen=True)
class Import:
    source: str
    target: str
    line: int
    #: Names taken from the target (``from target import a, b``), or attributes read from it.
    names: tuple[str, ...] = ()


def _type_checking_lines(tree: ast.Module) -> set[int]:
    lines: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            for child in node.body:
                lines.update(range(child.lineno, (child.end_lineno or child.lineno) + 1))
    return lines


def _getattr_lines(tree: ast.Module, is_package: bool) -> set[int]:
    if not is_package:
        return set()
    return {line for node in tree.body if isinstance(node, ast.FunctionDef) and node.name == "__getattr__"
            for line in range(node.lineno, (node.end_lineno or node.lineno) + 1)}


def imports(modules: dict[str, Path]) -> list[Import]:
    """Every project-internal import, resolved to the module it reaches."""
    found: list[Import] = []
    for name, path in modules.items():
        tree = ast.parse(path.read_text(encoding="utf-8"))
        skip = _type_checking_lines(tree) | _getattr_lines(tree, path.name == "__init__.py")
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        aliases: dict[str, str] = {}  # local name -> module, for attribute reads
        for node in ast.walk(tree):
            if getattr(node, "lineno", None) in skip:
                continue
            if isinstance(node, ast.Import):
                for alias in node.names:
                    if alias.name in modules:
                        found.append(Import(name, alias.name, node.lineno))
                        aliases[alias.asname or alias.name] = alias.name
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    base = ".".join(package.split(".")[: len(package.split(".")) - node.level + 1] + ([base] if base else []))
                if base not in modules:
                    continue
                for alias in node.names:
                    sub = f"{base}.{alias.name}"
                    if sub in modules:  # ``from hmbench import runner``: the submodule itself
                        found.append(Import(name, sub, node.lineno))
                        aliases[alias.asname or alias.name] = sub
                    else:
                        found.append(Import(name, base, node.lineno, (alias.name,)))
        for node in ast.walk(tree):
            if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in aliases:
                target = aliases[node.value.id]
                if target != name:
                    found.append(Import(name, target, node.lineno, (node.attr,)))
    return found


MODULES = module_files()
IMPORTS = imports(MODULES)


def test_the_import_reader_sees_the_project():
    # A reader that found nothing would pass every test below.
    assert len(MODULES) > 100 and "hmbench.engine.runner" in MODULES
    edges = {(i.source, i.target) for i in IMPORTS}
    assert ("hmbench.engine.runner", "hmbench.engine.fitting") in edges
    assert ("hmbench.cli.benchmark", "hmbench.cli.options") in edges


def test_layers_import_downwards_only():
    wrong = []
    for imp in IMPORTS:
        src, dst = layer(imp.source), layer(imp.target)
        if src is not None and dst is not None and LAYERS.index(dst) > LAYERS.index(src):
            wrong.append(f"{MODULES[imp.source].relative_to(ROOT)}:{imp.line} ({src}) imports {imp.target} ({dst})")
    assert not wrong, "imports go cli → engine → results → contract:\n" + "\n".join(sorted(set(wrong)))


def test_plugins_import_only_the_contract_and_results():
    # Built-in plugins use what a third-party plugin may use; the engine and CLI are not theirs.
    allowed = {"contract", "results"}
    wrong = sorted({f"{MODULES[i.source].relative_to(ROOT)}:{i.line} imports {i.target}" for i in IMPORTS
                    if layer(i.source) is None and layer(i.target) not in (None, *allowed)
                    and not _plugin_command_module(i.source)})
    assert not wrong, "\n".join(wrong)


def _plugin_command_module(module: str) -> bool:
    """Modules that implement a plugin's CLI commands may use the engine, as the CLI does."""
    return module.endswith(".cli")


def test_no_import_cycles():
    graph: dict[str, set[str]] = {}
    for imp in IMPORTS:
        if imp.source != imp.target:
            graph.setdefault(imp.source, set()).add(imp.target)
    cycles = _cycles(graph)
    assert not cycles, "import cycles:\n" + "\n".join(" <-> ".join(c) for c in cycles)


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for nxt in sorted(graph.get(node, ())):
            if nxt not in index:
                visit(nxt)
                low[node] = min(low[node], low[nxt])
            elif nxt in on_stack:
                low[node] = min(low[node], index[nxt])
        if low[node] == index[node]:
            component = []
            while True:
                top = stack.pop()
                on_stack.discard(top)
                component.append(top)
                if top == node:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return found


def test_no_module_imports_another_modules_private_names():
    wrong = sorted({f"{MODULES[i.source].relative_to(ROOT)}:{i.line} uses {i.target}.{n}" for i in IMPORTS
                    for n in i.names if n.startswith("_") and not n.startswith("__") and i.source != i.target})
    assert not wrong, "make a shared name public where it is shared:\n" + "\n".join(wrong)


@pytest.mark.parametrize("module", sorted(MODULES))
def test_no_module_over_500_lines(module):
    lines = len(MODULES[module].read_text(encoding="utf-8").splitlines())
    assert lines <= 500, f"{MODULES[module].relative_to(ROOT)} has {lines} lines: split it by job"


def test_the_core_top_level_stays_small():
    flat = sorted(p.name for p in (ROOT / "hmbench").glob("*.py"))
    assert len(flat) <= 20, f"{len(flat)} modules directly in hmbench/: {', '.join(flat)}"


def test_old_import_paths_still_work_for_plugins():
    # Plugins written before the core's layers became folders keep importing what they used.
    import importlib
    import warnings

    import hmbench
    import hmbench.results
    from hmbench import cache, files

    assert hmbench.results.atomic_write_json is files.atomic_write_json
    assert hmbench.results.load.__module__ == "hmbench.results.store"
    assert cache.write_dir_atomically is files.write_dir_atomically
    for old, new in sorted(hmbench.MOVED.items()):
        with warnings.catch_warnings():  # the first import of an old name warns (the next test checks it)
            warnings.simplefilter("ignore", DeprecationWarning)
            module = importlib.import_module(old)
        assert module is importlib.import_module(new), old
        assert getattr(hmbench, old.split(".")[1]) is module
    from hmbench.leaderboard import markdown_report
    from hmbench.runner import Reporter, RunPlan  # the names plugins and tests used most

    assert RunPlan.__module__ == "hmbench.engine.plan" and Reporter.__module__ == "hmbench.reporter"
    assert callable(markdown_report)


def test_an_old_import_path_warns_where_it_is_imported(tmp_path):
    import subprocess
    import sys

    code = "import warnings\nwarnings.simplefilter('error')\nimport hmbench.leaderboard\n"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode != 0 and "hmbench.leaderboard moved to hmbench.results.leaderboard" in done.stderr
