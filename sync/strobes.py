"""The run's strobes by sequence number: gaps filled, lattice queries, growable for streaming."""

from __future__ import annotations

import numpy as np

from .errors import SyncError

__all__ = ["StrobeTable"]


class StrobeTable:
    """Strobes by sequence number, growable and evictable, gaps filled by interpolation.

    Times are float µs relative to ``ref_us`` (the first strobe's int board time).
    ``reported`` says whether the board reported a strobe or it was filled in.
    """

    def __init__(self, max_fill: int = 10_000, capacity: int = 4096):
        self.max_fill = int(max_fill)
        self.ref_us: int | None = None
        self._seq = np.empty(capacity, dtype=np.int64)
        self._t = np.empty(capacity, dtype=np.float64)
        self._rep = np.empty(capacity, dtype=bool)
        self._lo = 0
        self._hi = 0
        self._last: int | None = None   # the newest seq, as a Python int (asked once per frame and strobe)
        self.first_seq: int | None = None
        self.first_t = 0.0
        self.n_reported = 0
        self._period: float | None = None

    @classmethod
    def from_arrays(cls, seq, t_board_us, max_fill: int = 10_000) -> "StrobeTable":
        seq = np.asarray(seq, dtype=np.int64)
        t = np.asarray(t_board_us)
        if seq.shape != t.shape or seq.ndim != 1:
            raise SyncError("strobe seq and t_board_us must be 1-D of one length, got %s and %s"
                            % (seq.shape, t.shape))
        if len(seq) < 2:
            raise SyncError("need at least 2 strobes to know the strobe period, got %d" % len(seq))
        o = np.argsort(seq, kind="stable")
        seq, t = seq[o], t[o]
        keep = np.concatenate([[True], np.diff(seq) > 0])
        seq, t = seq[keep], t[keep]
        tab = cls(max_fill, capacity=1)
        tab.ref_us = int(t[0])
        tr = (t.astype(np.int64) - np.int64(tab.ref_us)).astype(np.float64) if np.issubdtype(t.dtype, np.integer) \
            else t.astype(np.float64) - tab.ref_us
        if np.any(np.diff(tr) <= 0):
            raise SyncError("strobe times do not increase with seq; pass one run's strobes (seq restarts at START)")
        gap = np.diff(seq)
        fill = (gap > 1) & (gap <= tab.max_fill)
        if fill.any():
            parts_s, parts_t, parts_r = [seq[:1]], [tr[:1]], [np.ones(1, bool)]
            for i in range(len(gap)):
                if fill[i]:
                    s = np.arange(seq[i] + 1, seq[i + 1], dtype=np.int64)
                    parts_s.append(s)
                    parts_t.append(np.interp(s, seq[i:i + 2], tr[i:i + 2]))
                    parts_r.append(np.zeros(len(s), bool))
                parts_s.append(seq[i + 1:i + 2])
                parts_t.append(tr[i + 1:i + 2])
                parts_r.append(np.ones(1, bool))
            s_all, t_all, r_all = np.concatenate(parts_s), np.concatenate(parts_t), np.concatenate(parts_r)
        else:
            s_all, t_all, r_all = seq, tr, np.ones(len(seq), bool)
        tab._seq, tab._t, tab._rep = s_all, t_all, r_all
        tab._lo, tab._hi = 0, len(s_all)
        tab._last = int(s_all[-1])
        tab.first_seq, tab.first_t = int(s_all[0]), 0.0
        tab.n_reported = int(len(seq))
        tab._period = float(t_all[-1] - t_all[0]) / float(s_all[-1] - s_all[0])
        return tab

    # --- growth (online)
    def _ensure(self, extra: int) -> None:
        if self._hi + extra <= len(self._seq):
            return
        n = self._hi - self._lo
        cap = max(2 * (n + extra), 1024)
        for name in ("_seq", "_t", "_rep"):
            old = getattr(self, name)
            new = np.empty(cap, dtype=old.dtype)
            new[:n] = old[self._lo:self._hi]
            setattr(self, name, new)
        self._lo, self._hi = 0, n

    def add(self, seq: int, t_board_us: int) -> None:
        """Append one reported strobe (in seq order; a repeat or an old one is ignored)."""
        seq = int(seq)
        if self.ref_us is None:
            self.ref_us = int(t_board_us)
        t = float(int(t_board_us) - self.ref_us)
        if self.first_seq is None:
            self.first_seq, self.first_t = seq, t
        if self._hi > self._lo:
            last = int(self._seq[self._hi - 1])
            if seq <= last:
                i = int(np.searchsorted(self._seq[self._lo:self._hi], seq)) + self._lo
                if i < self._hi and self._seq[i] == seq and not self._rep[i]:
                    self._t[i], self._rep[i] = t, True
                    self.n_reported += 1
                return
            gap = seq - last
            if 1 < gap <= self.max_fill:
                self._ensure(gap)
                s = np.arange(last + 1, seq, dtype=np.int64)
                tl = self._t[self._hi - 1]
                k = len(s)
                self._seq[self._hi:self._hi + k] = s
                self._t[self._hi:self._hi + k] = tl + (s - last) * (t - tl) / gap
                self._rep[self._hi:self._hi + k] = False
                self._hi += k
        self._ensure(1)
        self._seq[self._hi], self._t[self._hi], self._rep[self._hi] = seq, t, True
        self._hi += 1
        self._last = seq
        self.n_reported += 1
        if seq != self.first_seq:
            self._period = (t - self.first_t) / (seq - self.first_seq)

    def evict_before_time(self, t_rel: float) -> None:
        """Forget strobes older than t_rel (keeps at least two)."""
        i = int(np.searchsorted(self._t[self._lo:self._hi], t_rel)) + self._lo
        self._lo = min(i, max(self._lo, self._hi - 2))

    # --- queries
    def __len__(self) -> int:
        return self._hi - self._lo

    @property
    def seq(self) -> np.ndarray:
        return self._seq[self._lo:self._hi]

    @property
    def t(self) -> np.ndarray:
        return self._t[self._lo:self._hi]

    @property
    def reported(self) -> np.ndarray:
        return self._rep[self._lo:self._hi]

    @property
    def last_seq(self) -> int:
        return self._last if self._last is not None else int(self._seq[self._hi - 1])

    @property
    def last_t(self) -> float:
        return float(self._t[self._hi - 1])

    @property
    def period_us(self) -> float:
        if self._period is None:
            raise SyncError("need at least 2 strobes to know the strobe period")
        return self._period

    def _index(self, s: int) -> int:
        """Array index (into the private arrays) of strobe seq s, or −1."""
        if self._hi == self._lo:
            return -1
        i = s - int(self._seq[self._lo]) + self._lo
        if self._lo <= i < self._hi and self._seq[i] == s:
            return i
        i = int(np.searchsorted(self._seq[self._lo:self._hi], s)) + self._lo
        return i if i < self._hi and self._seq[i] == s else -1

    def __contains__(self, s: int) -> bool:
        """Strobe seq s is in the table (reported or filled, not evicted)."""
        return self._index(int(s)) >= 0

    @property
    def oldest_t(self) -> float:
        """Time (µs rel) of the oldest strobe still kept."""
        return float(self._t[self._lo])

    def time_at(self, s: int) -> float:
        """Scalar time_of."""
        i = self._index(s)
        if i >= 0:
            return float(self._t[i])
        return float(self.time_of(np.array([s]))[0])

    def is_filled(self, s: int) -> bool:
        """Strobe seq s is kept but was filled in between reported ones (the board never reported it)."""
        i = self._index(s)
        return i >= 0 and not self._rep[i]

    def is_reported(self, s: int) -> bool:
        i = self._index(s)
        return i >= 0 and bool(self._rep[i])

    def nearest1(self, b: float) -> tuple[int, float]:
        """Scalar nearest: (seq, strobe time); past the end, the lattice continues."""
        P = self.period_us
        lt = float(self._t[self._hi - 1])
        if b > lt + P / 2:
            k = int(round((b - lt) / P))
            return self.last_seq + k, lt + k * P
        t0 = float(self._t[self._lo])
        i = int(round((b - t0) / P)) + self._lo
        if self._lo < i < self._hi - 1 and self._seq[i + 1] - self._seq[i - 1] == 2:
            best = min((i - 1, i, i + 1), key=lambda j: abs(b - self._t[j]))
            return int(self._seq[best]), float(self._t[best])
        s, res, _ = self.nearest(np.array([b]))
        return int(s[0]), b - float(res[0])

    def nearest(self, b: np.ndarray):
        """Nearest strobe to board times b (µs rel): (seq (N,), residual b − t (N,), reported (N,))."""
        t = self.t
        j = np.searchsorted(t, b)
        j = np.clip(j, 1, len(t) - 1)
        left = np.abs(b - t[j - 1]) <= np.abs(t[j] - b)
        j = np.where(left, j - 1, j)
        return self.seq[j], b - t[j], self.reported[j]

    def seq_floor(self, b: np.ndarray) -> np.ndarray:
        """Sequence number of the last strobe at or before b (lattice-extrapolated past the ends)."""
        t, s = self.t, self.seq
        p = self.period_us
        j = np.searchsorted(t, b, side="right") - 1
        out = s[np.clip(j, 0, len(s) - 1)].copy()
        after = b > t[-1]
        out = np.where(after, s[-1] + np.floor((b - t[-1]) / p).astype(np.int64), out)
        before = j < 0
        out = np.where(before, s[0] + np.floor((b - t[0]) / p).astype(np.int64), out)
        return out

    def time_of(self, seqs: np.ndarray) -> np.ndarray:
        """Board time (µs rel) of strobe seqs; outside the table, extrapolated on the lattice."""
        s, t = self.seq, self.t
        p = self.period_us
        seqs = np.asarray(seqs, dtype=np.int64)
        j = np.clip(np.searchsorted(s, seqs), 0, len(s) - 1)
        hit = s[j] == seqs
        out = np.where(hit, t[j], t[j] + (seqs - s[j]) * p)
        return out
