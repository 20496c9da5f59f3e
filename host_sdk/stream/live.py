"""The skeleton in the live stream: each frameset's labelled markers solved to segment poses
beside the capture, without ever holding it up.

    skel = LiveSkeleton("plug-in-gait-39", subject.skeleton, subject.markerset, to_skeleton)
    pub = SkeletonPublisher(server, skel, rate_hz=120)
    for fs in capture.framesets():
        pub.put(StreamFrame(...), fs.markers)      # returns at once
    pub.close()                                    # every frame put is published, in order

The solve is the animation layer's (``SkeletonSolver``), each frame warm-started from the one
before. It runs in a process of its own: it is Python-heavy (scipy's least squares over small
arrays), and inside the capture's process it would share one interpreter lock with the capture,
the reconstruction and a simulated rig's renderers (measured 40x slower there than alone). The
publisher's thread takes frames in order; one that waited longer than ``max_lag_s`` (the solver
fell behind the rate) goes out with the latest solved skeleton instead of its own solve, so
frames keep flowing at the rate and the stream carries the newest pose it has.
"""

from __future__ import annotations

import collections
import logging
import multiprocessing
import signal
import threading
import time
from dataclasses import replace

import numpy as np
from threadpoolctl import threadpool_limits

from host_sdk.animation.solve import SkeletonSolver
from host_sdk.markers import Markers3D

from .packets import StreamFrame
from .skeleton import SegmentPoses, SkeletonDef

__all__ = ["LiveSkeleton", "SkeletonPublisher", "SolverProcess", "LIVE_MAX_NFEV"]

log = logging.getLogger(__name__)

# Solver evaluations per frame, warm-started. On reconstructed markers (4 simulated cameras at
# 60 Hz) 5 gave the actor's joints within 2.7 mm median against 2.7 mm for the offline solve's
# 30, at a third of the time: the last evaluations polish what noise and mislabels decide.
LIVE_MAX_NFEV = 5


class LiveSkeleton:
    """One subject's skeleton, solved frame by frame. skeleton, markerset: host_sdk.animation's
    Skeleton and solve MarkerSet; to_skeleton: the world -> skeleton axes turn (None: the same).
    max_nfev: solver evaluations per frame. Called, it solves in this process (the offline replay
    of a live run); the publisher solves the same chain in a solver process (``start_process``)."""

    def __init__(self, name: str, skeleton, markerset, to_skeleton: np.ndarray | None = None,
                 max_nfev: int = LIVE_MAX_NFEV):
        self.args = (skeleton, markerset, to_skeleton, max_nfev)
        self.solver = SkeletonSolver(skeleton, markerset, to_skeleton, max_nfev=max_nfev)
        self.definition = SkeletonDef.from_subject(name, skeleton, markerset, to_skeleton)

    def observations(self, markers: Markers3D) -> np.ndarray:
        """A one-frame Markers3D holding the marker set's labels -> (M, 3) m in the skeleton's axes."""
        return self.solver.observations(markers)[0]

    def __call__(self, markers: Markers3D) -> SegmentPoses | None:
        """A one-frame Markers3D -> its segment poses in the world, or None while no frame has
        shown 3 of the markers (a frame that shows fewer keeps the pose)."""
        pose = _step(self.solver, self.observations(markers))
        return None if pose is None else self.definition.poses(*pose)

    def start_process(self) -> "SolverProcess":
        return SolverProcess(*self.args)


def _step(solver: SkeletonSolver, obs: np.ndarray):
    x, _ = solver.step(obs)
    return None if solver.x is None else solver.pose(x)


def _solver_main(conn, skeleton, markerset, to_skeleton, max_nfev) -> None:  # pragma: no cover - the solver process
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the capture's to handle; it ends us by closing the pipe
    solver = SkeletonSolver(skeleton, markerset, to_skeleton, max_nfev=max_nfev)
    with threadpool_limits(limits=1, user_api="blas"):  # small matrices: threaded BLAS only spins on them
        conn.send("ready")
        while True:
            try:
                obs = conn.recv()
            except (EOFError, OSError):
                return
            t0 = time.perf_counter()
            pose = _step(solver, obs)
            conn.send((pose, time.perf_counter() - t0))


class SolverProcess:
    """A SkeletonSolver in a process of its own, fed one frame's observations at a time."""

    def __init__(self, skeleton, markerset, to_skeleton: np.ndarray | None, max_nfev: int = LIVE_MAX_NFEV,
                 start_timeout_s: float = 60.0):
        ctx = multiprocessing.get_context("spawn")  # never fork a process that runs threads
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_solver_main, args=(child, skeleton, markerset, to_skeleton, max_nfev),
                                 name="rt-skeleton-solver", daemon=True)
        self._proc.start()
        child.close()
        if not self._conn.poll(start_timeout_s):
            self.close()
            raise RuntimeError(f"the skeleton solver process did not start within {start_timeout_s:g} s")
        self._conn.recv()

    def step(self, obs: np.ndarray):
        """(M, 3) m observations -> ((positions (J, 3), rotations (J, 3, 3)) or None, solve time s in the process)."""
        self._conn.send(np.asarray(obs, float))
        return self._conn.recv()

    def close(self) -> None:
        self._conn.close()
        self._proc.join(5.0)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(1.0)


class SkeletonPublisher:
    """Frames in from the capture's thread, out to server in order from a thread of its own, each
    carrying its skeleton. rate_hz: the strobe rate (the figures' budget); max_lag_s: how long a
    frame may have waited before it is sent with the latest solved skeleton rather than solved."""

    def __init__(self, server, skeleton: LiveSkeleton, rate_hz: float, max_lag_s: float = 0.1):
        self.server = server
        self.skeleton = skeleton
        self.rate_hz = float(rate_hz)
        self.max_lag_s = float(max_lag_s)
        self._queue: collections.deque = collections.deque()
        self._cond = threading.Condition()
        self._closing = False
        self._latest: SegmentPoses | None = None
        self.solved = 0
        self.carried_frames: list[int] = []  # frames sent with an earlier frame's skeleton
        self.failed = 0  # solves that raised: after one, no more are tried
        self._solve_s: list[float] = []
        self._proc = skeleton.start_process()
        self._thread = threading.Thread(target=self._run, name="rt-skeleton", daemon=True)
        self._thread.start()

    def put(self, frame: StreamFrame, markers: Markers3D | None) -> None:
        """Queue one frame (markers: its Markers3D, None when reconstruction gave none). Never blocks."""
        with self._cond:
            self._queue.append((frame, markers, time.monotonic()))
            self._cond.notify()

    def close(self) -> None:
        """Publish every frame put so far, then stop the thread and the solver process."""
        with self._cond:
            self._closing = True
            self._cond.notify()
        self._thread.join()
        self._proc.close()

    def _run(self) -> None:
        while True:
            with self._cond:
                while not self._queue and not self._closing:
                    self._cond.wait()
                if not self._queue:
                    return
                frame, markers, t_put = self._queue.popleft()
            if markers is not None and not self.failed and time.monotonic() - t_put <= self.max_lag_s:
                self._solve(frame.frame, markers)
            else:
                self.carried_frames.append(frame.frame)
            self.server.publish(replace(frame, skeletons=((self.skeleton.definition, self._latest),)))

    def _solve(self, seq: int, markers: Markers3D) -> None:
        try:
            pose, solve_s = self._proc.step(self.skeleton.observations(markers))
            poses = None if pose is None else self.skeleton.definition.poses(*pose)
        except Exception:  # a solver bug must not end the stream: frames carry the last pose from here on
            self.failed += 1
            log.exception("skeleton solve failed on strobe %d; the stream carries the last solved pose from here on",
                          seq)
            self.carried_frames.append(seq)
            return
        self._solve_s.append(solve_s)
        self.solved += 1
        if poses is not None:
            self._latest = poses

    def stats(self) -> dict:
        """solved and carried frame counts, the carried frames, solve time (ms) against the strobe period."""
        t = 1e3 * np.array(self._solve_s) if self._solve_s else np.full(1, np.nan)
        return {"solved": self.solved, "carried": len(self.carried_frames), "carried_frames": list(self.carried_frames),
                "failed": self.failed, "solve_ms_median": round(float(np.median(t)), 3),
                "solve_ms_p95": round(float(np.percentile(t, 95)), 3), "solve_ms_max": round(float(np.max(t)), 3),
                "period_ms": round(1e3 / self.rate_hz, 3)}
