"""sync.ring.Ring holds what a deque(maxlen) of the same rows would, as one contiguous array."""

import collections

import numpy as np
import pytest

from sync.ring import Ring


@pytest.mark.parametrize("cap", [1, 2, 5, 64])
def test_ring_equals_a_bounded_deque(cap):
    rng = np.random.default_rng(cap)
    ring, dq = Ring(cap, 2), collections.deque(maxlen=cap)
    for _ in range(3000):
        u = rng.random()
        if u < 0.01:
            ring.clear()
            dq.clear()
        elif u < 0.06:
            rows = rng.normal(size=(int(rng.integers(0, 3 * cap + 2)), 2))
            ring.extend(rows)
            dq.extend(map(tuple, rows))
        else:
            row = tuple(rng.normal(size=2))
            ring.append(*row)
            dq.append(row)
        assert len(ring) == len(dq)
        assert np.array_equal(ring.view(), np.array(dq).reshape(-1, 2))


def test_ring_keeps_int64_exactly():
    ring = Ring(3, 1, np.int64)
    for v in (2**62 + 1, 2**62 + 2, 2**62 + 3, 2**62 + 4):
        ring.append(v)
    assert ring.view()[:, 0].tolist() == [2**62 + 2, 2**62 + 3, 2**62 + 4]
