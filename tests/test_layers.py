"""The package's import layering (see the ``alliance_marl`` package docstring).

Every module under ``alliance_marl/`` is parsed with :mod:`ast` (nothing is imported)
and the imports between the package's own modules form a graph, in two parts:
module-level imports (run when the module is imported) and imports inside functions
or methods (run when called). Checked:

(a) module-level imports form no cycle;
(b) no import, at any level, goes from a lower layer to a higher one, with the layers
    ``envs`` < ``policies`` < (``train``, ``eval``) < ``cli``; ``train`` and ``eval``
    are siblings and import nothing from each other.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PKG = "alliance_marl"
ROOT = Path(__file__).resolve().parents[1] / PKG

CLI_MODULES = {f"{PKG}.cli", f"{PKG}.cli_args", f"{PKG}.train.cli", f"{PKG}.bench",
               f"{PKG}.bench_bullet", f"{PKG}.compile"}
"""The command line and the tools behind its subcommands: the top layer.
``train.cli`` lives in the ``train`` package but is the ``train`` subcommand."""

BASE = {"root", "util"}
"""``alliance_marl`` itself (``__version__``) and ``alliance_marl.util`` (helpers that
import nothing else of the package), importable from every layer."""

ALLOWED = {
    "root": BASE,
    "util": BASE,
    "envs": BASE | {"envs"},
    "policies": BASE | {"envs", "policies"},
    "train": BASE | {"envs", "policies", "train"},
    "eval": BASE | {"envs", "policies", "eval"},
    "cli": BASE | {"envs", "policies", "train", "eval", "cli"},
}
"""Layer -> the layers its modules may import from."""


def layer(module: str) -> str:
    if module in CLI_MODULES:
        return "cli"
    parts = module.split(".")
    if len(parts) == 1:
        return "root"
    if parts[1] in ("util", "envs", "policies", "train", "eval"):
        return parts[1]
    raise AssertionError(f"{module}: no layer assigned; add it to tests/test_layers.py")


def discover() -> dict[str, Path]:
    """Module name -> file, for every ``.py`` file of the package."""
    mods = {}
    for path in sorted(ROOT.rglob("*.py")):
        rel = path.relative_to(ROOT.parent).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        mods[".".join(parts)] = path
    return mods


MODULES = discover()


def _is_package(module: str) -> bool:
    return MODULES[module].name == "__init__.py"


def _resolve(module: str, node: ast.ImportFrom) -> str:
    if not node.level:
        return node.module or ""
    base = module.split(".")
    # a package's own name counts as the first level, a module's parent as the first
    base = base if _is_package(module) else base[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _targets(module: str, node: ast.AST) -> list[str]:
    """The package modules an import statement loads (the named submodule when
    ``from pkg import sub`` names one, else the module it imports from)."""
    out = []
    if isinstance(node, ast.Import):
        names = [a.name for a in node.names]
    else:
        src = _resolve(module, node)
        names = []
        for a in node.names:
            sub = f"{src}.{a.name}"
            names.append(sub if sub in MODULES else src)
    for name in names:
        # ``import a.b.c`` loads a.b.c; keep the longest prefix that is a package module
        parts = name.split(".")
        while parts and ".".join(parts) not in MODULES:
            parts.pop()
        if parts and parts[0] == PKG:
            out.append(".".join(parts))
    return out


class _Imports(ast.NodeVisitor):
    """Collect (target, line) for imports at module level and inside functions.
    Imports under ``if TYPE_CHECKING:`` are skipped (they never run)."""

    def __init__(self, module: str) -> None:
        self.module = module
        self.depth = 0
        self.top: list[tuple[str, int]] = []
        self.inner: list[tuple[str, int]] = []

    def _func(self, node: ast.AST) -> None:
        self.depth += 1
        self.generic_visit(node)
        self.depth -= 1

    visit_FunctionDef = visit_AsyncFunctionDef = visit_Lambda = _func

    def visit_If(self, node: ast.If) -> None:
        test = node.test
        name = test.id if isinstance(test, ast.Name) else getattr(test, "attr", None)
        if name == "TYPE_CHECKING":
            for child in node.orelse:
                self.visit(child)
            return
        self.generic_visit(node)

    def _import(self, node: ast.AST) -> None:
        dest = self.inner if self.depth else self.top
        dest.extend((t, node.lineno) for t in _targets(self.module, node))

    visit_Import = visit_ImportFrom = _import


def _scan() -> tuple[dict[str, dict[str, int]], dict[str, dict[str, int]]]:
    top: dict[str, dict[str, int]] = {}
    inner: dict[str, dict[str, int]] = {}
    for mod, path in MODULES.items():
        v = _Imports(mod)
        v.visit(ast.parse(path.read_text(encoding="utf-8"), filename=str(path)))
        top[mod] = {t: ln for t, ln in reversed(v.top) if t != mod}
        inner[mod] = {t: ln for t, ln in reversed(v.inner) if t != mod}
    return top, inner


TOP, INNER = _scan()


def find_cycles(graph: dict[str, dict[str, int]]) -> list[list[str]]:
    """One cycle per strongly connected component with more than one module
    (Tarjan, then a shortest loop through the component's first module)."""
    return [cycle for _, cycle in components(graph)]


def components(graph: dict[str, dict[str, int]]) -> list[tuple[list[str], list[str]]]:
    """``(modules, cycle)`` for each strongly connected component of more than one
    module: its members, sorted, and a shortest loop through the first of them."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    comps: list[list[str]] = []

    def strong(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                strong(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                comps.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            strong(v)
    cycles = []
    for comp in sorted(comps):
        members, start = set(comp), comp[0]
        prev: dict[str, str] = {}
        frontier, seen, end = [start], {start}, None
        while frontier and end is None:
            nxt = []
            for v in frontier:
                for w in sorted(graph[v]):
                    if w == start:
                        end = v
                        break
                    if w in members and w not in seen:
                        seen.add(w)
                        prev[w] = v
                        nxt.append(w)
                if end is not None:
                    break
            frontier = nxt
        path = [end]
        while path[-1] != start:
            path.append(prev[path[-1]])
        cycles.append((comp, path[::-1] + [start]))
    return cycles


def _describe(cycle: list[str], graph: dict[str, dict[str, int]]) -> str:
    steps = [f"{a} (line {graph[a][b]})" for a, b in zip(cycle, cycle[1:], strict=False)]
    return " -> ".join(steps + [cycle[-1]])


ALL = {m: {**INNER[m], **TOP[m]} for m in MODULES}
"""Every import, at module level or inside a function (the line of the first one)."""


def test_every_module_has_a_layer():
    assert len(MODULES) > 50
    for mod in MODULES:
        layer(mod)


@pytest.mark.parametrize("level", ["module", "any"])
def test_imports_form_no_cycle(level):
    """``module``: module-level imports only (a cycle there can fail at import time);
    ``any``: with the imports inside functions too (a cycle there means two modules
    each need the other, whichever runs first)."""
    graph = TOP if level == "module" else ALL
    found = components(graph)
    assert not found, f"{level}-level import cycles:\n" + "\n".join(
        f"  {len(comp)} modules ({', '.join(comp)}), e.g. {_describe(c, graph)}"
        for comp, c in found)


@pytest.mark.parametrize("level", ["module", "function"])
def test_no_import_goes_up_a_layer(level):
    graph = TOP if level == "module" else INNER
    bad = []
    for mod, targets in sorted(graph.items()):
        for target, line in sorted(targets.items()):
            if layer(target) not in ALLOWED[layer(mod)]:
                bad.append(f"  {mod}:{line} ({layer(mod)}) imports {target} ({layer(target)})")
    assert not bad, f"{level}-level imports against the layering:\n" + "\n".join(bad)


CORE_MAY_IMPORT = {f"{PKG}.envs.config", f"{PKG}.envs.timed_config"}
"""What the env core (``envs.core``) imports from the rest of ``envs`` besides the
physics backends: the config dataclasses only (why: the ``envs.core`` docstring)."""


def test_the_env_core_imports_only_the_configs_from_the_api():
    bad = []
    for mod, targets in sorted(ALL.items()):
        if not mod.startswith(f"{PKG}.envs.core"):
            continue
        for target, line in sorted(targets.items()):
            inside = target.startswith((f"{PKG}.envs.core", f"{PKG}.envs.backends"))
            if not inside and target not in CORE_MAY_IMPORT:
                bad.append(f"  {mod}:{line} imports {target}")
    assert not bad, "the env core imports from the API layer:\n" + "\n".join(bad)


def test_the_checker_sees_cycles_and_upward_imports():
    graph = {"a": {"b": 1}, "b": {"c": 1}, "c": {"a": 1, "d": 1}, "d": {}}
    assert find_cycles(graph) == [["a", "b", "c", "a"]]
    assert find_cycles({"a": {"b": 1}, "b": {}}) == []
    assert layer(f"{PKG}.envs.core.world") == "envs"
    assert layer(f"{PKG}.train.cli") == "cli"
    assert "train" not in ALLOWED["eval"] and "eval" not in ALLOWED["train"]


def test_compile_runs_every_kernel_path():
    from alliance_marl.compile import compile_all

    names = [name for name, _ in compile_all()]
    assert names[:7] == ["orchard, ALLIANCE", "orchard, Python step", "orchard, velocity mode",
                         "timed tasks, ALLIANCE", "timed tasks, faults",
                         "vector env, batched ALLIANCE", "vector env, parallel"]
