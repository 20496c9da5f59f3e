"""The mock board's strobe hardware: exact edge times and a seeded interrupt latency."""

from __future__ import annotations

import random
from typing import Callable

from firmware_proto import protocol as P


class StrobeGen:
    """The simulated strobe hardware: edge k at start_ns + k * period_ns, exactly in ns.

    The core hears of edge k at floor(t_k_ns / 1000) + latency µs, the latency drawn uniform
    in whole µs from [0, jitter_us] (the timestamping interrupt's jitter).
    """

    def __init__(self, jitter_us: float, rng: random.Random) -> None:
        self.jitter_us = int(jitter_us)
        self.rng = rng
        self.running = False
        self.start_ns = self.period_ns = self.k = 0
        self.limit: int | None = None
        self.next_us = 0  # report time of edge k

    def start(self, config: dict, start_ns: int) -> None:
        self.running = True
        self.start_ns, self.period_ns, self.k = start_ns, config["period_ns"], 0
        self.limit = config["count"] if config["mode"] == P.MODE_COUNT else None
        self._plan()

    def stop(self) -> None:
        self.running = False

    def _plan(self) -> None:
        edge_us = self.edge_ns(self.k) // 1000
        self.next_us = edge_us + (self.rng.randint(0, self.jitter_us) if self.jitter_us > 0 else 0)

    def edge_ns(self, k: int) -> int:
        return self.start_ns + k * self.period_ns

    def fire_due(self, now_us: int, strobe: Callable[[int], None],
                 listeners: list[Callable[[int, int], None]]) -> None:
        """Report every strobe whose timestamp is at or before now_us, in order."""
        while self.running and self.next_us <= now_us:
            strobe(self.next_us)
            for fn in listeners:
                fn(self.k, self.edge_ns(self.k))
            self.k += 1
            if self.limit is not None and self.k >= self.limit:
                self.running = False  # the PIO program was loaded for exactly count pulses
            else:
                self._plan()
