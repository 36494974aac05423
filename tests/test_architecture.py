"""The package's shape, read from its source with ``ast`` (nothing is imported):

- imports run one way: no cycle between modules of ``hrsa_cam`` (``if TYPE_CHECKING:`` imports
  excepted, they never run; imports inside functions count, they are still dependencies);
- no module uses another's private names (``from .x import _name``, ``x._name``);
- no function is longer than :data:`MAX_FUNCTION_LINES` lines.

:data:`KNOWN_PENDING` lists violations that are being fixed elsewhere; each must still be a
violation (so the list shrinks as they are fixed) and is skipped until then.
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "hrsa_cam"

#: The hard limit on a function's length, ``def`` line to last line, docstring included.
MAX_FUNCTION_LINES = 100

#: ``(file, violation)`` pairs skipped while a fix is under way elsewhere; empty on main.
KNOWN_PENDING: set[tuple[str, str]] = set()


@dataclass
class Module:
    """One source file of the package."""

    name: str  # dotted, e.g. hrsa_cam.cli.kin
    path: Path
    tree: ast.Module
    is_package: bool
    imports: set[str] = field(default_factory=set)  # modules of hrsa_cam it depends on

    @property
    def file(self) -> str:
        return self.path.relative_to(ROOT).as_posix()


def _module_name(path: Path) -> tuple[str, bool]:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    is_package = parts[-1] == "__init__"
    if is_package:
        parts = parts[:-1]
    return ".".join(parts), is_package


def _load() -> dict[str, Module]:
    mods = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        name, is_package = _module_name(path)
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        mods[name] = Module(name, path, tree, is_package)
    return mods


MODULES = _load()


def _type_checking_only(tree: ast.Module) -> set[int]:
    """ids of the import nodes under ``if TYPE_CHECKING:``."""
    out: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If):
            test = node.test
            name = test.id if isinstance(test, ast.Name) else getattr(test, "attr", None)
            if name == "TYPE_CHECKING":
                out |= {id(n) for stmt in node.body for n in ast.walk(stmt)}
    return out


def _base(mod: Module, node: ast.ImportFrom) -> str:
    """The absolute module an ``ImportFrom`` reads from."""
    if node.level == 0:
        return node.module or ""
    package = mod.name if mod.is_package else mod.name.rsplit(".", 1)[0]
    parts = package.split(".")
    if node.level > 1:
        parts = parts[: len(parts) - (node.level - 1)]
    return ".".join(parts + ([node.module] if node.module else []))


@dataclass(frozen=True)
class Imported:
    """A name bound by an import: ``module`` is the hrsa_cam module it comes from, ``name``
    the attribute of it (None: the module itself is bound)."""

    local: str
    module: str
    name: str | None
    node: ast.AST


def _imports(mod: Module) -> Iterator[Imported]:
    skip = _type_checking_only(mod.tree)
    for node in ast.walk(mod.tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name.split(".")[0] == "hrsa_cam":
                    yield Imported(a.asname or a.name, a.name, None, node)
        elif isinstance(node, ast.ImportFrom):
            base = _base(mod, node)
            if base.split(".")[0] != "hrsa_cam":
                continue
            for a in node.names:
                sub = f"{base}.{a.name}"
                if sub in MODULES:
                    yield Imported(a.asname or a.name, sub, None, node)
                else:
                    yield Imported(a.asname or a.name, base, a.name, node)


for _mod in MODULES.values():
    _mod.imports = {i.module for i in _imports(_mod) if i.module != _mod.name}


def _cycles() -> list[list[str]]:
    """One cycle through each strongly connected group of modules (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    groups: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(MODULES[v].imports & MODULES.keys()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                group.append(w)
                if w == v:
                    break
            if len(group) > 1:
                groups.append(sorted(group))

    for v in sorted(MODULES):
        if v not in index:
            visit(v)
    return [_a_cycle(g) for g in groups]


def _a_cycle(group: list[str]) -> list[str]:
    """A shortest cycle from the group's first module back to itself, within the group."""
    start, members = group[0], set(group)
    paths = {start: [start]}
    frontier = [start]
    while frontier:
        nxt = []
        for v in frontier:
            for w in sorted(MODULES[v].imports & members):
                if w == start:
                    return [*paths[v], start]
                if w not in paths:
                    paths[w] = [*paths[v], w]
                    nxt.append(w)
        frontier = nxt
    raise AssertionError(f"no cycle in {group}")


def _private(name: str | None) -> bool:
    return bool(name) and name.startswith("_") and not name.startswith("__")


def _short(module: str) -> str:
    return module.rsplit(".", 1)[-1]


def _private_uses(mod: Module) -> Iterator[str]:
    aliases: dict[str, str] = {}
    for imp in _imports(mod):
        if imp.module == mod.name:
            continue
        if imp.name is None:
            aliases[imp.local] = imp.module
        elif _private(imp.name):
            yield f"private {_short(imp.module)}.{imp.name}"
    for node in ast.walk(mod.tree):
        if (
            isinstance(node, ast.Attribute)
            and isinstance(node.value, ast.Name)
            and node.value.id in aliases
            and _private(node.attr)
        ):
            yield f"private {_short(aliases[node.value.id])}.{node.attr}"


def _functions(tree: ast.AST, prefix: str = "") -> Iterator[tuple[str, ast.AST]]:
    for node in ast.iter_child_nodes(tree):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            yield prefix + node.name, node
            yield from _functions(node, f"{prefix}{node.name}.")
        elif isinstance(node, ast.ClassDef):
            yield from _functions(node, f"{prefix}{node.name}.")
        else:
            yield from _functions(node, prefix)


def _long_functions(mod: Module) -> Iterator[str]:
    for name, node in _functions(mod.tree):
        end = getattr(node, "end_lineno", None) or 0
        if end - node.lineno + 1 > MAX_FUNCTION_LINES:
            yield f"long {name}"


def violations() -> set[tuple[str, str]]:
    """Every ``(file, violation)`` of the three rules in the package as it is."""
    found: set[tuple[str, str]] = set()
    for cycle in _cycles():
        found.add((MODULES[cycle[0]].file, "cycle " + " -> ".join(cycle)))
    for mod in MODULES.values():
        found |= {(mod.file, v) for v in _private_uses(mod)}
        found |= {(mod.file, v) for v in _long_functions(mod)}
    return found


def _report(bad: set[tuple[str, str]]) -> str:
    return "\n".join(f"{f}: {v}" for f, v in sorted(bad))


def test_the_package_is_read():
    # The walk finds the modules and their imports (else every rule below passes vacuously).
    assert {"hrsa_cam.kinematics", "hrsa_cam.cli", "hrsa_cam.cli.kin"} <= MODULES.keys()
    assert "hrsa_cam.kinematics" in MODULES["hrsa_cam.robot"].imports
    assert "hrsa_cam.cli" in MODULES["hrsa_cam.cli.kin"].imports


def test_no_import_cycles():
    bad = {v for v in violations() if v[1].startswith("cycle")} - KNOWN_PENDING
    assert not bad, "import cycles:\n" + _report(bad)


def test_no_private_names_across_modules():
    bad = {v for v in violations() if v[1].startswith("private")} - KNOWN_PENDING
    assert not bad, "private names used across modules:\n" + _report(bad)


def test_no_function_over_the_limit():
    bad = {v for v in violations() if v[1].startswith("long")} - KNOWN_PENDING
    assert not bad, f"functions over {MAX_FUNCTION_LINES} lines:\n" + _report(bad)


def test_known_pending_entries_are_still_pending():
    # A fixed violation leaves the list, so that it cannot come back unnoticed.
    stale = KNOWN_PENDING - violations()
    assert not stale, "fixed, remove from KNOWN_PENDING:\n" + _report(stale)


# --------------------------------------------------------------------------- the rules themselves


@pytest.fixture
def fake_package(tmp_path, monkeypatch):
    """Point the walk at a made-up package; returns a function writing its modules."""

    def write(files: dict[str, str]) -> set[tuple[str, str]]:
        for rel, text in files.items():
            p = tmp_path / "hrsa_cam" / rel
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_text(text)
        monkeypatch.setattr(f"{__name__}.ROOT", tmp_path)
        monkeypatch.setattr(f"{__name__}.PACKAGE", tmp_path / "hrsa_cam")
        mods = _load()
        monkeypatch.setattr(f"{__name__}.MODULES", mods)
        for m in mods.values():
            m.imports = {i.module for i in _imports(m) if i.module != m.name}
        return violations()

    return write


def test_rules_catch_what_they_should(fake_package):
    long_body = "\n".join(f"        x{i} = {i}" for i in range(MAX_FUNCTION_LINES))
    found = fake_package(
        {
            "__init__.py": "",
            "a.py": "from . import b\n",
            "b.py": "def f():\n    from .a import thing\n",
            "c.py": "from .d import _hidden\nfrom . import d as dd\ny = dd._other\n",
            "d.py": "_hidden = 1\n_other = 2\n",
            "e.py": f"class K:\n    def big(self):\n{long_body}\n",
            "f.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from .g import T\n",
            "g.py": "from .f import U\n",
            "sub/__init__.py": "from .m import x\n",
            "sub/m.py": "from . import n\nx = 1\n",
            "sub/n.py": "from ..d import _other\n",
        }
    )
    assert found == {
        ("hrsa_cam/a.py", "cycle hrsa_cam.a -> hrsa_cam.b -> hrsa_cam.a"),
        ("hrsa_cam/c.py", "private d._hidden"),
        ("hrsa_cam/c.py", "private d._other"),
        ("hrsa_cam/e.py", "long K.big"),
        ("hrsa_cam/sub/n.py", "private d._other"),
    }
