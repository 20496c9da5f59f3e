"""Each host_sdk subpackage's public surface: __all__ resolves, and every name the README and
the docstrings import or name is there (what an integrator copies must import)."""

from __future__ import annotations

import ast
import importlib
import re
import types
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SDK = ROOT / "host_sdk"
PACKAGES = sorted(f"host_sdk.{p.parent.name}" for p in SDK.glob("*/__init__.py") if p.parent.name != "cli")
IMPORT_LINE = re.compile(r"^\s*from (host_sdk[\w.]*) import ([\w, ()]+?)\s*(#.*)?$", re.M)


def readme_python_blocks() -> list[str]:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    return re.findall(r"```python\n(.*?)```", text, re.S)


def imports_in(source: str) -> list[tuple[str, str]]:
    """(module, name) of every ``from host_sdk... import name`` in a piece of Python."""
    out = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("host_sdk"):
            out += [(node.module, a.name) for a in node.names]
    return out


def docstring_imports() -> list[tuple[str, str, str]]:
    """(file, module, name) of every ``from host_sdk... import ...`` line in a host_sdk docstring."""
    out = []
    for path in sorted(SDK.rglob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
                doc = ast.get_docstring(node) or ""
                for m in IMPORT_LINE.finditer(doc):
                    for name in m.group(2).replace("(", "").replace(")", "").split(","):
                        if name.strip():
                            out.append((str(path.relative_to(ROOT)), m.group(1), name.strip()))
    return out


@pytest.mark.parametrize("package", PACKAGES)
def test_every_package_lists_a_surface_that_resolves(package):
    mod = importlib.import_module(package)
    assert getattr(mod, "__all__", None), f"{package} has no __all__"
    for name in mod.__all__:
        value = getattr(mod, name)
        assert not isinstance(value, types.ModuleType), f"{package}.{name} is a module, not the public object"
        assert not name.startswith("_")
    assert set(mod.__all__) <= set(dir(mod))


def test_readme_imports_resolve():
    pairs = [p for block in readme_python_blocks() for p in imports_in(block)]
    assert len(pairs) >= 8, "the README's Python blocks import the SDK"
    for module, name in pairs:
        value = getattr(importlib.import_module(module), name)
        if not module.rpartition(".")[2] == name:  # from pkg import module-named-function
            assert not isinstance(value, types.ModuleType) or name in ("solve", "footskate", "splice"), (module, name)


def test_docstring_imports_resolve():
    pairs = docstring_imports()
    assert pairs, "the package docstrings show their imports"
    for where, module, name in pairs:
        assert hasattr(importlib.import_module(module), name), f"{where}: from {module} import {name}"


def test_readme_geometry_sentence_names_real_functions():
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    sentence = re.search(r"Geometry is plain functions.*?\)", text, re.S).group(0)
    names = re.findall(r"`([A-Za-z_][\w.]*)`", sentence)
    geometry = importlib.import_module("host_sdk.geometry")
    assert "triangulate" in names and "CameraModel.project" in names
    for dotted in names:
        if dotted == "host_sdk.geometry":
            continue
        head, _, attr = dotted.partition(".")
        value = getattr(geometry, head)
        assert callable(value) and not isinstance(value, types.ModuleType), dotted
        if attr:
            assert callable(getattr(value, attr)), dotted


def test_the_function_named_like_its_module_wins_whichever_is_imported_first():
    import host_sdk.geometry.triangulate  # noqa: F401  (the submodule, imported explicitly)
    from host_sdk.geometry import triangulate
    assert callable(triangulate) and not isinstance(triangulate, types.ModuleType)
    from host_sdk.geometry import CameraModel, load_calibration
    from host_sdk.geometry.camera import CameraModel as direct
    from host_sdk.io.calibfile import load_calibration as direct_load
    assert CameraModel is direct and load_calibration is direct_load


def test_an_unknown_name_is_an_attribute_error():
    import host_sdk.io
    with pytest.raises(AttributeError, match="no attribute 'Nope'"):
        host_sdk.io.Nope  # noqa: B018
    with pytest.raises(ImportError):
        exec("from host_sdk.geometry import Nope", {})
