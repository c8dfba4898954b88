"""The package's import structure: every module imports, and no module imports itself back
through others (module-level and function-level imports alike; importing ``a.b`` counts as
importing the package ``a`` too, as Python runs its ``__init__``)."""

import ast
import importlib
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
PACKAGE = SRC / "dsact"


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(SRC).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {_module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def _imports(name: str, path: Path) -> set[str]:
    """The dsact modules that ``name`` imports anywhere in its file, with their packages."""
    is_package = path.name == "__init__.py"
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = name.split(".") if is_package else name.split(".")[:-1]
                base = base[: len(base) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            targets = [mod] + [f"{mod}.{a.name}" for a in node.names]
        else:
            continue
        for t in targets:
            if t in MODULES:
                found.add(t)
    # importing a.b.c runs a and a.b first
    for t in list(found):
        parts = t.split(".")
        found.update(".".join(parts[:k]) for k in range(1, len(parts)) if ".".join(parts[:k]) in MODULES)
    found.discard(name)
    # a package's own __init__ is not a cycle of its submodules: drop the parents of `name`
    parts = name.split(".")
    return found - {".".join(parts[:k]) for k in range(1, len(parts))}


GRAPH = {name: _imports(name, path) for name, path in MODULES.items()}


def _cycle_from(start: str) -> list[str] | None:
    stack, seen = [(start, [start])], set()
    while stack:
        node, trail = stack.pop()
        for nxt in GRAPH[node]:
            if nxt == start:
                return trail + [start]
            if nxt not in seen:
                seen.add(nxt)
                stack.append((nxt, trail + [nxt]))
    return None


def test_no_import_circle():
    cycles = {name: c for name in GRAPH if (c := _cycle_from(name))}
    assert not cycles, "\n".join(" -> ".join(c) for c in cycles.values())


def test_the_lowest_layers_import_nothing_of_dsact_above_them():
    assert GRAPH["dsact.errors"] == set()
    assert GRAPH["dsact.policy.runtime"] == set()  # the deployment runtime: numpy only
    assert GRAPH["dsact.registry"] <= {"dsact.errors"}  # the table sits below the configuration


@pytest.mark.parametrize("name", sorted(n for n in MODULES if n != "dsact.__main__"))
def test_every_module_imports(name):
    importlib.import_module(name)
