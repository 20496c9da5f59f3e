"""The knobs shared by the camera clock fit and by batch and online association."""

from __future__ import annotations

from dataclasses import dataclass

from .errors import SyncError

__all__ = ["SyncParams", "MIN_LOCK_FRAMES"]

MIN_LOCK_FRAMES = 8  # frames (so strobes) a camera's lock needs: fewer fix no period and phase


@dataclass(frozen=True)
class SyncParams:
    """Knobs shared by the camera clock fit, batch and online association.

    device_bits, seq_bits: wrap width of the device timestamp and frame counter
        (None: already unwrapped).
    device_ticks_per_us: device timestamp units per µs.
    match_tol_us: a frame matches a strobe within this (default min(P/8, 500 µs)).
    max_rate_ppm: largest device-vs-board rate difference accepted for a lock (the rate itself is
        estimated from the frames): a board up to ±1000 ppm off the host and a camera up
        to ±500 ppm off either; beyond it the camera's clock is named as off the board's.
    min_latency_us: smallest possible exposure→host latency of a camera (the
        anchor assumes the true floor is below this plus one strobe period).
    counter_offset: if the rig guarantees it (cameras armed before START, counters
        from 0), the camera counter − strobe seq at a lock; anchors by the counter
        instead of by the latency floor (still checked against causality).
    causal_slack_us: a frame mapped to a strobe later than its host arrival −
        min_latency_us + this is impossible (a corrupt stamp) and stays unmatched.
    late_us: a frame whose host arrival is later than this after its strobe is LATE.
    acquire_frames, acquire_window_s: acquisition block: that many frames, or the
        frames arriving within that window of the block's first.
    min_lock_fraction: fraction of a block that must sit on the lattice.
    lost_after: consecutive unmatched frames that end a lock.
    fit_window: matched frames in the tracking fit (a pair enters it only within
        min(match_tol/4, 100 µs) of the prediction and not LATE, which keeps
        corrupt stamps out); block: batch tracking step.
    slip_confirm: frames a new counter offset must hold to count as a slip.
    anchor_margin_us: causality slack at which anchor confidence reaches 1
        (default min(P/4, 1000 µs)).
    free_run_ppm: arrival-vs-lattice rate difference that marks a free-running camera.
    free_run_min_span_s: shortest locked span on which that check is made.
    clock_jump_s: a device stamp jumping this far against the host arrivals (a
        camera reboot) starts a new device clock epoch, locked afresh.
    reorder_us: online: how far out of arrival order input may come.
    strobe_memory_s: online: how long strobes are kept for late frames.
    max_fill: largest gap in strobe sequence numbers filled by interpolation.
    """

    device_bits: int | None = 32
    seq_bits: int | None = 32
    device_ticks_per_us: float = 1.0
    match_tol_us: float | None = None
    max_rate_ppm: float = 1500.0
    min_latency_us: float = 0.0
    counter_offset: int | None = None
    causal_slack_us: float = 500.0
    late_us: float = 50_000.0
    acquire_frames: int = 64
    acquire_window_s: float = 2.0
    min_lock_fraction: float = 0.8
    lost_after: int = 16
    fit_window: int = 2048
    block: int = 256
    slip_confirm: int = 3
    anchor_margin_us: float | None = None
    free_run_ppm: float = 20.0
    free_run_min_span_s: float = 10.0
    clock_jump_s: float = 5.0
    reorder_us: float = 50_000.0
    strobe_memory_s: float = 10.0
    max_fill: int = 10_000

    def tol_us(self, period_us: float) -> float:
        return float(self.match_tol_us) if self.match_tol_us is not None else min(period_us / 8, 500.0)

    def gate_us(self, period_us: float) -> float:
        """Largest prediction residual of a pair admitted to the tracking fit."""
        return min(self.tol_us(period_us) / 4, 100.0)

    def margin_us(self, period_us: float) -> float:
        return float(self.anchor_margin_us) if self.anchor_margin_us is not None else min(period_us / 4, 1000.0)

    def check(self) -> "SyncParams":
        if self.acquire_frames < MIN_LOCK_FRAMES:
            raise SyncError("acquire_frames=%d is below %d; a lock needs at least %d frames"
                            % (self.acquire_frames, MIN_LOCK_FRAMES, MIN_LOCK_FRAMES))
        if not 0 < self.min_lock_fraction <= 1:
            raise SyncError("min_lock_fraction=%r must be in (0, 1]" % self.min_lock_fraction)
        if self.slip_confirm < 1 or self.lost_after < 1:
            raise SyncError("slip_confirm and lost_after must be at least 1")
        return self
