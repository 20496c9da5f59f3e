"""Fault injection for the mock trigger board: a damaged board->host stream, unplug, reboot.

The board->host stream is 0x00-delimited COBS frames, so ``filter`` splits on 0x00 to act on
whole frames. Every random choice comes from one seeded ``random.Random``.
"""

from __future__ import annotations

import logging
import random
import threading
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # pragma: no cover
    from hw_mocks.board import MockTriggerBoard

log = logging.getLogger(__name__)


def device_ppm_against_board(board_ppm: float, ppm: float) -> float:
    """A camera's device rate against the host (what CameraSim.device_ppm holds) such that its
    clock runs ``ppm`` against a board running ``board_ppm`` against the host."""
    return ((1 + ppm * 1e-6) * (1 + board_ppm * 1e-6) - 1) * 1e6


class Faults:
    """What can go wrong between the board and the host; ``board.faults``.

    ``corrupt_rate`` and ``drop_rate`` are fractions of board->host frames (0..1) that get
    one byte changed or vanish whole. Counters: ``frames_seen``, ``frames_dropped``,
    ``frames_corrupted``, ``garbage_bytes``.
    """

    def __init__(self, board: MockTriggerBoard, rng: random.Random) -> None:
        self._board = board
        self._rng = rng
        self._lock = threading.Lock()
        self.corrupt_rate = 0.0
        self.drop_rate = 0.0
        self.frames_seen = 0
        self.frames_dropped = 0
        self.frames_corrupted = 0
        self.garbage_bytes = 0
        self._garbage: list[tuple[bytes, bool | None]] = []
        self._carry = bytearray()  # an incomplete frame from the previous filter call

    # ------------------------------------------------------------ public faults

    def garbage(self, nbytes: int, mid_frame: bool | None = None) -> None:
        """Inject nbytes of random bytes (0x00 included) into the board->host stream now.

        mid_frame=False puts them between frames, True inside the next frame the board sends
        (held until there is one), None (default) at a random point of the outgoing stream.
        Whatever frame the garbage touches or precedes without a 0x00 is normally lost.
        """
        if nbytes < 0:
            raise ValueError(f"garbage needs nbytes >= 0, got {nbytes}")
        with self._lock:
            self._garbage.append((self._rng.randbytes(nbytes), mid_frame))
        self._board._wake()

    def disconnect(self) -> None:
        """Unplug: a pty's master closes (the host's read fails); USB calls raise ENODEV."""
        self._board._disconnect()

    def reboot(self, announce: bool = True) -> None:
        """Power-cycle the board's core: config, counters and any run are lost, strobing
        stops; the links stay up. The fresh firmware announces itself with an unsolicited
        INFO (req 0), as after a real boot, unless announce=False."""
        self._board._reboot(announce)

    # ------------------------------------------------------------ the serving thread's hook

    def filter(self, data: bytes) -> bytes:
        """Board->host bytes -> what reaches the host. Called by the serving thread only."""
        with self._lock:
            garbage, self._garbage = self._garbage, []
            corrupt, drop = self.corrupt_rate, self.drop_rate
        if not (garbage or corrupt or drop or self._carry):
            if data:
                self.frames_seen += data.count(0)
            return data
        buf = self._carry + data
        cut = buf.rfind(0) + 1
        self._carry = bytearray(buf[cut:])
        frames = bytes(buf[:cut]).split(b"\x00")[:-1]
        out: list[bytes] = []
        for frame in frames:
            self.frames_seen += 1
            r = self._rng.random()
            if r < drop:
                self.frames_dropped += 1
                continue
            if frame and self._rng.random() < corrupt:
                frame = self._corrupt(frame)
            out.append(frame + b"\x00")
        held: list[tuple[bytes, bool | None]] = []
        for junk, mid in garbage:
            self.garbage_bytes += len(junk)
            if mid is None:
                # A random cut point in the outgoing stream: between or inside frames.
                stream = b"".join(out)
                pos = self._rng.randint(0, len(stream))
                out = [stream[:pos], junk, stream[pos:]]
            elif mid is False:
                out.insert(0, junk)
            else:
                i = next((k for k, f in enumerate(out) if len(f) > 2), None)
                if i is None:
                    held.append((junk, mid))  # no frame yet: wait for the next one
                    self.garbage_bytes -= len(junk)
                    continue
                f = out[i]
                pos = self._rng.randint(1, len(f) - 2)
                out[i] = f[:pos] + junk + f[pos:]
        if held:
            with self._lock:
                self._garbage[:0] = held
        if garbage:
            log.debug("injected %d garbage bytes", sum(len(j) for j, _ in garbage))
        return b"".join(out)

    def _corrupt(self, frame: bytes) -> bytes:
        """Change one byte to another non-zero value, so the frame stays one frame."""
        self.frames_corrupted += 1
        pos = self._rng.randrange(len(frame))
        new = self._rng.randint(1, 254)
        if new >= frame[pos]:
            new += 1  # any non-zero value but the old one
        return frame[:pos] + bytes([new]) + frame[pos + 1:]

    def reset_stream(self) -> None:
        """Forget a partial frame (a link was replaced)."""
        self._carry = bytearray()
