"""Bundle adjustment cost: our reduced-camera solver against aniposelib's CameraGroup.bundle_adjust.

Same data, same start, same process: a ring of cameras of the simulated rig (hw_mocks.scene.layout)
filming the studio wand sweep (hw_mocks.scene.sweep: an operator walking the whole floor, the wand
from the floor to overhead, pauses, the body hiding the wand), its frames spread evenly over the
first --seconds, projected with the blob detector's noise. Two starts: the cameras our essential-matrix spanning tree gives, and the
same moved 20 mm and turned 0.5 deg. Intrinsics known (aniposelib: only_extrinsics=True). Our time
includes triangulating the start points; aniposelib triangulates its own. The final reprojection
error is computed the same way for both: every observation against the DLT triangulation from the
solver's cameras (RMS of the 2D residual norm, px).

aniposelib imports numba (its residual function is @jit) and triangulates with jax (compiled per
array shape): before timing it runs once on a small problem and triangulates the benchmark's
observations once, so no JIT compile time counts against it. It is stopped at --time-limit (a
SIGALRM in this process); its time is then printed as a lower bound.

    python benchmarks/bench_bundle_adjustment.py [--cameras 16] [--frames 30000] [--seconds 125] [--full]
"""

from __future__ import annotations

import os

# One BLAS thread for both solvers: on a shared 2-core machine OpenBLAS's threads wait on each other
# (a 91 x 90 SVD took 0.17 s with two); set OPENBLAS_NUM_THREADS to measure otherwise.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import logging  # noqa: E402
import signal  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from host_sdk.geometry.bundle import bundle_adjust  # noqa: E402
from host_sdk.geometry.camera import CameraModel  # noqa: E402
from host_sdk.geometry.triangulate import triangulate  # noqa: E402
from host_sdk.geometry.wand import Wand, initial_poses  # noqa: E402
from hw_mocks.scene.layout import ring_layout  # noqa: E402
from hw_mocks.scene.sweep import WandSweep, coverage_per_camera, observe  # noqa: E402
from hw_mocks.scene.wand import WAND_SPACING_M  # noqa: E402

SIGMA_PX = 0.05   # the blob detector's centroid precision on well-lit markers
WAND = Wand(WAND_SPACING_M)


class TimeLimit(Exception):
    pass


def problem(cameras, n_frames: int, seconds: float, seed: int):
    """n_frames spread evenly over the first seconds of the sweep -> labelled (C, F, 3, 2), the
    essential-matrix start cameras, and that start's time (s)."""
    times = np.arange(n_frames) * (seconds / n_frames)
    _, obs = observe(WandSweep(seed=seed), cameras, times, SIGMA_PX, seed, dropout=0.03)
    intrinsics = [CameraModel(c.name, c.size, c.K.copy(), c.dist.copy()) for c in cameras]
    t0 = time.perf_counter()
    start, _ = initial_poses(obs, intrinsics, WAND)
    return obs, start, time.perf_counter() - t0


def perturbed(cameras, seed: int, mm: float = 20.0, deg: float = 0.5):
    """Cameras 1.. moved by about mm and turned by about deg; camera 0 (the gauge) kept."""
    rng = np.random.default_rng(seed)
    out = [cameras[0]]
    for cam in cameras[1:]:
        dR = cv2.Rodrigues(np.radians(deg) * rng.normal(size=3) / np.sqrt(3))[0]
        out.append(CameraModel(cam.name, cam.size, cam.K, cam.dist, dR @ cam.R,
                               cam.t + 1e-3 * mm * rng.normal(size=3) / np.sqrt(3)))
    return out


def final_rms(obs: np.ndarray, cameras) -> float:
    C = obs.shape[0]
    return triangulate(obs.reshape(C, -1, 2), cameras, min_angle_deg=0.0).rms()


def anipose_group(cameras):
    from aniposelib.cameras import Camera, CameraGroup

    return CameraGroup([Camera(matrix=c.K, dist=c.dist, size=c.size, rvec=cv2.Rodrigues(c.R)[0].ravel(), tvec=c.t,
                               name=c.name) for c in cameras])


def run_anipose(obs: np.ndarray, start, limit_s: float = 0.0) -> tuple[float, list[CameraModel] | str | None]:
    """-> (seconds, cameras), (seconds at the limit, None) when stopped at limit_s (0: no limit), or
    (seconds, why) when aniposelib gives up on the problem (its error, a str)."""
    C = obs.shape[0]
    group = anipose_group(start)
    p2ds = obs.reshape(C, -1, 2)

    armed = [True]

    def stop(*_):
        if armed[0]:
            raise TimeLimit

    old = signal.signal(signal.SIGALRM, stop)
    t0 = time.perf_counter()
    try:
        if limit_s > 0:     # then every second: an alarm landing in a callback (jax's gc hook) is swallowed there
            signal.setitimer(signal.ITIMER_REAL, limit_s, 1.0)
        group.bundle_adjust(p2ds, only_extrinsics=True, verbose=False)
    except TimeLimit:
        return time.perf_counter() - t0, None
    except ValueError as exc:  # e.g. scipy refusing a start with non-finite points aniposelib triangulated
        return time.perf_counter() - t0, f"{type(exc).__name__}: {exc}"
    finally:
        armed[0] = False  # a repeat alarm landing here (before the timer is off) must not escape
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
    dt = time.perf_counter() - t0
    return dt, [CameraModel(c.name, c.size, c.K, c.dist, cv2.Rodrigues(g.rvec)[0], g.tvec)
                for c, g in zip(start, group.cameras)]


def run_ours(obs: np.ndarray, start, method: str) -> tuple[float, list[CameraModel], int]:
    C, F, M, _ = obs.shape
    pairs, dists = WAND.pairs()
    t0 = time.perf_counter()
    points = triangulate(obs.reshape(C, F * M, 2), start, min_angle_deg=0.0).points.reshape(F, M, 3)
    res = bundle_adjust(start, obs, points, pairs=pairs, distances=dists, method=method)
    return time.perf_counter() - t0, res.cameras, res.nfev


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cameras", type=int, default=16)
    ap.add_argument("--frames", type=int, default=2000)
    ap.add_argument("--seconds", type=float, default=125.0,
                    help="the sweep's length; the frames are spread over it (default 125: 30000 frames are 240 Hz)")
    ap.add_argument("--time-limit", type=float, default=600.0, metavar="S",
                    help="stop aniposelib after this long and print its time as a lower bound (default 600)")
    ap.add_argument("--full", action="store_true", help="also time our full sparse (points as parameters) method")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    warnings.filterwarnings("ignore")
    cams = ring_layout(args.cameras)

    small_obs, small_start, _ = problem(cams, 100, 10.0, seed=11)
    t_warm, _ = run_anipose(small_obs, small_start)
    obs, start, t_start = problem(cams, args.frames, args.seconds, seed=12)
    anipose_group(start).triangulate(obs.reshape(len(cams), -1, 2))      # jax compiles for this shape
    run_ours(small_obs, small_start, "reduced")

    n_obs = int(np.all(np.isfinite(obs), axis=3).sum())
    cover = coverage_per_camera(obs, cams)
    print(f"{args.cameras} cameras x {args.frames} wand frames (3 markers, over {args.seconds:g} s: "
          f"{args.frames / args.seconds:.0f} Hz), {n_obs} observations, noise {SIGMA_PX} px; image coverage per camera "
          f"{100 * cover.min():.0f}-{100 * cover.max():.0f} %")
    print(f"BLAS threads: OPENBLAS_NUM_THREADS={os.environ['OPENBLAS_NUM_THREADS']}")
    print(f"essential-matrix start (spanning tree, bounded frames per pair): {t_start:.2f} s")
    print(f"aniposelib warm-up (numba/jax JIT, small problem): {t_warm:.2f} s, not counted")
    starts = [("essential-matrix spanning tree", start),
              ("the same, cameras 1.. moved 20 mm and turned 0.5 deg", perturbed(start, 13, mm=20.0, deg=0.5))]
    for label, cams0 in starts:
        print(f"\nstart: {label}, RMS {final_rms(obs, cams0):.4f} px")
        t_o, cams_o, nfev = run_ours(obs, cams0, "reduced")
        t_a, cams_a = run_anipose(obs, cams0, args.time_limit)
        e_o = final_rms(obs, cams_o)
        print(f"{'solver':44s} {'time s':>8s} {'final RMS px':>13s}")
        if isinstance(cams_a, str):
            print(f"{'aniposelib CameraGroup.bundle_adjust':44s} {'failed':>8s}   after {t_a:.2f} s: {cams_a}")
        elif cams_a is None:
            print(f"{'aniposelib CameraGroup.bundle_adjust':44s} {'>' + format(t_a, '.1f'):>8s} {'(stopped)':>13s}")
        else:
            print(f"{'aniposelib CameraGroup.bundle_adjust':44s} {t_a:8.2f} {final_rms(obs, cams_a):13.5f}")
        print(f"{'mocap-rig bundle_adjust (reduced cameras)':44s} {t_o:8.2f} {e_o:13.5f}   ({nfev} evaluations)")
        if args.full:
            t_f, cams_f, _ = run_ours(obs, cams0, "full")
            print(f"{'mocap-rig bundle_adjust (full sparse)':44s} {t_f:8.2f} {final_rms(obs, cams_f):13.5f}")
        if isinstance(cams_a, str):
            print("speed-up over aniposelib: none to give (aniposelib failed on this problem)")
        elif cams_a is None:
            print(f"speed-up over aniposelib: more than {t_a / t_o:.1f}x (aniposelib stopped at {args.time_limit:g} s)")
        else:
            print(f"speed-up over aniposelib: {t_a / t_o:.1f}x; final RMS ratio ours/aniposelib "
                  f"{e_o / final_rms(obs, cams_a):.4f}")


if __name__ == "__main__":
    main()
