"""The house rules of docs/architecture.md, checked on the source: which floor may import which,
no import circle across files, and no room that outgrows a reader.

Every ``import`` and ``from … import`` under ``src/fleetbid`` counts, wherever it stands (at the
top, inside a function, under ``TYPE_CHECKING``): a deferred import is still an arrow.
"""

from __future__ import annotations

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src"
PACKAGE = SRC / "fleetbid"

#: What each floor may import of fleetbid (besides itself). The ground floor imports nothing.
ALLOWED: dict[str, set[str]] = {
    "contracts": set(),
    "core": {"contracts"},
    "robot": {"contracts", "core"},
    "service": {"contracts", "core"},
    "sim": {"contracts", "core"},
    "learn": {"contracts", "core", "sim"},
    "experiments": {"contracts", "core", "sim", "learn"},
    "programs": {"contracts", "core", "sim", "learn", "experiments", "robot", "service"},
    "cli": {"contracts", "core", "sim", "learn", "experiments", "robot", "service", "programs"},
    # the public face: lookahead_auction and the PettingZoo env (lazily)
    "__init__": {"contracts", "core", "sim"},
}

#: Modules allowed to be longer than MAX_LINES, with the reason docs/architecture.md gives.
LONG_MODULES: dict[str, str] = {}
MAX_LINES = 700


def module_name(path: Path) -> str:
    parts = path.relative_to(SRC).with_suffix("").parts
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def modules() -> dict[str, Path]:
    return {module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def imports_of(path: Path, known: dict[str, Path]) -> set[str]:
    """The fleetbid modules ``path`` imports: ``from a.b import c`` is ``a.b.c`` when that is a
    module, else ``a.b``."""
    tree = ast.parse(path.read_text(), filename=str(path))
    me = module_name(path)
    package = me if path.name == "__init__.py" else me.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")
                anchor = anchor[: len(anchor) - (node.level - 1)]
                base = ".".join([*anchor, base] if base else anchor)
            names = [
                f"{base}.{a.name}" if f"{base}.{a.name}" in known else base for a in node.names
            ]
        else:
            continue
        for name in names:
            while name and name not in known:
                name = name.rpartition(".")[0]
            if name.startswith("fleetbid") and name != me:
                found.add(name)
    return found


def floor(module: str) -> str:
    parts = module.split(".")
    return "__init__" if len(parts) == 1 else parts[1]


def graph() -> dict[str, set[str]]:
    known = modules()
    return {name: imports_of(path, known) for name, path in known.items()}


def test_architecture__floors_import_only_what_they_may() -> None:
    wrong = []
    for module, targets in graph().items():
        mine = floor(module)
        assert mine in ALLOWED, f"{module}: floor {mine!r} is not in docs/architecture.md"
        for target in sorted(targets):
            theirs = floor(target)
            if theirs != mine and theirs not in ALLOWED[mine]:
                wrong.append(f"{module} -> {target}")
    assert wrong == [], "imports against the floors:\n" + "\n".join(wrong)


def test_architecture__no_import_circle_across_files() -> None:
    g = graph()
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    circles: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:  # Tarjan's strongly connected components
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in sorted(g[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                circles.append(sorted(component))

    for v in sorted(g):
        if v not in index:
            visit(v)
    assert circles == [], "import circles:\n" + "\n".join(" <-> ".join(c) for c in circles)


def test_architecture__modules_stay_readable() -> None:
    long = {}
    for module, path in modules().items():
        lines = len(path.read_text().splitlines())
        if lines > MAX_LINES and module not in LONG_MODULES:
            long[module] = lines
    assert long == {}, f"modules over {MAX_LINES} lines (split them, or say why in the docs)"
