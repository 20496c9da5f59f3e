"""Marker detection cost on 1280x800 frames with 40 markers, against named peers in the same run.

Peers: one ``cv2.threshold`` pass over the frame (the memory-speed floor of anything that
looks at every pixel) and ``cv2.SimpleBlobDetector`` at its default parameters. OpenCV runs on
one thread (``cv2.setNumThreads(1)``) for all of them, ours included, so that the figures
compare work rather than core counts. Every method is timed in interleaved rounds and the best
round is kept, which is what a shared machine lets one measure.

Our detectors are numba kernels: they are warmed up (compiled, or loaded from numba's cache)
before anything is timed, and the cost of a process's first detection is measured on its own
in fresh processes: with the cache as it is, and compiling from nothing (an empty cache dir).

    python benchmarks/bench_detection.py [--no-cold]
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from host_sdk.vision import BlobParams, CameraDetector, detect_blobs, detect_in_windows, estimate_background
from host_sdk.vision.detector import windows_and_band
from host_sdk.vision.kernels import warm_up
from hw_mocks.render import Sensor, SpotRenderer
from hw_mocks.spots import spread_points

ROOT = Path(__file__).resolve().parent.parent
_FIRST_CALL = """
import time
t0 = time.perf_counter()
import numpy as np
from host_sdk.vision import detect_blobs
t1 = time.perf_counter()
img = np.full((800, 1280), 10, np.uint8)
img[400:406, 600:606] = 200
n = len(detect_blobs(img).xy)
t2 = time.perf_counter()
detect_blobs(img)
t3 = time.perf_counter()
print(t1 - t0, t2 - t1, t3 - t2, n)
"""


def first_call(cache_dir: str | None = None) -> tuple[float, float, float]:
    """(import s, first detect_blobs s, second detect_blobs s) in a fresh process."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    if cache_dir is not None:
        env["NUMBA_CACHE_DIR"] = cache_dir
    out = subprocess.run([sys.executable, "-c", _FIRST_CALL], env=env, cwd=ROOT, capture_output=True, text=True,
                         check=True).stdout.split()
    return float(out[0]), float(out[1]), float(out[2])


def frame(rng: np.random.Generator, n: int = 40, copies: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Default-sensor frames with n round σ = 1.5 px markers of 1500-3000 DN (unsaturated), 20 px
    apart at least: (H, W) uint8, or (copies, H, W) of the same markers in fresh noise; and (n, 2) px."""
    s = Sensor()
    pts = spread_points(rng, n, margin=12, gap=20.0, size=(s.width, s.height))
    flux = rng.uniform(1500, 3000, n)
    imgs = np.stack([SpotRenderer(s).render(pts, flux, 1.5, rng) for _ in range(copies)])
    return (imgs[0] if copies == 1 else imgs), pts


def best_of(fns: dict, frames=None, rounds: int = 15, batch: int = 20) -> dict:
    """name -> best mean seconds per call over interleaved rounds.

    With frames (F, H, W), each call gets the next frame, as a capture loop gets a new frame
    from the camera every time (not one that sits in the cache); without, fns take no argument.
    """
    best = {k: np.inf for k in fns}
    n = 1 if frames is None else len(frames)
    for _ in range(rounds):
        for k, f in fns.items():
            t0 = time.perf_counter()
            for i in range(batch):
                f() if frames is None else f(frames[i % n])
            best[k] = min(best[k], (time.perf_counter() - t0) / batch)
    return best


def main() -> None:
    cv2.setNumThreads(1)
    t0 = time.perf_counter()
    warm_up()
    print(f"numba kernels warmed up in {time.perf_counter() - t0:.2f} s before timing (compiled or loaded from cache)")
    runs = [("numba cache as it is", None)]
    tmp = None
    if "--no-cold" not in sys.argv:
        tmp = tempfile.TemporaryDirectory()
        runs.append(("empty numba cache (compiles)", tmp.name))
    for label, cache in runs:
        imp, first, second = first_call(cache)
        print(f"first detection in a fresh process, {label}: import {imp:.2f} s, first detect_blobs {first:.2f} s, "
              f"second {second * 1e3:.2f} ms")
    if tmp is not None:
        tmp.cleanup()
    rng = np.random.default_rng(5)
    frames, pts = frame(rng, copies=24)  # 24 MB: a new frame each call is not in the L2 cache
    img = frames[0]
    bg = estimate_background(img)
    predicted = pts + rng.normal(0, 0.7, pts.shape)  # a tracker's predictions, sub-pixel to a pixel off

    def band(im: np.ndarray):  # a windowed frame's detection in CameraDetector (its default 1/4 band)
        return windows_and_band(im, predicted, *bg, BlobParams(), (201, 402))

    sbd = cv2.SimpleBlobDetector_create()
    p = cv2.SimpleBlobDetector_Params()
    p.blobColor = 255
    p.minArea = 5
    sbd_bright = cv2.SimpleBlobDetector_create(p)
    p_color = cv2.SimpleBlobDetector_Params()
    p_color.blobColor = 255  # bright blobs, every other parameter at its default (minArea 25)
    found = {"SimpleBlobDetector default": len(sbd.detect(img)),
             "SimpleBlobDetector blobColor=255 minArea=5": len(sbd_bright.detect(img)),
             "ours full frame": len(detect_blobs(img).xy),
             "ours windows (40 predictions)": len(detect_in_windows(img, predicted, *bg)[0].xy),
             "ours windows + band of 1/4 rows": len(band(img).xy)}
    fns = {
        "cv2.threshold (floor)": lambda im: cv2.threshold(im, 20, 255, cv2.THRESH_BINARY),
        "SimpleBlobDetector default": lambda im: sbd.detect(im),
        "SimpleBlobDetector blobColor=255 minArea=5": lambda im: sbd_bright.detect(im),
        "ours full frame": lambda im: detect_blobs(im),
        "ours windows (40 predictions)": lambda im: detect_in_windows(im, predicted, *bg),
        "ours windows + band of 1/4 rows": band,
    }
    cached = best_of(fns, frames[:1])
    fresh = best_of(fns, frames)
    print(f"1280x800 frame, {len(pts)} markers, OpenCV {cv2.__version__} on 1 thread")
    print(f"  SimpleBlobDetector finds {found['SimpleBlobDetector default']} at its defaults (it looks for dark "
          f"blobs), {len(cv2.SimpleBlobDetector_create(p_color).detect(img))} with blobColor=255 alone (minArea "
          f"25 px is bigger than these spots)")
    print(f"  {'':44s} {'same frame':>11s} {'new frame':>11s}")
    for k in fns:
        extra = f"   found {found[k]}" if k in found else ""
        print(f"  {k:44s} {cached[k] * 1e3:8.3f} ms {fresh[k] * 1e3:8.3f} ms{extra}")
    for name, t in (("same frame", cached), ("new frame each call", fresh)):
        full, win, thr, sbd_t = (t["ours full frame"], t["ours windows (40 predictions)"],
                                 t["cv2.threshold (floor)"], t["SimpleBlobDetector default"])
        print(f"{name}: SimpleBlobDetector default / ours full frame {sbd_t / full:5.1f}x (target >= 10x), "
              f"ours full frame / cv2.threshold {full / thr:5.1f}x (target <= 3x), "
              f"ours full frame / ours windows {full / win:4.1f}x (target >= 5x)")
    tracked(pts, rng, fresh["ours full frame"], fresh["ours windows (40 predictions)"])


def tracked(pts: np.ndarray, rng: np.random.Generator, full_s: float, windows_s: float) -> None:
    """The capture pipeline's per-camera callable on a moving scene, frame by frame.

    120 frames of the 40 markers swaying by ±8 px at up to 1 px/frame (20+ px apart, they never
    touch). Steady state: the windowed frames (windows around 40 predictions, the rolling band,
    2D tracking), each call timed alone, best of 5 passes per frame, then the median over frames.
    """
    clip = []
    for k in range(120):
        xy = pts + 8 * np.stack([np.sin(k / 8 + pts[:, 1]), np.cos(k / 10 + pts[:, 0])], axis=1)
        clip.append(SpotRenderer(Sensor()).render(xy, np.full(len(xy), 2500.0), 1.5, rng))
    per = np.full((len(clip), 2), np.inf)  # (frame, [windows?, seconds])
    whole = np.inf
    for _ in range(5):
        det = CameraDetector("c")
        t_all = time.perf_counter()
        for k, img_k in enumerate(clip):
            t0 = time.perf_counter()
            det(img_k)
            dt = time.perf_counter() - t0
            per[k] = (det.mode == "windows", min(per[k, 1], dt))
        whole = min(whole, (time.perf_counter() - t_all) / len(clip))
    win = per[per[:, 0] == 1, 1]
    steady = float(np.median(win))
    print(f"CameraDetector (detection + 2D tracking), 120 new frames of 40 swaying markers, "
          f"{len(win)} of them windowed (band 1/{det.band_frames} of the rows):")
    print(f"  {'ours full frame (detect_blobs alone)':44s} {full_s * 1e3:8.3f} ms")
    print(f"  {'ours windows alone (detect_in_windows)':44s} {windows_s * 1e3:8.3f} ms")
    print(f"  {'ours tracked, steady state (windowed frame)':44s} {steady * 1e3:8.3f} ms   "
          f"{steady / full_s:4.2f}x full frame (detection and Tracker2D.step)")
    print(f"  {'ours tracked, whole clip (full every 30)':44s} {whole * 1e3:8.3f} ms   "
          f"{det.full_frames} full frames of {det.frames}")

if __name__ == "__main__":
    main()
