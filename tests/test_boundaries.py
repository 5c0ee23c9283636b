"""The house rules that a reading of the source can check: each layer imports only the
layers below it, no package reaches into another package's private modules or names, and
the third-party packages the code imports are exactly the dependencies pyproject.toml
declares."""

from __future__ import annotations

import ast
import importlib.util
import os
import re
import sys
import tomllib
from importlib.metadata import packages_distributions

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PACKAGES = ("vlmfit", "optim", "render", "app", "experiments")
# what each package may import of the others: the core, then fitting and the renderer
# side by side on it, the application (the command line) on those, the experiments on top
MAY_IMPORT = {
    "vlmfit": set(),
    "optim": {"vlmfit"},
    "render": {"vlmfit"},
    "app": {"vlmfit", "optim", "render"},
    "experiments": {"vlmfit", "optim", "render", "app"},
}
# declared, needed at run time, never imported by name
RUNTIME_ONLY = {
    "jaxlib": "jax's compiled backend",
    "glcontext": "moderngl's headless (EGL) context backend",
}


def _sources(*folders):
    for folder in folders:
        for root, _, files in os.walk(os.path.join(ROOT, folder)):
            for name in sorted(files):
                if name.endswith(".py"):
                    path = os.path.join(root, name)
                    with open(path, encoding="utf-8") as f:
                        yield os.path.relpath(path, ROOT), ast.parse(f.read(), path)


def _private(parts) -> bool:
    return any(p.startswith("_") and not (p.startswith("__") and p.endswith("__"))
               for p in parts)


def reach_ins(package: str, tree) -> list[str]:
    """`from other._x import ...`, `from other import _x`, `import other._x` and
    `other._x` attribute uses in `tree`, a module of `package`, for `other` another of
    :data:`PACKAGES`."""
    others = set(PACKAGES) - {package}
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            parts = node.module.split(".")
            if parts[0] in others and (_private(parts[1:])
                                       or _private(a.name for a in node.names)):
                found.append((node.lineno, f"from {node.module} import "
                                           f"{', '.join(a.name for a in node.names)}"))
        elif isinstance(node, ast.Import):
            for a in node.names:
                parts = a.name.split(".")
                if parts[0] in others and _private(parts[1:]):
                    found.append((node.lineno, f"import {a.name}"))
        elif (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
              and node.value.id in others and _private([node.attr])):
            found.append((node.lineno, f"{node.value.id}.{node.attr}"))
    return [f"line {n}: {what}" for n, what in sorted(found)]


def imported_packages(tree) -> list[tuple[int, str]]:
    """`(line, package)` for every import in `tree` (at module level or inside a
    function) of one of :data:`PACKAGES`, by absolute name."""
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        else:
            continue
        found += [(node.lineno, n.split(".")[0]) for n in names
                  if n.split(".")[0] in PACKAGES]
    return found


def layer_breaks(package: str, tree) -> list[str]:
    """The imports in `tree`, a module of `package`, of a package it may not import."""
    return [f"line {n}: imports {p}" for n, p in sorted(imported_packages(tree))
            if p != package and p not in MAY_IMPORT[package]]


def test_the_layer_checker_finds_imports_up_a_layer():
    src = ("import optim\ndef f():\n    from render import Renderer\n"
           "    import app.cli\nfrom vlmfit import VLM\nfrom . import _x\n"
           "import experiments.report\n")
    assert layer_breaks("vlmfit", ast.parse(src)) == [
        "line 1: imports optim", "line 3: imports render", "line 4: imports app",
        "line 7: imports experiments"]
    assert layer_breaks("optim", ast.parse(src)) == [
        "line 3: imports render", "line 4: imports app", "line 7: imports experiments"]
    assert layer_breaks("app", ast.parse(src)) == ["line 7: imports experiments"]
    assert layer_breaks("experiments", ast.parse(src)) == []


def test_every_module_imports_only_the_layers_below():
    """Every module of every package, including imports inside functions: the core never
    imports optim, render, the application or the experiments; optim and render not
    each other; the application not the experiments."""
    bad = []
    for path, tree in _sources(*PACKAGES):
        package = path.split(os.sep)[0]
        bad += [f"{path} {hit}" for hit in layer_breaks(package, tree)]
    assert not bad, "imports up a layer:\n" + "\n".join(bad)


def _module_name(path: str) -> str:
    mod = path[:-3].replace(os.sep, ".")
    return mod[:-len(".__init__")] if mod.endswith(".__init__") else mod


def import_edges(modules: dict) -> dict:
    """`{module: {module it imports}}` among `modules` (`{name: (path, tree)}`), every
    import (module level or in a function), relative ones resolved; `from pkg import
    submodule` is an edge to the submodule, not to the package."""
    edges = {m: set() for m in modules}
    for m, (path, tree) in modules.items():
        base = m if path.endswith("__init__.py") else m.rpartition(".")[0]
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    parts = base.split(".")[:len(base.split(".")) - (node.level - 1)]
                    target = ".".join(parts + ([node.module] if node.module else []))
                else:
                    target = node.module or ""
                subs = [f"{target}.{a.name}" for a in node.names
                        if f"{target}.{a.name}" in modules]
                targets = subs if len(subs) == len(node.names) else [target, *subs]
            else:
                continue
            for t in targets:
                while t and t not in modules:
                    t = t.rpartition(".")[0]
                if t and t != m:
                    edges[m].add(t)
    return edges


def circles(edges: dict) -> list[list[str]]:
    """The groups of modules that import each other, directly or through others
    (strongly connected components of more than one module)."""
    index, low, stack, on, found = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in edges[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = []
            while True:
                w = stack.pop()
                on.discard(w)
                group.append(w)
                if w == v:
                    break
            if len(group) > 1:
                found.append(sorted(group))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return found


def test_the_circle_finder_finds_circles():
    edges = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}, "e": set()}
    assert circles(edges) == [["a", "b", "c"]]
    trees = {"p": ("p/__init__.py", ast.parse("from . import _x\n")),
             "p._x": ("p/_x.py", ast.parse("def f():\n    from p import _y\n")),
             "p._y": ("p/_y.py", ast.parse("from ._x import f\n"))}
    assert import_edges(trees) == {"p": {"p._x"}, "p._x": {"p._y"}, "p._y": {"p._x"}}
    assert circles(import_edges(trees)) == [["p._x", "p._y"]]


def test_no_modules_import_each_other_in_a_circle():
    """No group of the project's modules imports each other round in a circle (imports in
    functions included): each module can be read after the ones it uses."""
    modules = {_module_name(path): (path, tree) for path, tree in _sources(*PACKAGES)}
    found = circles(import_edges(modules))
    assert not found, "modules that import each other in a circle: " + "; ".join(
        " <-> ".join(group) for group in found)


def test_the_checker_finds_reach_ins():
    src = ("from optim._outputs import write_summary\nfrom optim import _fit\n"
           "import render._renderer\nx = vlmfit._grid.BOUNDS_TOL\n"
           "from vlmfit._grid import build_grid\nfrom ._x import y\nimport vlmfit\n"
           "v = optim.__doc__\n")
    found = reach_ins("vlmfit", ast.parse(src))
    assert [f.split(":")[0] for f in found] == ["line 1", "line 2", "line 3"]
    assert reach_ins("experiments", ast.parse(src))[-2:] == [
        "line 4: vlmfit._grid", "line 5: from vlmfit._grid import build_grid"]


def test_no_package_reaches_into_another_packages_private_names():
    bad = []
    for path, tree in _sources(*PACKAGES):
        package = path.split(os.sep)[0]
        bad += [f"{path} {hit}" for hit in reach_ins(package, tree)]
    assert not bad, "private names of another package:\n" + "\n".join(bad)


def _third_party_imports(*folders) -> dict[str, set[str]]:
    """Top-level module name -> files that import it, outside the stdlib and the
    project's own packages."""
    skip = set(PACKAGES) | set(sys.stdlib_module_names) | {"__future__", "tests"}
    found: dict[str, set[str]] = {}
    for path, tree in _sources(*folders):
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                mods = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                mods = [node.module]
            else:
                continue
            for m in mods:
                top = m.split(".")[0]
                if top not in skip:
                    found.setdefault(top, set()).add(path)
    return found


def _norm(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def _distribution(module: str) -> str:
    dists = packages_distributions().get(module) or [module]
    return _norm(dists[0])


def _declared():
    with open(os.path.join(ROOT, "pyproject.toml"), "rb") as f:
        project = tomllib.load(f)["project"]

    def names(reqs):
        return {_norm(re.split(r"[<>=!~;\[ ]", r, maxsplit=1)[0]) for r in reqs}

    return names(project["dependencies"]), names(project["optional-dependencies"]["test"])


def test_dependencies_are_the_imports():
    """Every third-party package the four packages import is a declared dependency, and
    every declared dependency is imported (or is a run-time backend, RUNTIME_ONLY)."""
    deps, _ = _declared()
    imports = _third_party_imports(*PACKAGES)
    used = {_distribution(m): files for m, files in imports.items()}
    undeclared = {d: sorted(f) for d, f in used.items() if d not in deps}
    assert not undeclared, f"imported but not declared in pyproject.toml: {undeclared}"
    unused = deps - set(used) - {_norm(d) for d in RUNTIME_ONLY}
    assert not unused, f"declared in pyproject.toml but never imported: {sorted(unused)}"


def test_test_imports_are_declared():
    deps, test = _declared()
    # a module that is not installed at all is one a test imports to see it fail
    imports = {m: f for m, f in _third_party_imports("tests").items()
               if importlib.util.find_spec(m) is not None}
    undeclared = {d: sorted(f) for d, f in ((_distribution(m), f) for m, f in imports.items())
                  if d not in deps | test}
    assert not undeclared, f"tests import undeclared packages: {undeclared}"
