"""Mock cameras: they expose on the mock board's strobe edges and deliver frames like a device.

A camera hears each strobe edge from the MockTriggerBoard (the TTL line), exposes
``trigger_delay_us`` later for ``exposure_us``, stamps the frame with its own drifting,
wrapping device clock and frame counter, and delivers it to the host after a transport
latency. Faults (drops, slips, free-running, extra delay, host stalls) are parameters, so the
SDK's sync and capture code can be shown to catch each one.
"""

from __future__ import annotations

import collections
import heapq
import logging
import random
import threading
import time
import zlib
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from host_sdk.cameras.base import CameraDisconnected, CameraError, CameraInfo  # the interface this mock stands behind
from sync.types import Frame

log = logging.getLogger(__name__)

# render(code_seq, exposure_start_ns, exposure_end_ns, period_ns, rng) -> (H, W) uint8,
# the window relative to the edge of strobe code_seq.
Renderer = Callable[[int, int, int, int, np.random.Generator], np.ndarray]


@dataclass
class CameraSim:
    """How one mock camera behaves. Times in µs unless named otherwise."""

    name: str
    trigger_delay_us: float = 20.0  # trigger edge to start of exposure, inside the sensor
    exposure_us: float = 500.0
    device_ppm: float = 0.0  # device clock rate error against the host
    device_offset_us: int = 0  # device clock reading at the rig's epoch
    device_bits: int = 32  # device timestamps wrap at 2**bits µs
    ts_jitter_us: float = 1.0  # device timestamp noise (uniform ±)
    latency_ms: float = 2.0  # exposure end to arrival at the host
    latency_jitter_ms: float = 1.0  # uniform [0, jitter] on top
    drop_rate: float = 0.0  # fraction of frames lost before the host
    slip_frames: int = 0  # the frame counter jumps by this much ...
    slip_after: int = 100  # ... after this many frames
    freerun_hz: float | None = None  # ignore the trigger and run on an own timer
    width: int = 160
    height: int = 24
    seed: int = 0
    stalls: list[tuple[int, int, float]] = field(default_factory=list)  # (host_ns from, to, extra ms)


class FrameScheduler:
    """One thread that hands every mock camera's frames to the host when they are due.

    One for a whole rig, rather than one per camera: at 8 cameras x 240 Hz the wake-ups of
    many threads, not the rendering, were what made frames late.
    """

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._heap: list[tuple[int, int, "MockCamera", tuple]] = []
        self._order = 0
        self._closed = False
        self._thread = threading.Thread(target=self._loop, name="mock camera frames", daemon=True)
        self._thread.start()

    def push(self, deliver_ns: int, camera: "MockCamera", exposure: tuple) -> None:
        with self._cond:
            heapq.heappush(self._heap, (deliver_ns, self._order, camera, exposure))
            self._order += 1
            if self._heap[0][1] == self._order - 1:
                self._cond.notify()  # a new earliest frame: re-arm the wait

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify()

    def _loop(self) -> None:
        while True:
            with self._cond:
                while not self._closed and (not self._heap or self._heap[0][0] > time.monotonic_ns()):
                    wait = (self._heap[0][0] - time.monotonic_ns()) / 1e9 if self._heap else None
                    self._cond.wait(wait if wait is None else max(wait, 0.0))
                if self._closed:
                    return
                now = time.monotonic_ns()
                due = []
                while self._heap and self._heap[0][0] <= now:
                    due.append(heapq.heappop(self._heap))
            for deliver_ns, _, camera, exposure in due:
                camera._deliver(exposure, deliver_ns)


class MockCamera:
    """A camera of the simulated rig, implementing host_sdk.cameras.Camera."""

    def __init__(self, sim: CameraSim, board, period_ns: Callable[[], int], render: Renderer | None = None,
                 epoch_host_ns: int | None = None, max_buffer: int = 4096,
                 scheduler: FrameScheduler | None = None):
        self.sim = sim
        self.board = board
        self.info = CameraInfo(sim.name, f"sim://{sim.name}", sim.width, sim.height,
                               # Wired and configured for the trigger; free-running is a fault
                               # that sync-test must find, not a declared mode.
                               hardware_sync=True, model="mocap-rig mock camera", board_id=board.board_id)
        self._period_ns = period_ns
        self.render = render  # what draws its images (the rig reads a scene renderer's truth through it)
        self._epoch = epoch_host_ns if epoch_host_ns is not None else time.monotonic_ns()
        self._rng = random.Random(f"camera-{sim.name}-{sim.seed}")
        # crc32, not hash(): str hashes differ between processes, seeded noise must not
        self._np_rng = np.random.default_rng(zlib.crc32(f"{sim.name}-{sim.seed}".encode()))
        self._lock = threading.Condition()
        self._own_scheduler = scheduler is None
        self._scheduler = scheduler or FrameScheduler()
        self._out: collections.deque[Frame] = collections.deque()
        self._max_buffer = max_buffer
        self._count = 0  # exposures so far: the frame counter before slips
        self._running = False
        self._closed = False
        self._last_edge: tuple[int, int] | None = None  # (k, edge board ns), for free-run renders
        self.delivered = 0
        self.dropped = 0
        self.overflowed = 0
        self.exposures: list[tuple[int, int]] = []  # ground truth: (frame seq, strobe k or -1)
        board.add_strobe_listener(self._on_edge)
        self._freerun: threading.Thread | None = None

    # ------------------------------------------------------------ Camera interface

    def configure(self, *, exposure_us: float | None = None, gain: float | None = None,
                  external_trigger: bool = True) -> None:
        if exposure_us is not None:
            if not 1 <= exposure_us <= 1e6:
                raise CameraError(f"{self.info.url}: exposure {exposure_us} µs is outside 1..1e6 µs; give an exposure in that range")
            self.sim.exposure_us = exposure_us

    def start(self) -> None:
        with self._lock:
            self._running = True
        if self.sim.freerun_hz and self._freerun is None:
            self._freerun = threading.Thread(target=self._freerun_loop, name=f"free-run {self.sim.name}", daemon=True)
            self._freerun.start()

    def stop(self) -> None:
        with self._lock:
            self._running = False

    def read(self, timeout: float) -> Frame | None:
        deadline = time.monotonic() + timeout
        with self._lock:
            while not self._out:
                if self._closed:
                    raise CameraDisconnected(f"{self.info.url} is closed")
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return None
                self._lock.wait(remaining)
            return self._out.popleft()

    def close(self) -> None:
        with self._lock:
            self._closed = True
            self._running = False
            self._lock.notify_all()
        if self._own_scheduler:
            self._scheduler.close()

    # ------------------------------------------------------------ exposure

    def _on_edge(self, k: int, edge_board_ns: int) -> None:
        """The strobe line rose (called on the board's thread: keep it quick)."""
        self._last_edge = (k, edge_board_ns)
        if self.sim.freerun_hz:
            return
        delay_ns = round(self.sim.trigger_delay_us * 1000)
        self._expose(self.board.clock.host_ns_at_board_ns(edge_board_ns + delay_ns), k, delay_ns)

    def _freerun_loop(self) -> None:
        period = 1e9 / self.sim.freerun_hz
        t = time.monotonic_ns() + self._rng.randrange(int(period))
        while not self._closed:
            time.sleep(max(0.0, (t - time.monotonic_ns()) / 1e9))
            edge = self._last_edge
            if edge is not None:
                k, edge_ns = edge
                start_board_ns = self.board.clock.board_ns_at(t)
                pn = self._period_ns()
                k += (start_board_ns - edge_ns) // pn
                self._expose(t, -1, (start_board_ns - edge_ns) % pn, code_k=k)
            t += int(period)

    def _expose(self, host_ns: int, k: int, delay_ns: int, code_k: int | None = None) -> None:
        """An exposure started at host_ns; k is the strobe that caused it (-1: none)."""
        sim = self.sim
        with self._lock:
            if not self._running or self._closed:
                return
            seq = self._count + (sim.slip_frames if self._count >= sim.slip_after else 0)
            self._count += 1
            self.exposures.append((seq, k))
            if sim.drop_rate and self._rng.random() < sim.drop_rate:
                self.dropped += 1
                return
            elapsed_us = (host_ns - self._epoch) / 1e3
            t_dev = sim.device_offset_us + elapsed_us * (1 + sim.device_ppm * 1e-6)
            t_dev += self._rng.uniform(-sim.ts_jitter_us, sim.ts_jitter_us)
            t_dev_raw = int(round(t_dev)) % (1 << sim.device_bits)
            end_ns = host_ns + round(sim.exposure_us * 1000)
            deliver = end_ns + round((sim.latency_ms + self._rng.uniform(0, sim.latency_jitter_ms)) * 1e6)
            for t0, t1, extra_ms in sim.stalls:
                if t0 <= deliver < t1:
                    deliver += round(extra_ms * 1e6)
            exposure = (seq, t_dev_raw, k if code_k is None else code_k, delay_ns)
        self._scheduler.push(deliver, self, exposure)

    def _deliver(self, exposure: tuple, arrival_ns: int) -> None:
        """The frame reaches the host (called on the scheduler's thread).

        Its host timestamp is the modelled arrival (exposure end + latency + faults), not the
        moment this thread got round to it: the simulator's own scheduling delays on a
        loaded machine are not the camera's latency and must not show as such.
        """
        if self._closed:
            return
        seq, t_dev, code_k, delay_ns = exposure
        image = None
        if self.render is not None:
            image = self.render(code_k, delay_ns, delay_ns + round(self.sim.exposure_us * 1000),
                                 self._period_ns(), self._np_rng)
        frame = Frame(self.sim.name, seq, t_dev, arrival_ns, image)
        with self._lock:
            if len(self._out) >= self._max_buffer:
                self.overflowed += 1  # the host is not reading: the device drops, as a USB camera does
            else:
                self._out.append(frame)
                self.delivered += 1
            self._lock.notify_all()
