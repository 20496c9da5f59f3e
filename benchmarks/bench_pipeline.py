"""The live chain per frameset against the strobe period: detection, 2D tracks, correspondence,
triangulation, 3D tracks and labels on pre-rendered framesets of the simulated rig.

8 cameras x 1280x800 of the walking subject at 240 Hz (hw_mocks.scene_render), rendered ahead
so that only our work is timed. Each frameset goes through the tracked detector of every camera
(``RigDetector``; the cameras on a pool of as many threads as the machine has cores, as the grab
threads run it) and then ``Reconstructor`` on this thread, as ``Capture(detector=...,
reconstructor=...)`` does. The peer is the physical limit: the strobe period, and beside it the floor of
reading every pixel once (a memory-bandwidth bound) on the same threads. Printed: the
real-time factor (strobe period x framesets / wall time; >= 1 keeps up), the frameset -> labelled
Markers3D latency p50 / p99, and each stage's share of the work (CPU time summed over threads).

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
from host_sdk.vision import RigDetector
from hw_mocks.scene import Scene
from hw_mocks.scene.layout import ring_layout
from hw_mocks.scene_render import render_take
from sync.types import Frame

STAGES = ("detection", "2D tracking", "correspondence", "triangulation", "3D tracking", "labels")


class Clock:
    """Seconds spent per stage, added up from wrapped calls (thread-safe enough: one += per call)."""

    def __init__(self):
        self.t = dict.fromkeys(STAGES, 0.0)

    def wrap(self, stage: str, fn):
        def timed(*a, **kw):
            t0 = time.perf_counter()
            try:
                return fn(*a, **kw)
            finally:
                self.t[stage] += time.perf_counter() - t0
        return timed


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

    names = [c.name for c in cams]
    pool = ThreadPoolExecutor(args.threads)

    def run(frames_, det, recon, detect):
        latency, labelled = [], 0
        for fs in frames_:
            t_a = time.perf_counter()
            dets = dict(zip(names, pool.map(detect, fs)))
            m = recon.to_markers(recon.step(detections=dets, seq=fs[0].seq, t_s=fs[0].t_device_us * 1e-6))
            latency.append(time.perf_counter() - t_a)
            labelled += int(m.visible().sum())
        return latency, labelled

    # a first pass loads (or compiles) every kernel; the timed pass starts from fresh state
    det = RigDetector()
    run(frames[:30], det, Reconstructor(cams, "plug-in-gait-39", rate_hz=args.rate), det)

    # the physical floor of any detector: reading every pixel once (one vectorised max per image, on the
    # same threads), a memory-bandwidth bound of cameras x pixels x rate bytes/s
    t_floor = time.perf_counter()
    for fs in frames:
        list(pool.map(lambda f: f.image.max(), fs))
    floor = time.perf_counter() - t_floor

    clock = Clock()
    det, recon = RigDetector(), Reconstructor(cams, "plug-in-gait-39", rate_hz=args.rate)
    recon.labeller.update = clock.wrap("labels", recon.labeller.update)
    recon.tracker.step = clock.wrap("3D tracking", recon.tracker.step)

    def detect(frame):
        t_a = time.perf_counter()
        out = det(frame)
        cd = det.cameras[frame.camera]
        if not getattr(cd, "_timed", False):  # from its second frame on, its 2D tracker's steps are timed
            cd.tracker.step = clock.wrap("2D tracking", cd.tracker.step)
            cd._timed = True
        clock.t["detection"] += time.perf_counter() - t_a
        return out

    saved = correspond_mod.triangulate_many, reconstruct_mod.correspond
    correspond_mod.triangulate_many = clock.wrap("triangulation", saved[0])
    reconstruct_mod.correspond = clock.wrap("correspondence", saved[1])
    try:
        t_start = time.perf_counter()
        latency, labelled = run(frames, det, recon, detect)
        wall = time.perf_counter() - t_start
    finally:
        correspond_mod.triangulate_many, reconstruct_mod.correspond = saved
    pool.shutdown()
    # nested stages: 2D tracking inside detection, triangulation inside correspondence
    t = dict(clock.t)
    t["detection"] -= t["2D tracking"]
    t["correspondence"] -= t["triangulation"]
    period = 1.0 / args.rate
    lat = np.array(latency) * 1e3
    print(f"{args.frames} framesets at {args.rate:g} Hz ({1e3 * period:.2f} ms strobe period), {args.threads} "
          f"detection threads on {os.cpu_count()} cores; {labelled} labelled marker-frames "
          f"({labelled / args.frames:.1f} per frameset)")
    print(f"real-time factor: {args.frames * period / wall:.2f} (wall {wall:.2f} s for {args.frames * period:.2f} s "
          f"of capture; goal >= 1)")
    px = sum(f.image.size for f in frames[0])
    print(f"floor, reading every pixel once ({px * args.rate / 1e9:.2f} GB/s at {args.rate:g} Hz): real-time factor "
          f"{args.frames * period / floor:.2f}; the chain takes {wall / floor:.1f}x the floor")
    print(f"frameset -> labelled Markers3D latency: p50 {np.percentile(lat, 50):.2f} ms, p99 {np.percentile(lat, 99):.2f} "
          f"ms, max {lat.max():.2f} ms (goal p99 <= 2 ms; the strobe period is {1e3 * period:.2f} ms)")
    total = sum(t.values())
    print(f"{'stage':16s} {'ms/frameset':>12s} {'share':>7s}   (CPU time, summed over threads)")
    for s in STAGES:
        print(f"{s:16s} {1e3 * t[s] / args.frames:12.3f} {100 * t[s] / total:6.1f} %")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
