"""Checking every candidate record in a damaged stretch at once, in time linear in its bytes.

A record stream's resync looks for the first offset that holds a whole record with a valid
CRC-32. Checking each candidate offset with zlib costs its payload's length, so crafted bytes
(a plausible header at every offset) make a scan quadratic. CRC-32 is linear over GF(2), which
turns each check into one comparison of two per-byte values:

    R(i)   the raw CRC register after bytes [0, i) (from 0), R(i+1) = S(R(i)) ^ T[b_i]
    H(i) = S^-i R(i)                       (position-normalised: H(i+1) = H(i) ^ S^-(i+1) T[b_i])
    the bytes [a, e) with their CRC appended are a valid record  <=>
        the register over them from ~0 ends at the CRC-32 residue Z    <=>
        H(e) ^ S^-e Z == H(a) ^ S^-a ~0

so with Hz(i) = H(i) ^ S^-i Z and Hi(i) = H(i) ^ S^-i ~0 a record spanning [a, e) is valid iff
Hz(e) == Hi(a), exactly (an equality of 32-bit values, as the CRC check itself). HashWindow
computes both for every position of a stretch with numpy in a few dozen operations per byte.

A linear map on 32-bit vectors is kept as four 256-entry tables, one per input byte.
"""

from __future__ import annotations

import functools

import numpy as np

__all__ = ["HashWindow", "WINDOW"]

WINDOW = 1 << 16  # bytes per step: the per-position tables below cost 136 bytes per position
_POLY = 0xEDB88320  # zlib's CRC-32, reflected
_RESIDUE = 0xDEBB20E3  # the raw register after a message followed by its own CRC-32 (0x2144DF1C inverted)
_INIT = 0xFFFFFFFF


def _table() -> np.ndarray:
    t = np.arange(256, dtype=np.uint32)
    for _ in range(8):
        t = np.where(t & 1, (t >> 1) ^ np.uint32(_POLY), t >> 1).astype(np.uint32)
    return t


_T = _table()
_INV_TOP = np.empty(256, np.intp)
_INV_TOP[_T >> 24] = np.arange(256)  # CRC-32's table has distinct top bytes: S is invertible


def _s_inv(r: np.ndarray) -> np.ndarray:
    """S^-1, where S(r) = (r >> 8) ^ T[r & 0xFF] is one byte step of the register (no input)."""
    i = _INV_TOP[r >> 24]
    return (((r ^ _T[i]) << 8) | i.astype(np.uint32)).astype(np.uint32)


_BASIS = (np.arange(256, dtype=np.uint32)[None, :] << (8 * np.arange(4, dtype=np.uint32))[:, None]).astype(np.uint32)


def _apply(m: np.ndarray, v: np.ndarray) -> np.ndarray:
    """The linear map m ((4, 256) tables) applied to every uint32 of v."""
    return m[0][v & 0xFF] ^ m[1][(v >> 8) & 0xFF] ^ m[2][(v >> 16) & 0xFF] ^ m[3][v >> 24]


def _compose(m: np.ndarray, n: np.ndarray) -> np.ndarray:
    """The tables of m after n."""
    return _apply(m, n)


@functools.lru_cache(maxsize=None)
def _s_inv_pow2(k: int) -> np.ndarray:
    """Tables of S^-(2^k)."""
    if k == 0:
        return _s_inv(_BASIS)
    half = _s_inv_pow2(k - 1)
    return _compose(half, half)


def _s_inv_pow(n: int) -> np.ndarray:
    """Tables of S^-n, n >= 0."""
    m = _BASIS.copy()
    k = 0
    while n:
        if n & 1:
            m = _compose(_s_inv_pow2(k), m)
        n >>= 1
        k += 1
    return m


def _powers(x: np.ndarray, count: int, first: int) -> np.ndarray:
    """(count, *x.shape): S^-(first + t) x for t in [0, count), by doubling."""
    out = [_apply(_s_inv_pow(first), x)[None]]
    have = 1
    while have < count:
        out.append(_apply(_s_inv_pow(have), np.concatenate(out))[: count - have])
        have += len(out[-1])
    return np.concatenate(out)[:count]


@functools.lru_cache(maxsize=1)
def _sequences() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """LO, HI (WINDOW * 16,): S^-(t+1) T[x] and S^-(t+1) T[x << 4] at t * 16 + x (a byte's two
    nibbles); LZ, LI (WINDOW + 1,): S^-t Z, S^-t ~0."""
    lo = _powers(_T[np.arange(16)], WINDOW, 1).ravel()
    hi = _powers(_T[np.arange(16) << 4], WINDOW, 1).ravel()
    lz = _powers(np.array([_RESIDUE], np.uint32), WINDOW + 1, 0)[:, 0]
    li = _powers(np.array([_INIT], np.uint32), WINDOW + 1, 0)[:, 0]
    return lo, hi, lz, li


class HashWindow:
    """Hz and Hi of every position of a stream read on in steps of at most WINDOW bytes.

    Positions count from the first byte fed (0). After feed(b) covering positions [p, p + len(b)],
    hz[j] and hi[j] are Hz(p + j), Hi(p + j) for j in [0, len(b)].
    """

    def __init__(self) -> None:
        self.pos = 0                    # bytes fed so far
        self._h = np.uint32(0)          # H(pos)
        self.hz = np.empty(0, np.uint32)
        self.hi = np.empty(0, np.uint32)

    def feed(self, b: np.ndarray) -> None:
        """The next len(b) <= WINDOW bytes (uint8)."""
        lo, hi, lz, li = _sequences()
        n = len(b)
        at = np.arange(0, 16 * n, 16)
        acc = np.zeros(n + 1, np.uint32)  # acc[t] = XOR of S^-(u+1) T[b_u] for u < t, window-relative
        np.bitwise_xor.accumulate(lo[at + (b & 15)] ^ hi[at + (b >> 4)], out=acc[1:])
        g = _s_inv_pow(self.pos)          # the window's place in the stream: S^-pos
        self.hz = self._h ^ _apply(g, acc ^ lz[:n + 1])
        self.hi = self._h ^ _apply(g, acc ^ li[:n + 1])
        self._h = self._h ^ _apply(g, acc[n:])[0]
        self.pos += n
