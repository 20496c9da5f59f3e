"""The import graph of the four packages, read with ast: the SDK never imports the mocks, and
imports between packages run one way (firmware_proto <- sync <- host_sdk <- hw_mocks).

Every import counts: plain, relative, inside functions, under TYPE_CHECKING, and
``importlib.import_module`` / ``__import__`` with a literal module name.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("firmware_proto", "sync", "host_sdk", "hw_mocks")


def module_name(root: Path, path: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imports_of(path: Path, module: str) -> list[tuple[int, str]]:
    """(line, imported module) for every import in the file, relative ones resolved."""
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module or ""
            out.append((node.lineno, name))
        elif isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant) \
                and isinstance(node.args[0].value, str):
            f = node.func
            called = f.attr if isinstance(f, ast.Attribute) else f.id if isinstance(f, ast.Name) else ""
            if called in ("import_module", "__import__"):
                out.append((node.lineno, node.args[0].value))
    return out


def package_edges(root: Path) -> dict[tuple[str, str], list[str]]:
    """(importing package, imported package) -> ["module:line", ...] over every module of the four packages."""
    edges: dict[tuple[str, str], list[str]] = {}
    for pkg in PACKAGES:
        for path in sorted((root / pkg).rglob("*.py")):
            mod = module_name(root, path)
            for line, name in imports_of(path, mod):
                top = name.split(".")[0]
                if top in PACKAGES and top != pkg:
                    edges.setdefault((pkg, top), []).append(f"{mod}:{line} imports {name}")
    return edges


def find_cycle(edges) -> list[str] | None:
    """A cycle among the packages as [a, b, ..., a], or None."""
    graph: dict[str, set] = {}
    for a, b in edges:
        graph.setdefault(a, set()).add(b)
    state: dict[str, int] = {}

    def visit(n, path):
        state[n] = 1
        for m in sorted(graph.get(n, ())):
            if state.get(m) == 1:
                return path[path.index(m):] + [m] if m in path else [n, m, n]
            if m not in state:
                found = visit(m, path + [m])
                if found:
                    return found
        state[n] = 2
        return None

    for n in sorted(graph):
        if n not in state:
            found = visit(n, [n])
            if found:
                return found
    return None


def check(root: Path) -> list[str]:
    """Every way the tree breaks the layering, one line each (empty: none)."""
    edges = package_edges(root)
    problems = [f"the SDK imports the mocks: {w}" for w in edges.get(("host_sdk", "hw_mocks"), [])]
    cycle = find_cycle(edges)
    if cycle:
        why = [w for a, b in zip(cycle, cycle[1:]) for w in edges[a, b][:2]]
        problems.append(f"import cycle between packages {' -> '.join(cycle)}: " + "; ".join(why))
    return problems


def test_the_sdk_never_imports_the_mocks_and_packages_form_no_cycle():
    assert check(ROOT) == []


def test_imports_run_one_way_down():
    rank = {p: i for i, p in enumerate(PACKAGES)}
    upward = [w for (a, b), ws in package_edges(ROOT).items() if rank[b] > rank[a] for w in ws]
    assert upward == []


def _tree(tmp_path: Path, files: dict[str, str]) -> Path:
    for pkg in PACKAGES:
        (tmp_path / pkg).mkdir()
        (tmp_path / pkg / "__init__.py").write_text("")
    for name, text in files.items():
        (tmp_path / name).write_text(text)
    return tmp_path


def test_the_check_sees_a_hidden_import_of_the_mocks(tmp_path):
    root = _tree(tmp_path, {"host_sdk/rig.py": "import importlib\n\ndef f():\n    return importlib.import_module('hw_mocks.rig')\n",
                            "hw_mocks/cams.py": "from host_sdk import rig\n"})
    problems = check(root)
    assert len(problems) == 2
    assert problems[0] == "the SDK imports the mocks: host_sdk.rig:4 imports hw_mocks.rig"
    assert problems[1].startswith("import cycle between packages host_sdk -> hw_mocks -> host_sdk")


def test_the_check_sees_a_relative_import_closing_a_cycle(tmp_path):
    root = _tree(tmp_path, {"sync/a.py": "from .b import x\n", "sync/b.py": "from host_sdk.io import take\n",
                            "host_sdk/io.py": "from sync import a\n", "firmware_proto/p.py": "from ..sync import a\n"})
    problems = check(root)
    assert len(problems) == 1 and "import cycle between packages" in problems[0]
    assert imports_of(root / "sync/a.py", "sync.a") == [(1, "sync.b")]
    assert imports_of(root / "firmware_proto/p.py", "firmware_proto.p") == [(1, "sync")]


def private_imports(root: Path) -> list[str]:
    """"module imports other._name" for every underscore name imported from another module."""
    out = []
    for pkg in PACKAGES:
        for path in sorted((root / pkg).rglob("*.py")):
            mod = module_name(root, path)
            package = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
            for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
                if isinstance(node, ast.ImportFrom) and node.module != "__future__":
                    base = package.split(".")[: len(package.split(".")) - node.level + 1] if node.level else []
                    src = ".".join(base + ([node.module] if node.module else []))
                    out += [f"{mod} imports {src}.{a.name}" for a in node.names
                            if a.name.startswith("_") and not a.name.startswith("__")]
    return out


def test_no_module_imports_another_modules_private_names():
    assert private_imports(ROOT) == []


def test_the_check_sees_a_private_name_imported(tmp_path):
    root = _tree(tmp_path, {"sync/a.py": "def _fit():\n    pass\n", "sync/b.py": "from .a import _fit, __doc__\n"})
    assert private_imports(root) == ["sync.b imports sync.a._fit"]
