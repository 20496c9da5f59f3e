"""Skeleton solve cost: our analytic Jacobian against scipy's sparse finite differences.

Same markers, same model, same least_squares (trf, warm-started frame to frame), same process:
CMU 131_01 (../shared/data) frames 480.. with its 39 Plug-in-Gait markers (hw_mocks.scene) and
0.5 mm of noise, solved once with our analytic d marker / d angle = ω × lever, once with
``jac="2-point"`` over the Jacobian's sparsity pattern (scipy groups the columns that touch
disjoint rows). Both print frames per second and the joint-position RMS against the clip.

    python benchmarks/bench_skeleton_solve.py [--frames 60]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from host_sdk.animation.motion import Motion
from host_sdk.animation.solve import MarkerSet, Z_UP_TO_Y_UP, solve
from host_sdk.io.bvh import read_bvh
from host_sdk.markers import Markers3D
from hw_mocks.scene.markerset import BodyMarkers
from hw_mocks.scene.motion import CMU_UNIT_M, SkeletonMotion

CLIP = Path(__file__).resolve().parents[2] / "shared" / "data" / "bvh" / "cmu_131_01_walk.bvh"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=60)
    args = ap.parse_args()
    if not CLIP.exists():
        print(f"needs {CLIP}")
        return 1
    bvh = read_bvh(CLIP)
    bvh.frames = bvh.frames[480:480 + args.frames]
    scene = SkeletonMotion.from_bvh(bvh)
    body = BodyMarkers(scene)
    truth = Motion.from_bvh(bvh, CMU_UNIT_M)
    sk = truth.skeleton
    joints = scene.positions[:, :sk.n_joints] @ Z_UP_TO_Y_UP.T
    xyz = body.track + np.random.default_rng(0).normal(0, 0.0005, body.track.shape)
    markers = Markers3D(body.labels, xyz, 1.0 / bvh.frame_time)
    ms = MarkerSet(body.labels, body.bones, body.offsets @ Z_UP_TO_Y_UP.T)
    rows = {}
    for name in ("analytic", "sparse-fd"):
        t0 = time.perf_counter()
        motion, _ = solve(sk, ms, markers, Z_UP_TO_Y_UP, jacobian=name)
        dt = time.perf_counter() - t0
        pos, _ = motion.forward()
        rms = 1e3 * np.sqrt(np.mean(np.sum((pos - joints) ** 2, axis=2)))
        rows[name] = (args.frames / dt, rms)
        print(f"{name:10s} {args.frames / dt:8.1f} frames/s   joint RMS {rms:.2f} mm")
    print(f"analytic / sparse finite differences: {rows['analytic'][0] / rows['sparse-fd'][0]:.2f}x the frame rate")
    return 0


if __name__ == "__main__":
    sys.exit(main())
