"""Typed access to a parsed TOML or JSON document: every key's type checked where it is read.

    f = Fields("rig.toml", RigFileError)
    board = f.table(doc, "board", "", hint='add a [board] table with url = "serial:///dev/ttyACM0"')
    rate = f.number(board, "rate_hz", "board.", 240.0)

A key that is absent is "missing" (with the hint); a key that is there with the wrong type is
"expected a …, got …", never mistaken for missing. bool is never a number (TOML's true is
Python's True, which is an int), and 1.0 is not an integer.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["Fields", "MISSING"]

MISSING: Any = KeyError  # the default that makes a key required


class Fields:
    """Readers of one document's keys; errors are ``error("{source}: {key}: {what}")``."""

    def __init__(self, source: str, error: type[Exception]) -> None:
        self.source = source
        self.error = error

    def fail(self, key: str, what: str) -> Exception:
        return self.error(f"{self.source}: {key}: {what}")

    def get(self, table: dict, key: str, where: str, default: Any = MISSING, hint: str = "") -> Any:
        if not isinstance(table, dict):
            raise self.fail(where.rstrip(".") or "(top level)", f"expected a table, got {table!r}")
        if key not in table:
            if default is MISSING:
                raise self.fail(f"{where}{key}", "missing" + (f"; {hint}" if hint else ""))
            return default
        return table[key]

    def number(self, table: dict, key: str, where: str, default: Any = MISSING, hint: str = "") -> float:
        v = self.get(table, key, where, default, hint)
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise self.fail(f"{where}{key}", f"expected a number, got {v!r}")
        return float(v)

    def integer(self, table: dict, key: str, where: str, default: Any = MISSING, hint: str = "") -> int:
        v = self.get(table, key, where, default, hint)
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.fail(f"{where}{key}", f"expected an integer, got {v!r}")
        return v

    def string(self, table: dict, key: str, where: str, default: Any = MISSING, hint: str = "",
               empty: bool = True) -> str:
        v = self.get(table, key, where, default, hint)
        if not isinstance(v, str) or (not empty and not v):
            raise self.fail(f"{where}{key}", f"expected a {'' if empty else 'non-empty '}string, got {v!r}")
        return v

    def table(self, table: dict, key: str, where: str, default: Any = MISSING, hint: str = "") -> dict:
        v = self.get(table, key, where, default, hint)
        if not isinstance(v, dict):
            raise self.fail(f"{where}{key}", f"expected a table, got {v!r}")
        return v

    def tables(self, table: dict, key: str, where: str, hint: str = "") -> list[dict]:
        """A non-empty array of tables ([[key]] in TOML)."""
        v = self.get(table, key, where, MISSING, hint)
        if not isinstance(v, list) or not v or not all(isinstance(t, dict) for t in v):
            raise self.fail(f"{where}{key}", f"expected one or more [[{key}]] tables, got {v!r}")
        return v

    def size(self, table: dict, key: str, where: str, default: Any = MISSING) -> tuple[int, int] | None:
        """[width, height] in whole pixels > 0."""
        v = self.get(table, key, where, default)
        if v is None and default is None:
            return None
        if not (isinstance(v, list) and len(v) == 2
                and all(isinstance(s, int) and not isinstance(s, bool) and s > 0 for s in v)):
            raise self.fail(f"{where}{key}", f"must be [width, height] in whole pixels, got {v!r}")
        return v[0], v[1]

    def array(self, table: dict, key: str, where: str, shape: tuple[int, ...]) -> np.ndarray:
        """Finite numbers (never booleans) in the given shape."""
        v = self.get(table, key, where)
        bad = f"expected numbers in shape {shape}, got {v!r}"
        if not _all_numbers(v):
            raise self.fail(f"{where}{key}", bad)
        try:
            a = np.array(v, dtype=float)
        except (TypeError, ValueError):  # ragged
            raise self.fail(f"{where}{key}", bad) from None
        if a.shape != shape:
            raise self.fail(f"{where}{key}", f"expected shape {shape}, got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise self.fail(f"{where}{key}", f"has a non-finite value: {v!r}")
        return a


def _all_numbers(v: Any) -> bool:
    if isinstance(v, list):
        return all(_all_numbers(x) for x in v)
    return isinstance(v, (int, float)) and not isinstance(v, bool)
