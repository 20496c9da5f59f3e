"""The emulated trigger board: how fast it runs against a real RP2040, and how the firmware's
strobe timestamps sit against the edges on its pins.

The peer is the physical board, which runs one second of board time per second: the ratio is
board seconds per wall-clock second of the emulator (hw_mocks/emulator) running the committed
image, idle, strobing 1 line, strobing 8 lines, and 6 lines with the LED timecode panel. For
the 8-line run at 1 kHz and a 1-line run at 480 Hz (whose 2083.336 µs period puts the edges at
every phase of the µs timer) the timestamps the firmware reported are held against the
emulated pins' edges: the physical limit is the timer's 1 µs resolution (firmware/pio.py
latches it by DMA at each edge).

    python benchmarks/bench_emulator.py          # needs Node and `npm ci --prefix hw_mocks/emulator`
"""

from __future__ import annotations

import time

import numpy as np

from host_sdk.board import TriggerBoard
from host_sdk.board.transports import SerialTransport
from hw_mocks.emulated_board import STROBE_BASE_PIN, SYNC_PIN, SYS_HZ, EmulatedBoard


def board_us(board: TriggerBoard) -> int:
    return board.ping().board_rx_us


def run(emu: EmulatedBoard, board: TriggerBoard, label: str, **cfg) -> np.ndarray | None:
    """One run; prints board time per wall second. Returns the strobes' times (µs) or None."""
    t0, b0 = time.monotonic(), board_us(board)
    strobes = None
    if cfg:
        board.configure(**cfg)
        board.start()
        strobes = np.array([s.t_board_us for s in board.strobes(timeout=60.0)], dtype=float)
    else:
        time.sleep(5.0)
    wall, board_s = time.monotonic() - t0, (board_us(board) - b0) / 1e6
    print(f"{label:34s} {board_s:7.3f} board s in {wall:6.1f} s: {board_s / wall:6.3f} x a real board")
    return strobes


def stamp_lag(emu: EmulatedBoard, t: np.ndarray, label: str) -> np.ndarray:
    """Prints how the latest run's timestamps t (µs) sit against CH0's edges; returns the edges' cycles."""
    edges = emu.edges()
    rise = edges.rising(STROBE_BASE_PIN)
    rise = rise[rise >= edges.rising(SYNC_PIN)[-1]]
    lag = t - rise * 1e6 / SYS_HZ
    print(f"timestamp - edge ({label:14s}) min {lag.min():+.3f} µs, median {np.median(lag):+.3f} µs, "
          f"max {lag.max():+.3f} µs, worst |{np.abs(lag).max():.3f}| µs (limit: the timer's 1 µs)")
    return rise


def main() -> None:
    with EmulatedBoard() as emu:
        with TriggerBoard(SerialTransport(emu.wait_serving()), timeout=30.0) as board:
            run(emu, board, "idle (firmware main loop)")
            run(emu, board, "1 line, 1000 strobes at 1 kHz", rate_hz=1000, count=1000, channels=[0])
            t = run(emu, board, "8 lines, 1000 strobes at 1 kHz", rate_hz=1000, count=1000)
            rise = stamp_lag(emu, t, "8 lines, 1 kHz")
            period_cycles = set(np.diff(rise).tolist())
            print(f"edge period (cycles)               {sorted(period_cycles)} (plan 125000)")
            t = run(emu, board, "1 line, 500 strobes at 480 Hz", rate_hz=480, count=500, channels=[0])
            stamp_lag(emu, t, "1 line, 480 Hz")
            run(emu, board, "6 lines + timecode, 100 at 500 Hz", rate_hz=500, count=100, channels=range(6),
                timecode=True)


if __name__ == "__main__":
    main()
