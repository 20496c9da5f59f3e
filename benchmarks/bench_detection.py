"""Marker detection cost on 1280x800 frames with 40 markers, against named peers in the same run.

Peers: one ``cv2.threshold`` pass over the frame (the memory-speed floor of anything that
looks at every pixel) and ``cv2.SimpleBlobDetector`` at its default parameters. OpenCV runs on
one thread (``cv2.setNumThreads(1)``) for all of them, ours included, so that the figures
compare work rather than core counts. Every method is timed in interleaved rounds and the best
round is kept, which is what a shared machine lets one measure.

    python benchmarks/bench_detection.py
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests" / "host_sdk" / "vision"))
from marker_frames import spread_points  # noqa: E402

from host_sdk.vision import CameraDetector, detect_blobs, detect_in_windows, estimate_background  # noqa: E402
from hw_mocks.render import Sensor, SpotRenderer  # noqa: E402


def frame(rng: np.random.Generator, n: int = 40) -> tuple[np.ndarray, np.ndarray]:
    """A default-sensor frame with n round σ = 1.5 px markers of 1500-3000 DN (unsaturated), 20 px apart at least."""
    s = Sensor()
    pts = spread_points(rng, n, margin=12, gap=20.0, size=(s.width, s.height))
    img = SpotRenderer(s).render(pts, rng.uniform(1500, 3000, n), 1.5, rng)
    return img, pts


def best_of(fns: dict, rounds: int = 15, batch: int = 20) -> dict:
    """name -> best mean seconds per call over interleaved rounds."""
    best = {k: np.inf for k in fns}
    for f in fns.values():
        f()
    for _ in range(rounds):
        for k, f in fns.items():
            t0 = time.perf_counter()
            for _ in range(batch):
                f()
            best[k] = min(best[k], (time.perf_counter() - t0) / batch)
    return best


def main() -> None:
    cv2.setNumThreads(1)
    rng = np.random.default_rng(5)
    img, pts = frame(rng)
    bg = estimate_background(img)
    predicted = pts + rng.normal(0, 0.7, pts.shape)  # a tracker's predictions, sub-pixel to a pixel off
    sbd = cv2.SimpleBlobDetector_create()
    p = cv2.SimpleBlobDetector_Params()
    p.blobColor = 255
    p.minArea = 5
    sbd_bright = cv2.SimpleBlobDetector_create(p)
    n_ours = len(detect_blobs(img).xy)
    n_win = len(detect_in_windows(img, predicted, *bg)[0].xy)
    n_sbd, n_sbd_bright = len(sbd.detect(img)), len(sbd_bright.detect(img))
    fns = {
        "cv2.threshold (floor)": lambda: cv2.threshold(img, 20, 255, cv2.THRESH_BINARY),
        "SimpleBlobDetector default": lambda: sbd.detect(img),
        "SimpleBlobDetector blobColor=255 minArea=5": lambda: sbd_bright.detect(img),
        "ours full frame": lambda: detect_blobs(img),
        "ours windows (40 predictions)": lambda: detect_in_windows(img, predicted, *bg),
    }
    t = best_of(fns)
    found = {"SimpleBlobDetector default": n_sbd, "SimpleBlobDetector blobColor=255 minArea=5": n_sbd_bright,
             "ours full frame": n_ours, "ours windows (40 predictions)": n_win}
    print(f"1280x800 frame, {len(pts)} markers, OpenCV {cv2.__version__} on 1 thread")
    for k, v in t.items():
        extra = f"   found {found[k]}" if k in found else ""
        print(f"  {k:44s} {v * 1e3:8.3f} ms{extra}")
    full, win, thr, sbd_t = (t["ours full frame"], t["ours windows (40 predictions)"],
                             t["cv2.threshold (floor)"], t["SimpleBlobDetector default"])
    print(f"SimpleBlobDetector default / ours full frame: {sbd_t / full:6.1f}x (target >= 10x)")
    print(f"ours full frame / cv2.threshold:              {full / thr:6.1f}x (target <= 3x)")
    print(f"ours full frame / ours windows:               {full / win:6.1f}x (target >= 5x)")
    # The capture pipeline's per-camera callable on a moving scene: full frames every 30, windows between.
    clip = []
    for k in range(120):
        xy = pts + 40 * np.stack([np.sin(k / 20 + pts[:, 1]), np.cos(k / 25 + pts[:, 0])], axis=1)
        clip.append(SpotRenderer(Sensor()).render(xy, np.full(len(xy), 2500.0), 1.5, rng))
    best = np.inf
    for _ in range(3):
        det = CameraDetector("c")
        t0 = time.perf_counter()
        for img_k in clip:
            det(img_k)
        best = min(best, (time.perf_counter() - t0) / len(clip))
    print(f"CameraDetector (detection + 2D tracking) on a 120-frame clip, full frame every 30, windows "
          f"between: {best * 1e3:.3f} ms/frame, {best / full:.2f}x the cost of full-frame detection alone")


if __name__ == "__main__":
    main()
