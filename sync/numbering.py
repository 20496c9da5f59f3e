"""Camera counter cross-check: numbering slips and glitches.

While a camera's numbering is sound, its counter minus the strobe seq of its
frames is constant.  A new value held by ``confirm`` consecutive primaries (in
strobe order) is a slip by the difference; shorter excursions are glitches
(SEQ_MISMATCH).  A run of a new value at the very end of the data counts as a
slip.  ``seq_runs`` is the batch form, ``Numbering`` the streaming one; they
decide identically.
"""

from __future__ import annotations

import numpy as np

__all__ = ["seq_runs", "Numbering", "SLIP_FLAG", "MISMATCH_FLAG"]

# The label bits these decisions set (equal to sync.associate.SLIP / SEQ_MISMATCH).
MISMATCH_FLAG = 8
SLIP_FLAG = 16


def seq_runs(k: np.ndarray, confirm: int, final: bool = True):
    """Counter-offset analysis over primaries in strobe order.

    k: (n,) camera counter − strobe seq.  Returns (mismatch (n,) bool, slips [(position, ΔK)],
    k_cur (n,) the numbering in force at each position, k0).  A run of a new value
    at least `confirm` long is a slip (a run at the very end counts when final);
    shorter excursions are mismatches.
    """
    n = len(k)
    mism = np.zeros(n, bool)
    kcur = np.zeros(n, np.int64)
    slips: list = []
    if n == 0:
        return mism, slips, kcur, None
    cut = np.flatnonzero(np.diff(k)) + 1
    starts = np.concatenate([[0], cut])
    ends = np.concatenate([cut, [n]])
    cur = None
    k0 = None
    pending: list = []
    nr = len(starts)
    for i in range(nr):
        s, e = int(starts[i]), int(ends[i])
        v = int(k[s])
        last = final and i == nr - 1
        if cur is None:
            if e - s >= confirm or last:
                for ps, pe in pending:
                    mism[ps:pe] = True
                pending = []
                cur = k0 = v
                kcur[:e] = v
            else:
                pending.append((s, e))
            continue
        if v == cur:
            pass
        elif e - s >= confirm or last:
            slips.append((s, v - cur))
            cur = v
        else:
            mism[s:e] = True
        for ps, pe in pending:
            mism[ps:pe] = True
        pending = []
        kcur[s:e] = cur
    for ps, pe in pending:
        mism[ps:pe] = True
    return mism, slips, kcur, k0


class Numbering:
    """Online twin of seq_runs: counter − strobe seq over primaries in strobe order."""

    def __init__(self, confirm: int):
        self.confirm = confirm
        self.cur = None
        self.k0 = None
        self.run: list = []
        self.run_val = None

    def push(self, rec, k: int) -> list:
        """-> [(rec, extra flags, slip K or None)] now decided."""
        out = []
        if self.cur is not None and k == self.cur:
            out += [(r, MISMATCH_FLAG, None) for r in self.run]
            self.run, self.run_val = [], None
            out.append((rec, 0, None))
            return out
        if self.run and k == self.run_val:
            self.run.append(rec)
        else:
            out += [(r, MISMATCH_FLAG, None) for r in self.run]
            self.run, self.run_val = [rec], k
        if len(self.run) >= self.confirm:
            out += self._resolve()
        return out

    def _resolve(self) -> list:
        out = []
        if self.cur is None:
            self.cur = self.k0 = self.run_val
            out += [(r, 0, None) for r in self.run]
        else:
            dk = self.run_val - self.cur
            self.cur = self.run_val
            out.append((self.run[0], SLIP_FLAG, dk))
            out += [(r, 0, None) for r in self.run[1:]]
        self.run, self.run_val = [], None
        return out

    def flush(self) -> list:
        return self._resolve() if self.run else []
