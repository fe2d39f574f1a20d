"""The package's layout keeps the rules ARCHITECTURE.md states: read from the source, not assumed.

- No import circle between modules, lazy (function-level) imports included, nor between folders.
- The folders import one way: model <- io, device <- pipeline <- cli (io and device never each other's
  way up: a reader launches no kernel, a kernel module reads no file).
- Every module that defines a Warp kernel launches it; no folder holds more than 10 modules.
- The library never names a command-line flag in a message (only ``warp_skin/cli`` does).
- No test module imports another test module.
- ``import warp_skin`` and ``warp-skin --help`` import no Warp.
"""

from __future__ import annotations

import ast
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "warp_skin"

# The folders, lowest first; a module may import its own folder's and lower folders' modules only.
LAYERS = {"": 0, "model": 1, "io": 2, "device": 2, "pipeline": 3, "export": 3, "decomposition": 3, "cli": 4}
# io and device sit side by side: neither imports the other.
APART = {("io", "device"), ("device", "io"), ("export", "pipeline"), ("pipeline", "export")}


def modules() -> dict[str, Path]:
    """Dotted module name -> its file, for every module of the package."""
    found = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = path.relative_to(ROOT).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        found[name] = path
    return found


def imports_of(name: str, path: Path, known: set[str]) -> set[str]:
    """The package modules ``name`` imports anywhere in its file (module level or inside functions)."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.level:
            base = package.split(".")
            base = base[: len(base) - (node.level - 1)]
            target = ".".join([*base, *(node.module.split(".") if node.module else [])])
            if node.module is None or target not in known:
                for alias in node.names:  # `from . import x`: x may be a module
                    candidate = f"{target}.{alias.name}"
                    if candidate in known:
                        found.add(candidate)
            if target in known and node.module is not None:
                found.add(target)
        elif isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("warp_skin"):
            found.add(node.module)
        elif isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names if alias.name.startswith("warp_skin"))
    return (found & known) - {name}


def import_graph() -> dict[str, set[str]]:
    known = set(modules())
    return {name: imports_of(name, path, known) for name, path in modules().items()}


# The built-in demo data is made from the model (a capture and a rig): it sits just above it.
MODULE_FOLDERS = {"warp_skin.demo": "model"}


def folder_of(module: str) -> str:
    if module in MODULE_FOLDERS:
        return MODULE_FOLDERS[module]
    parts = module.split(".")
    return parts[1] if len(parts) > 2 or (len(parts) == 2 and parts[1] in LAYERS) else ""


def test_no_import_circle_between_modules():
    graph = import_graph()
    # Tarjan's strongly connected components: any component of two or more modules is a circle.
    index, low, stack, on_stack, circles = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = set()
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.add(w)
                if w == v:
                    break
            if len(component) > 1:
                circles.append(sorted(component))

    for v in graph:
        if v not in index:
            visit(v)
    assert circles == []
    assert "warp_skin.io.mesh" in graph["warp_skin.cli.convert"]  # the scan sees lazy imports


def test_folders_import_one_way():
    wrong = []
    for module, imported in import_graph().items():
        here = folder_of(module)
        if module == "warp_skin":  # the front door names everything (lazily)
            continue
        for target in imported:
            there = folder_of(target)
            if there == here:
                continue
            if LAYERS[there] > LAYERS[here] or (here, there) in APART:
                wrong.append(f"{module} -> {target}")
    assert wrong == []


def _launches(node) -> bool:
    return any(isinstance(n, ast.Call) and "launch" in ast.unparse(n.func) for n in ast.walk(node))


def _launched_names(tree: ast.Module) -> set[str]:
    """The names a module hands to a launch: loaded in a function that launches, passed to a function (or
    method) of the module that launches, or in a module-level table such a name is bound to (strings, such as an
    ``__all__`` entry or a docstring, are no launch)."""
    functions = [fn for fn in ast.walk(tree) if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef))]
    launchers = {fn.name for fn in functions if _launches(fn)}
    found = set()
    for fn in functions:
        if fn.name in launchers:
            found |= {n.id for n in ast.walk(fn) if isinstance(n, ast.Name) and isinstance(n.ctx, ast.Load)}
    for call in ast.walk(tree):
        if not isinstance(call, ast.Call):
            continue
        callee = call.func.id if isinstance(call.func, ast.Name) else getattr(call.func, "attr", None)
        if callee in launchers:  # a function of the module, or a method of one of its classes, that launches
            found |= {n.id for arg in call.args for n in ast.walk(arg) if isinstance(n, ast.Name)}
    changed = True
    while changed:
        changed = False
        for node in tree.body:
            if isinstance(node, (ast.Assign, ast.AnnAssign)) and node.value is not None:
                targets = node.targets if isinstance(node, ast.Assign) else [node.target]
                if {t.id for t in targets if isinstance(t, ast.Name)} & found:
                    new = {n.id for n in ast.walk(node.value) if isinstance(n, ast.Name)} - found
                    found |= new
                    changed = changed or bool(new)
    return found


def kernels_not_launched(text: str) -> list[str]:
    """The kernels (and kernel factories: module functions named ``*_kernel`` that specialize one) a
    module's source defines and never launches."""
    tree = ast.parse(text)
    kernels = [
        node.name
        for node in ast.walk(tree)
        if isinstance(node, ast.FunctionDef)
        and any("kernel" in ast.unparse(d) and "func" not in ast.unparse(d) for d in node.decorator_list)
    ]
    factories = [
        node.name
        for node in tree.body
        if isinstance(node, ast.FunctionDef) and node.name.endswith("_kernel") and "_specialized(" in ast.unparse(node)
    ]
    launched = _launched_names(tree)
    return [kernel for kernel in kernels + factories if kernel not in launched]


def test_every_module_that_defines_kernels_launches_them():
    not_launched = [f"{name}.{k}" for name, path in modules().items() for k in kernels_not_launched(path.read_text())]
    assert not_launched == []
    assert not (PACKAGE / "kernels.py").exists() and not (PACKAGE / "device" / "kernels.py").exists()


def test_the_launch_check_fails_without_the_launch():
    # The check itself: a kernel named only in __all__ and a docstring is not launched; one handed to
    # wp.launch, to a launching helper or through a module-level table is.
    defined = 'import warp as wp\n__all__ = ["k"]\n\n@wp.kernel\ndef k(a: wp.array(dtype=float)):\n    pass\n'
    assert kernels_not_launched(defined + 'def run(a):\n    """Runs k."""\n    return a\n') == ["k"]
    assert kernels_not_launched(defined + "def run(a):\n    wp.launch(k, dim=1, inputs=[a])\n") == []
    helper = "def _go(kernel, a):\n    wp.launch(kernel, dim=1, inputs=[a])\ndef run(a):\n    _go(k, a)\n"
    assert kernels_not_launched(defined + helper) == []
    method = "class R:\n    def go(self, kernel, a):\n        wp.launch(kernel, dim=1, inputs=[a])\n"
    assert kernels_not_launched(defined + method + "def run(a):\n    R().go(k, a)\n") == []
    assert kernels_not_launched(defined + method + "def run(a):\n    R().stop(k, a)\n") == ["k"]
    table = "TABLE = {'x': k}\ndef run(a):\n    wp.launch(TABLE['x'], dim=1, inputs=[a])\n"
    assert kernels_not_launched(defined + table) == []
    # Every real kernel module fails the check once its launches are taken out.
    for path in (PACKAGE / "device" / "skinning.py", PACKAGE / "decomposition" / "bones.py"):
        stripped = re.sub(r"\w*launch\w*\(", "not_run(", path.read_text())
        assert kernels_not_launched(stripped), path


def test_no_folder_holds_more_than_ten_modules():
    for folder in [PACKAGE, *(p for p in PACKAGE.iterdir() if p.is_dir() and (p / "__init__.py").exists())]:
        count = len([p for p in folder.glob("*.py") if p.name not in ("__init__.py", "__main__.py")])
        assert count <= 10, f"{folder.relative_to(ROOT)}: {count} modules"
        assert ast.get_docstring(ast.parse((folder / "__init__.py").read_text())), f"{folder}: no docstring"


def test_the_library_names_parameters_never_flags():
    flag = re.compile(r"""["'][^"']*(?<![\w-])--[a-z][a-z-]+""")
    found = []
    for name, path in modules().items():
        if name.startswith("warp_skin.cli"):
            continue
        for number, line in enumerate(path.read_text().splitlines(), 1):
            if "raise" in line or "Error(" in line or 'f"' in line:
                if flag.search(line):
                    found.append(f"{path.relative_to(ROOT)}:{number}: {line.strip()}")
    assert found == []


def test_no_test_module_imports_another():
    names = {p.stem for p in (ROOT / "tests").glob("test_*.py")}
    found = []
    for path in (ROOT / "tests").glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module in names:
                found.append(f"{path.name} imports {node.module}")
            elif isinstance(node, ast.Import):
                found += [f"{path.name} imports {a.name}" for a in node.names if a.name in names]
    assert found == []


@pytest.mark.parametrize(
    "code",
    [
        "import warp_skin, sys; warp_skin.Capture; warp_skin.METHODS; print('warp' in sys.modules)",
        "import sys; sys.argv = ['warp-skin', '--help']\n"
        "from warp_skin.cli import main\n"
        "try:\n    main()\nexcept SystemExit:\n    pass\n"
        "print('warp' in sys.modules)",
    ],
    ids=["import warp_skin", "warp-skin --help"],
)
def test_light_imports_load_no_warp(code):
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip().splitlines()[-1] == "False"
