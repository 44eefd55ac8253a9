"""Import boundaries between the project's packages, read from the source with `ast` (nothing is imported).

Every import is found, at module level and inside functions (lazy: it runs only when the function
does); imports under `if TYPE_CHECKING:` are type-only and never run. The rules:

- no cycle between packages, and none between modules of one package, through module-level imports.
  Lazy imports are how `cli` reaches core and workers without loading them for client commands; one
  that closes a package cycle must be listed in LAZY_PACKAGE_CYCLES, so a new one is a decision;
- the layering: engine is science (no web, queue or server packages), service the light API front
  end (no torch, engine or workers), core shared infrastructure, schemas and clients installable
  with httpx and pydantic alone.

- inside the engine, one folder per game family (`FAMILIES`): the game-generic parts
  (`engine.game`, `engine.solvers`, `engine.jobs`) import no family, and a family imports no other
  family except as `FAMILY_USES` lists (so a new crossing is a decision); `media` (torch-free data and
  pictures) imports no torch and nothing of the engine, service or workers.

Not seen: imports by name at run time, i.e. engine/registry.py's `FAMILIES`, which it imports with
importlib, and Celery's `include=["workers.tasks"]` in workers/app.py.
"""

from __future__ import annotations

import ast
import sys
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import pytest

from tests.stack import run_python

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("schemas", "clients", "core", "cli", "service", "workers", "engine", "media")


@dataclass(frozen=True)
class Import:
    importer: str  # module doing the import, e.g. "workers.tasks"
    target: str  # most specific module imported, e.g. "engine.jobs" or "torch.nn"
    where: str  # "workers/tasks.py:12"
    lazy: bool  # inside a function: runs when called, not when the module loads
    type_only: bool  # under `if TYPE_CHECKING:`: never runs

    def __str__(self) -> str:
        kind = "lazy " if self.lazy else "type-only " if self.type_only else ""
        return f"{self.where} ({kind}import {self.target})"


def _module_name(root: Path, path: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _walk(
    node: ast.AST, lazy: bool, type_only: bool
) -> Iterator[tuple[ast.Import | ast.ImportFrom, bool, bool]]:
    """Every import statement under node, with whether it is lazy and whether type-only."""
    for child in ast.iter_child_nodes(node):
        if isinstance(child, ast.Import | ast.ImportFrom):
            yield child, lazy, type_only
        elif isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda):
            yield from _walk(child, True, type_only)
        elif isinstance(child, ast.If) and _is_type_checking(child.test):
            yield from _walk(ast.Module(body=child.body, type_ignores=[]), lazy, True)
            yield from _walk(ast.Module(body=child.orelse, type_ignores=[]), lazy, type_only)
        else:  # class bodies, try/except, if/else: they run when the module loads
            yield from _walk(child, lazy, type_only)


def _resolve(
    module: str, is_package: bool, node: ast.Import | ast.ImportFrom, modules: set[str]
) -> list[str]:
    """The modules an import statement loads, the most specific name each (as grimp/import-linter do)."""
    if isinstance(node, ast.Import):
        return [alias.name for alias in node.names]
    base = node.module or ""
    if node.level:
        package = module.split(".") if is_package else module.split(".")[:-1]
        anchor = package[: len(package) - (node.level - 1)]
        base = ".".join([*anchor, base] if base else anchor)
    # `from pkg import sub` loads the submodule pkg.sub; `from pkg import name` only pkg.
    return [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base for a in node.names]


def scan(root: Path, packages: Iterable[str]) -> tuple[Import, ...]:
    paths = {
        _module_name(root, path): path
        for package in packages
        for path in sorted((root / package).rglob("*.py"))
        if "__pycache__" not in path.parts
    }
    found: list[Import] = []
    for module, path in paths.items():
        tree = ast.parse(path.read_text(), filename=str(path))
        for node, lazy, type_only in _walk(tree, False, False):
            for target in dict.fromkeys(_resolve(module, path.name == "__init__.py", node, set(paths))):
                where = f"{path.relative_to(root)}:{node.lineno}"
                found.append(Import(module, target, where, lazy, type_only))
    return tuple(found)


@cache
def project_imports() -> tuple[Import, ...]:
    return scan(ROOT, PACKAGES)


def _top(name: str) -> str:
    return name.split(".")[0]


def _cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one node or a self-loop (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for successor in sorted(edges.get(node, ())):
            if successor not in index:
                visit(successor)
                low[node] = min(low[node], low[successor])
            elif successor in on_stack:
                low[node] = min(low[node], index[successor])
        if low[node] == index[node]:
            component: list[str] = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.append(member)
                if member == node:
                    break
            if len(component) > 1 or node in edges.get(node, ()):
                found.append(sorted(component))

    for node in sorted(edges):
        if node not in index:
            visit(node)
    return sorted(found)


def _report(cycles: list[list[str]], edges: list[tuple[str, str, Import]]) -> str:
    """Each cycle with the import lines that make it."""
    lines = []
    for cycle in cycles:
        members = set(cycle)
        lines.append(" <-> ".join(cycle))
        lines += sorted(
            {f"    {i}" for source, target, i in edges if source in members and target in members}
        )
    return "\n".join(lines)


def package_cycles(
    imports: Iterable[Import], packages: Iterable[str], lazy: bool
) -> tuple[list[list[str]], str]:
    """Cycles between packages through runtime imports (lazy ones too when lazy=True), and a report."""
    names = set(packages)
    edges = [
        (_top(i.importer), _top(i.target), i)
        for i in imports
        if not i.type_only and (lazy or not i.lazy) and _top(i.target) in names
        if _top(i.importer) != _top(i.target)
    ]
    graph: dict[str, set[str]] = {}
    for source, target, _ in edges:
        graph.setdefault(source, set()).add(target)
    cycles = _cycles(graph)
    return cycles, _report(cycles, edges)


def module_cycles(imports: Iterable[Import], package: str) -> tuple[list[list[str]], str]:
    """Cycles between modules of one package through module-level imports, and a report."""
    edges = [
        (i.importer, i.target, i)
        for i in imports
        if not i.type_only and not i.lazy and _top(i.importer) == package == _top(i.target)
    ]
    graph: dict[str, set[str]] = {}
    for source, target, _ in edges:
        graph.setdefault(source, set()).add(target)
    cycles = _cycles(graph)
    return cycles, _report(cycles, edges)


STDLIB = frozenset(sys.stdlib_module_names)
# package -> what it must never import, lazily or not. starlette, kombu and uvicorn go with the
# framework they belong to (fastapi is built on starlette, celery on kombu).
FORBIDDEN: dict[str, frozenset[str]] = {
    "engine": frozenset(
        {"fastapi", "starlette", "uvicorn", "celery", "kombu", "httpx", "redis"}
        | {"service", "workers", "cli", "clients"}
    ),
    "service": frozenset({"torch", "engine", "workers", "cli", "matplotlib"}),
    "core": frozenset({"fastapi", "starlette", "uvicorn", "torch", "engine", "service", "workers", "cli"}),
    "media": frozenset({"fastapi", "starlette", "uvicorn", "torch", "engine", "service", "workers", "cli"}),
}
# package -> all it may import besides the standard library: what installs with the base package.
ONLY: dict[str, frozenset[str]] = {
    # pydantic_core is pydantic's own engine, installed with it (ByAlgorithm rebuilds its errors)
    "schemas": frozenset({"schemas", "pydantic", "pydantic_core"}),
    # pydantic_core is pydantic's own engine, installed with it (the client serialises with it)
    "clients": frozenset({"clients", "schemas", "httpx", "pydantic", "pydantic_core"}),
}


def layering_violations(imports: Iterable[Import], package: str) -> list[str]:
    """Imports in package (lazy included, type-only not: those never run) that its layer forbids."""
    found = []
    for i in imports:
        if _top(i.importer) != package or i.type_only:
            continue
        target = _top(i.target)
        forbidden = target in FORBIDDEN.get(package, ())
        outside = package in ONLY and target not in ONLY[package] and target not in STDLIB
        if forbidden or outside:
            found.append(str(i))
    return found


# --- the walk sees the project whole, and the checks can fail -------------------------------------


def test_the_walk_finds_every_package_and_resolves_imports() -> None:
    # Guards the checks below against passing on an empty or mis-resolved walk.
    imports = project_imports()
    assert {_top(i.importer) for i in imports} == set(PACKAGES)
    targets = {i.target for i in imports}
    assert {"workers.app", "workers.runtime", "engine.jobs", "pydantic", "torch"} <= targets
    assert any(i.lazy and i.importer == "cli.main" and _top(i.target) == "workers" for i in imports)
    assert all(i.target and not i.target.startswith(".") for i in imports)


def _write(root: Path, files: dict[str, str]) -> None:
    for name, text in files.items():
        path = root / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)


def test_the_checks_report_cycles_and_forbidden_imports_in_a_broken_tree(tmp_path: Path) -> None:
    _write(
        tmp_path,
        {
            "engine/__init__.py": "def f() -> None:\n    import fastapi.routing\n",
            "schemas/__init__.py": "import typing_extensions\nfrom clients import x\n",
            "clients/__init__.py": "import schemas\n",
            "core/__init__.py": "",
            "core/a.py": "def f() -> None:\n    from core import b\n",
            "core/b.py": "from core import a\n",
            "workers/__init__.py": "",
            "workers/a.py": "from . import b\n",
            "workers/b.py": "from .a import thing\n",
            "cli/__init__.py": "def f() -> None:\n    import workers\n",
            # type-only imports never run; the plain one makes workers -> cli at module level.
            "workers/c.py": "if TYPE_CHECKING:\n    import clients\nimport cli\n",
        },
    )
    imports = scan(tmp_path, ("engine", "schemas", "clients", "core", "workers", "cli"))
    packages = ("engine", "schemas", "clients", "core", "workers", "cli")
    assert layering_violations(imports, "engine") == ["engine/__init__.py:2 (lazy import fastapi.routing)"]
    assert layering_violations(imports, "schemas") == [
        "schemas/__init__.py:1 (import typing_extensions)",
        "schemas/__init__.py:2 (import clients)",
    ]
    assert package_cycles(imports, packages, lazy=False)[0] == [["clients", "schemas"]]
    assert package_cycles(imports, packages, lazy=True)[0] == [["cli", "workers"], ["clients", "schemas"]]
    assert module_cycles(imports, "workers")[0] == [["workers.a", "workers.b"]]
    assert module_cycles(imports, "core")[0] == []  # a -> b is lazy: no module-level cycle


# --- (a) no cycles between packages ---------------------------------------------------------------

# Package cycles that close only through lazy imports inside functions, each with why it is safe.
# None today: a lazy import that closes a package cycle fails the test until it is written here.
LAZY_PACKAGE_CYCLES: dict[frozenset[str], str] = {}


def test_packages_import_each_other_without_cycles_at_module_level() -> None:
    cycles, report = package_cycles(project_imports(), PACKAGES, lazy=False)
    assert not cycles, "module-level package cycles:\n" + report


def test_package_cycles_through_lazy_imports_are_only_the_listed_ones() -> None:
    cycles, report = package_cycles(project_imports(), PACKAGES, lazy=True)
    found = {frozenset(cycle) for cycle in cycles}
    assert found <= set(LAZY_PACKAGE_CYCLES), "package cycles through lazy imports:\n" + report
    assert set(LAZY_PACKAGE_CYCLES) <= found, "listed lazy package cycles that no longer exist"


# --- (b) no module-level cycles inside a package --------------------------------------------------


@pytest.mark.parametrize("package", PACKAGES)
def test_modules_of_a_package_import_each_other_without_cycles(package: str) -> None:
    # A module-level cycle works or breaks on import order (half-initialised modules): none at all.
    cycles, report = module_cycles(project_imports(), package)
    assert not cycles, f"module-level cycles in {package}/:\n" + report


# --- (c) the layering rules -----------------------------------------------------------------------


@pytest.mark.parametrize("package", sorted({*FORBIDDEN, *ONLY}))
def test_a_package_imports_only_what_its_layer_allows(package: str) -> None:
    assert layering_violations(project_imports(), package) == []


# --- (d) the engine's game families ---------------------------------------------------------------

FAMILIES = ("engine.classic", "engine.forest", "engine.coverage", "engine.trajectories")
GENERIC = ("engine.game", "engine.solvers", "engine.jobs", "engine.registry")
FAMILY_USES: dict[str, frozenset[str]] = {}
"""family -> the other families it may import (none today: what they share is in the generic parts,
`media` or `schemas`)"""


def _family(module: str) -> str | None:
    return next((f for f in (*FAMILIES, *GENERIC) if module == f or module.startswith(f + ".")), None)


def family_violations(imports: Iterable[Import]) -> list[str]:
    """Imports (lazy included, type-only not) across the engine's folders that the rules above forbid."""
    found = []
    for i in imports:
        source, target = _family(i.importer), _family(i.target)
        if i.type_only or source is None or target is None or source == target:
            continue
        if source == "engine.registry" and target != "engine.jobs":
            continue  # the registry names every family's jobs module
        if target in FAMILIES and (source in GENERIC or target not in FAMILY_USES.get(source, ())):
            found.append(str(i))
    return found


def test_the_engines_generic_parts_import_no_family_and_families_not_each_other() -> None:
    assert family_violations(project_imports()) == []


def test_the_family_rule_can_fail() -> None:
    bad = [
        Import("engine.solvers.lp", "engine.classic.matrix", "engine/solvers/lp.py:1", False, False),
        Import("engine.forest.jobs.x", "engine.coverage.field", "engine/forest/jobs/x.py:3", True, False),
        Import("engine.forest.game", "engine.solvers.base", "engine/forest/game.py:2", False, False),
        Import("engine.solvers.lp", "engine.classic.matrix", "engine/solvers/lp.py:4", False, True),
    ]
    assert family_violations(bad) == [
        "engine/solvers/lp.py:1 (import engine.classic.matrix)",
        "engine/forest/jobs/x.py:3 (lazy import engine.coverage.field)",
    ]


# --- the client without the server ------------------------------------------------------------------

# The server's third-party packages and the project's server-side ones: none may be needed.
HIDDEN = [
    "fastapi",
    "starlette",
    "celery",
    "kombu",
    "redis",
    "torch",
    "numpy",
    "scipy",
    "PIL",
    "orjson",
    "uvicorn",
    "pydantic_settings",
    "engine",
    "service",
    "workers",
    "core",
    "cli",
    "media",
]

_PROBE = """
import asyncio
import sys
from importlib.abc import MetaPathFinder

HIDDEN = set({hidden!r})
assert not HIDDEN & {{m.split('.')[0] for m in sys.modules}}, 'loaded before the probe'


class Hide(MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split('.')[0] in HIDDEN:
            raise ModuleNotFoundError(f'No module named {{name!r}} (hidden by the probe)', name=name)
        return None


sys.meta_path.insert(0, Hide())
import schemas
import clients
from clients import AsyncClient, Client

with Client('http://127.0.0.1:1') as client:
    pass


async def open_async() -> None:
    async with AsyncClient('http://127.0.0.1:1'):
        pass


asyncio.run(open_async())
try:  # the finder must really hide: else this probe proves nothing
    import fastapi
except ModuleNotFoundError:
    pass
else:
    raise SystemExit('fastapi imported: the finder hides nothing')
print('ok', sorted(HIDDEN & {{m.split('.')[0] for m in sys.modules}}))
"""


def test_the_client_and_schemas_import_with_the_server_packages_hidden() -> None:
    # `pip install interplay` brings httpx and pydantic only: the client must work with just those.
    result = run_python(["-c", _PROBE.format(hidden=HIDDEN)], env={"PATH": "/usr/bin"})
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "ok []"
