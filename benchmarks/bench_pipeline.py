"""The live chain per frameset against the strobe period: detection, 2D tracks, correspondence,
triangulation, 3D tracks and labels on pre-rendered framesets of the simulated rig.

8 cameras x 1280x800 of the walking subject at 240 Hz (hw_mocks.scene_render), rendered ahead
so that only our work is timed. Each frameset goes through the tracked detector of every camera
(``RigDetector``; the cameras on a pool of as many threads as the machine has cores, as the grab
threads run it) and then ``Reconstructor`` on this thread, as ``Capture(detector=...,
reconstructor=...)`` does. Two passes over the framesets, each with fresh detectors:

- throughput: as in Capture, the next frameset's detection runs while this thread reconstructs
  the last one; the real-time factor is strobe period x framesets / wall time (>= 1 keeps up);
- latency: one frameset at a time, frameset -> labelled Markers3D, p50 / p99 (no queueing).

The peers are physical limits measured on the same threads the same way: the strobe period; the
floor of reading every pixel once (a memory-bandwidth bound: any detector that looks at every
pixel); and the floor of reading every row_step-th row (the decimated read the full-frame
candidate scan makes; windowed frames read less still). Each stage's share is its CPU time
(``time.thread_time``, summed over threads), so that the shares hold on a busy machine; the load
average is printed beside the figures, since wall-clock figures on a shared machine are bounded
by the CPU the machine gives.

    python benchmarks/bench_pipeline.py [--frames 480] [--rate 240] [--threads N]
"""

from __future__ import annotations

import argparse
import logging
import os
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np

import host_sdk.recon.correspondence as correspond_mod
import host_sdk.recon.reconstruct as reconstruct_mod
from host_sdk.recon import Reconstructor
from host_sdk.vision import BlobParams, RigDetector
from hw_mocks.scene import Scene
from hw_mocks.scene.layout import ring_layout
from hw_mocks.scene_render import render_take
from sync.types import Frame

STAGES = ("detection", "2D tracking", "correspondence", "triangulation", "3D tracking", "labels")


class Clock:
    """CPU seconds (this thread's) spent per stage, added up from wrapped calls (one += per call)."""

    def __init__(self):
        self.t = dict.fromkeys(STAGES, 0.0)

    def wrap(self, stage: str, fn):
        def timed(*a, **kw):
            t0 = time.thread_time()
            try:
                return fn(*a, **kw)
            finally:
                self.t[stage] += time.thread_time() - t0
        return timed


def load() -> str:
    return "load average %.2f %.2f %.2f" % os.getloadavg()


def floor_pass(frames, pool, read) -> tuple[float, np.ndarray]:
    """(wall s, per-frameset s (F,)) of read(image) on every frame, a frameset at a time on the pool."""
    per = []
    t_all = time.perf_counter()
    for fs in frames:
        t0 = time.perf_counter()
        list(pool.map(read, fs))
        per.append(time.perf_counter() - t0)
    return time.perf_counter() - t_all, np.array(per)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=480)
    ap.add_argument("--rate", type=float, default=240.0)
    ap.add_argument("--threads", type=int, default=os.cpu_count() or 2)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.ERROR)
    cams = ring_layout(8)
    t0 = time.perf_counter()
    times = np.arange(args.frames) / args.rate
    frames = [[Frame(c.name, k, int(round(t * 1e6)), 0, img) for c, img in zip(cams, images)]
              for k, (t, images, _) in enumerate(render_take(Scene.default(lframe=False), cams, times))]
    print(f"rendered {args.frames} framesets of 8 x 1280x800 in {time.perf_counter() - t0:.1f} s (not timed)")
    print(f"at start: {load()} on {os.cpu_count()} cores")

    names = [c.name for c in cams]
    pool = ThreadPoolExecutor(args.threads)
    make = lambda: (RigDetector(), Reconstructor(cams, "plug-in-gait-39", rate_hz=args.rate))  # noqa: E731

    def reconstruct(recon, fs, dets):
        return recon.to_markers(recon.step(detections=dict(zip(names, dets)), seq=fs[0].seq,
                                           t_s=fs[0].t_device_us * 1e-6))

    def one_at_a_time(frames_, detect, recon):
        latency, labelled = [], 0
        for fs in frames_:
            t_a = time.perf_counter()
            m = reconstruct(recon, fs, pool.map(detect, fs))
            latency.append(time.perf_counter() - t_a)
            labelled += int(m.visible().sum())
        return np.array(latency), labelled

    def pipelined(frames_, detect, recon):
        """Capture's overlap: frameset k + 1 is being detected while frameset k is reconstructed."""
        labelled = 0
        ahead = [pool.submit(detect, f) for f in frames_[0]]
        for k, fs in enumerate(frames_):
            dets = [f.result() for f in ahead]
            if k + 1 < len(frames_):
                ahead = [pool.submit(detect, f) for f in frames_[k + 1]]
            labelled += int(reconstruct(recon, fs, dets).visible().sum())
        return labelled

    # a first pass loads (or compiles) every kernel; the timed passes start from fresh state
    det, recon = make()
    one_at_a_time(frames[:30], det, recon)

    # the physical floors, on the same threads the same way: every pixel once (one vectorised max per
    # image), and every row_step-th row (the full-frame candidate scan's decimated read)
    step = BlobParams().row_step
    px = sum(f.image.size for f in frames[0])
    floors = {"every pixel": (floor_pass(frames, pool, lambda f: f.image.max()), px),
              f"every {step}rd row": (floor_pass(frames, pool, lambda f: f.image[::step].max()), px / step),
              "no pixel": (floor_pass(frames, pool, lambda f: None), 0)}  # handing 8 frames to the pool and back

    clock = Clock()

    def timed_detector():
        det = RigDetector()

        def detect(frame):
            t_a = time.thread_time()
            out = det(frame)
            cd = det.cameras[frame.camera]
            if not getattr(cd, "_timed", False):  # from its second frame on, its 2D tracker's steps are timed
                cd.tracker.step = clock.wrap("2D tracking", cd.tracker.step)
                cd._timed = True
            clock.t["detection"] += time.thread_time() - t_a
            return out
        return det, detect

    saved = correspond_mod.triangulate_many, reconstruct_mod.correspond
    correspond_mod.triangulate_many = clock.wrap("triangulation", saved[0])
    reconstruct_mod.correspond = clock.wrap("correspondence", saved[1])
    try:
        det, detect = timed_detector()
        recon = make()[1]
        recon.labeller.update = clock.wrap("labels", recon.labeller.update)
        recon.tracker.step = clock.wrap("3D tracking", recon.tracker.step)
        cpu0 = time.process_time()
        t_start = time.perf_counter()
        labelled = pipelined(frames, detect, recon)
        wall = time.perf_counter() - t_start
        cpu = time.process_time() - cpu0
        t_run = dict(clock.t)  # the stage shares: from the throughput pass
        det, detect = timed_detector()
        latency, labelled_1 = one_at_a_time(frames, detect, make()[1])
    finally:
        correspond_mod.triangulate_many, reconstruct_mod.correspond = saved
    pool.shutdown()
    full = sum(cd.full_frames for cd in det.cameras.values())
    # nested stages: 2D tracking inside detection, triangulation inside correspondence
    t = t_run
    t["detection"] -= t["2D tracking"]
    t["correspondence"] -= t["triangulation"]
    period = 1.0 / args.rate
    span = args.frames * period
    lat = latency * 1e3
    print(f"at end: {load()}")
    print(f"{args.frames} framesets at {args.rate:g} Hz ({1e3 * period:.2f} ms strobe period), {args.threads} "
          f"detection threads on {os.cpu_count()} cores; {labelled} labelled marker-frames "
          f"({labelled / args.frames:.1f} per frameset; {labelled_1} in the latency pass); "
          f"{full} of {len(det.cameras) * args.frames} frames detected full-frame, the rest windowed")
    print(f"real-time factor: {span / wall:.2f} (wall {wall:.2f} s for {span:.2f} s of capture; goal >= 1); "
          f"CPU {cpu:.2f} s, {cpu / wall:.2f} cores busy on average of {os.cpu_count()}, "
          f"{1e3 * cpu / args.frames:.2f} ms CPU per frameset")
    print(f"frameset -> labelled Markers3D latency, one at a time: p50 {np.percentile(lat, 50):.2f} ms, "
          f"p99 {np.percentile(lat, 99):.2f} ms, max {lat.max():.2f} ms (goal p99 <= 2 ms; strobe period "
          f"{1e3 * period:.2f} ms)")
    for name, ((f_wall, f_per), n_px) in floors.items():
        rate = (f"{n_px * args.rate / 1e9:.2f} GB/s needed, {n_px * args.frames / f_wall / 1e9:.1f} GB/s read" if n_px
                else "the pool's dispatch alone")
        print(f"floor, reading {name} ({rate}): real-time factor {span / f_wall:.2f}, per frameset p50 "
              f"{1e3 * np.median(f_per):.2f} ms p99 {1e3 * np.percentile(f_per, 99):.2f} ms; the chain takes "
              f"{wall / f_wall:.1f}x its wall time")
    # the latency goal against what the machine gives now: a floor whose own p99 is over the goal rules it out,
    # and so does the chain's own CPU time on its critical path (detection split over the threads, then the
    # reconstruction stages on one)
    (_, f_px), _ = floors["every pixel"]
    (_, f_none), _ = floors["no pixel"]
    p99_px, p99_none = 1e3 * np.percentile(f_px, 99), 1e3 * np.percentile(f_none, 99)
    per = {k: 1e3 * v / args.frames for k, v in t.items()}
    critical = (per["detection"] + per["2D tracking"]) / min(args.threads, os.cpu_count() or 1) + sum(
        per[k] for k in STAGES[2:])
    verdict = ("out of reach on this machine now: even handing the frames to the threads and back has a p99 over it"
               if p99_none > 2 else "out of reach on this machine now: reading every pixel once has a p99 over it"
               if p99_px > 2 else "out of reach: the chain's CPU time on its critical path is over it"
               if critical > 2 else "not ruled out by the floors")
    print(f"latency goal p99 <= 2 ms: {verdict} (floors' p99: dispatch {p99_none:.2f} ms, every pixel {p99_px:.2f} ms; "
          f"chain's mean CPU on the critical path {critical:.2f} ms; {load()})")
    total = sum(t.values())
    print(f"{'stage':16s} {'ms/frameset':>12s} {'share':>7s}   (CPU time, summed over threads, throughput pass)")
    for s_ in STAGES:
        print(f"{s_:16s} {1e3 * t[s_] / args.frames:12.3f} {100 * t[s_] / total:6.1f} %")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
