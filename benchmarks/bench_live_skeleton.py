"""Live skeleton solve cost per frameset against the strobe period (the physical limit), and
against the offline solve's evaluations (the peer: host_sdk.animation.solve.solve's 30).

Same markers, same model, same warm-started SkeletonSolver, same process, BLAS on one thread:
the walk scene's 39 Plug-in-Gait markers (hw_mocks.scene) with 1 mm of noise and 5 % gaps, solved
frame by frame with the live stream's LIVE_MAX_NFEV and with the offline 30. Prints ms per frame
(median, p95), the share of a 60 Hz and a 120 Hz period that takes, and the joint error against
the actor's true joints.

    python benchmarks/bench_live_skeleton.py [--frames 240]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from threadpoolctl import threadpool_limits

from host_sdk.animation.from_markers import load_subject, world_to_skeleton
from host_sdk.markers import Markers3D
from host_sdk.stream.live import LIVE_MAX_NFEV, LiveSkeleton
from hw_mocks.scene import Scene

JOINTS = {"pelvis": "Hips", "l_shank": "LeftKnee", "r_shank": "RightKnee", "l_forearm": "LeftElbow",
          "r_forearm": "RightElbow", "head": "Head"}


def _run(markers: np.ndarray, labels: list, nfev: int, truth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    subject = load_subject("plug-in-gait-39")
    skel = LiveSkeleton("bench", subject.skeleton, subject.markerset, world_to_skeleton(subject.skeleton), nfev)
    at = [skel.definition.segments.index(s) for s in JOINTS]
    ms, err = [], []
    with threadpool_limits(limits=1, user_api="blas"):
        for f in range(len(markers)):
            t0 = time.perf_counter()
            poses = skel(Markers3D(labels, markers[f:f + 1], 120.0))
            ms.append(1e3 * (time.perf_counter() - t0))
            err.append(np.linalg.norm(poses.global_xyz[at] - truth[f], axis=1))
    return np.array(ms[1:]), 1e3 * np.array(err)  # the first, cold, frame is the start-up's


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=240)
    args = ap.parse_args()
    scene = Scene.default(seed=0)
    t = np.arange(args.frames) / 120.0
    rng = np.random.default_rng(1)
    markers = scene.markers_at(t)[:, :39] + rng.normal(0, 0.001, (args.frames, 39, 3))
    markers[rng.random((args.frames, 39)) < 0.05] = np.nan
    motion = scene.part("body").motion
    truth = motion.sample(motion.positions, t)[:, [motion.names.index(v) for v in JOINTS.values()]]
    labels = list(load_subject("plug-in-gait-39").markerset.labels)
    rows = [(f"live ({LIVE_MAX_NFEV} evaluations)", *_run(markers, labels, LIVE_MAX_NFEV, truth)),
            ("offline peer (30 evaluations)", *_run(markers, labels, 30, truth))]
    print(f"{args.frames} frames of the walk at 120 Hz, 39 markers, 1 mm noise, 5 % gaps")
    for name, ms, err in rows:
        med = np.median(ms)
        print(f"{name:32s} {med:7.2f} ms median, {np.percentile(ms, 95):7.2f} ms p95 per frame; "
              f"{med / (1e3 / 60):5.2f} of a 60 Hz period, {med / (1e3 / 120):5.2f} of a 120 Hz one; "
              f"joint error {np.median(err):.2f} mm median")
    print(f"live / offline time: {np.median(rows[0][1]) / np.median(rows[1][1]):.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
