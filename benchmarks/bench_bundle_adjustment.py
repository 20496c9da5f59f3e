"""Bundle adjustment cost: our reduced-camera solver against aniposelib's CameraGroup.bundle_adjust.

Same data, same start, same process: 6 cameras of the simulated ring (hw_mocks.scene.layout), the
scene's wand (3 markers) over 2000 frames projected with Gaussian noise (tests/host_sdk/geometry/
test_wand.py), both solvers starting from the cameras our essential-matrix spanning tree gives,
intrinsics known (aniposelib: only_extrinsics=True). The final reprojection error is computed the
same way for both: every observation against the DLT triangulation from the solver's cameras
(RMS of the 2D residual norm, px).

aniposelib imports numba (its residual function is @jit) and triangulates with jax (compiled per
array shape): before timing it runs once on a small problem and triangulates the benchmark's
observations once, so no JIT compile time counts against it.

    python benchmarks/bench_bundle_adjustment.py [--frames 2000] [--full]
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests" / "host_sdk" / "geometry"))
from test_bundle import perturbed  # noqa: E402
from test_wand import SIGMA_PX, WAND, intrinsics_only, wand_observations  # noqa: E402

from host_sdk.geometry.bundle import bundle_adjust  # noqa: E402
from host_sdk.geometry.camera import CameraModel  # noqa: E402
from host_sdk.geometry.triangulate import triangulate  # noqa: E402
from host_sdk.geometry.wand import initial_poses  # noqa: E402
from hw_mocks.scene.layout import ring_layout  # noqa: E402


def problem(cameras, n_frames: int, seed: int):
    """-> labelled (C, F, 3, 2) and the essential-matrix start cameras."""
    _, obs = wand_observations(cameras, n_frames, SIGMA_PX, seed)
    start, _ = initial_poses(obs, intrinsics_only(cameras), WAND)
    return obs, start


def final_rms(obs: np.ndarray, cameras) -> float:
    C = obs.shape[0]
    return triangulate(obs.reshape(C, -1, 2), cameras, min_angle_deg=0.0).rms()


def anipose_group(cameras):
    import cv2
    from aniposelib.cameras import Camera, CameraGroup

    return CameraGroup([Camera(matrix=c.K, dist=c.dist, size=c.size, rvec=cv2.Rodrigues(c.R)[0].ravel(), tvec=c.t,
                               name=c.name) for c in cameras])


def run_anipose(obs: np.ndarray, start) -> tuple[float, list[CameraModel]]:
    import cv2

    C = obs.shape[0]
    group = anipose_group(start)
    p2ds = obs.reshape(C, -1, 2)
    t0 = time.perf_counter()
    group.bundle_adjust(p2ds, only_extrinsics=True, verbose=False)
    dt = time.perf_counter() - t0
    return dt, [CameraModel(c.name, c.size, c.K, c.dist, cv2.Rodrigues(g.rvec)[0], g.tvec)
                for c, g in zip(start, group.cameras)]


def run_ours(obs: np.ndarray, start, method: str) -> tuple[float, list[CameraModel]]:
    C, F, M, _ = obs.shape
    pairs, dists = WAND.pairs()
    t0 = time.perf_counter()
    points = triangulate(obs.reshape(C, F * M, 2), start, min_angle_deg=0.0).points.reshape(F, M, 3)
    res = bundle_adjust(start, obs, points, pairs=pairs, distances=dists, method=method)
    return time.perf_counter() - t0, res.cameras


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cameras", type=int, default=6)
    ap.add_argument("--frames", type=int, default=2000)
    ap.add_argument("--full", action="store_true", help="also time our full sparse (points as parameters) method")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    warnings.filterwarnings("ignore")
    cams = ring_layout(args.cameras)

    small_obs, small_start = problem(cams, 100, seed=11)
    t_warm, _ = run_anipose(small_obs, small_start)
    obs, start = problem(cams, args.frames, seed=12)
    anipose_group(start).triangulate(obs.reshape(len(cams), -1, 2))      # jax compiles for this shape
    run_ours(small_obs, small_start, "reduced")

    n_obs = int(np.all(np.isfinite(obs), axis=3).sum())
    print(f"{args.cameras} cameras x {args.frames} wand frames (3 markers), {n_obs} observations, "
          f"noise {SIGMA_PX} px")
    print(f"aniposelib warm-up (numba/jax JIT, small problem): {t_warm:.2f} s, not counted")
    starts = [("essential-matrix spanning tree", start),
              ("the same, cameras 1.. moved 20 mm and turned 0.5 deg", perturbed(start, 13, mm=20.0, deg=0.5))]
    for label, cams0 in starts:
        print(f"\nstart: {label}, RMS {final_rms(obs, cams0):.4f} px")
        t_a, cams_a = run_anipose(obs, cams0)
        t_o, cams_o = run_ours(obs, cams0, "reduced")
        e_a, e_o = final_rms(obs, cams_a), final_rms(obs, cams_o)
        print(f"{'solver':44s} {'time s':>8s} {'final RMS px':>13s}")
        print(f"{'aniposelib CameraGroup.bundle_adjust':44s} {t_a:8.2f} {e_a:13.5f}")
        print(f"{'mocap-rig bundle_adjust (reduced cameras)':44s} {t_o:8.2f} {e_o:13.5f}")
        if args.full:
            t_f, cams_f = run_ours(obs, cams0, "full")
            print(f"{'mocap-rig bundle_adjust (full sparse)':44s} {t_f:8.2f} {final_rms(obs, cams_f):13.5f}")
        print(f"speed-up over aniposelib: {t_a / t_o:.1f}x; final RMS ratio ours/aniposelib {e_o / e_a:.4f}")


if __name__ == "__main__":
    main()
