"""Package surfaces that load their modules on first use (PEP 562).

A package lists its public names and the module each lives in; ``from host_sdk.io import
Take`` then imports ``host_sdk.io.take`` only then, so that importing one part of the SDK
does not pay for every other (OpenCV, ezc3d, numba) and packages that import each other
do not meet half-initialised.
"""

from __future__ import annotations

import importlib
import sys
from typing import Any, Callable


def lazy_exports(package: str, names: dict[str, str]) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """``(__getattr__, __dir__)`` for package ``package``: name -> the submodule (relative, ``.take``) holding it."""
    def __getattr__(name: str) -> Any:
        where = names.get(name)
        if where is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(where, package), name)
        globals_of(package)[name] = value  # the next look-up is a plain attribute
        return value

    def __dir__() -> list[str]:
        return sorted(set(globals_of(package)) | set(names))

    return __getattr__, __dir__


def globals_of(package: str) -> dict[str, Any]:
    return vars(sys.modules[package])
