"""A take recorded with detection from the simulated walk rig holds the markers where the renderer drew them.

The library path of `mocap-rig record --rig sim:scene=walk,cameras=2,rate=60 --detect` (open_rig,
Capture, TakeWriter, the tracked RigDetector), read back with Take.open, and compared with the
rig's ground truth (SimRig.view_truth) for the same strobe: the CLI closes its rig, the library
keeps it open for the comparison.
"""

import numpy as np
import pytest

from host_sdk.capture import Capture
from host_sdk.capture.rig import open_rig
from host_sdk.io.take import Take, TakeWriter
from host_sdk.track import KalmanModel, TrackParams
from host_sdk.vision import MERGED, RigDetector

SPEC = "sim:scene=walk,cameras=2,rate=60"
SECONDS = 2.0
LONE_PX = 8.0  # spots nearer than this to another one merge into one blob: their centroid is neither's
FOUND_PX = 0.5


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """-> (Take, {(camera, strobe seq): ViewTruth}) for a 2 s take."""
    path = tmp_path_factory.mktemp("take") / "walk.take"
    with open_rig(SPEC) as rig:
        detector = RigDetector(track=TrackParams(model=KalmanModel(dt=1.0 / rig.rate_hz)))
        writer = TakeWriter(path, rig=rig.description, cameras=rig.camera_names)
        count = round(rig.rate_hz * SECONDS)
        # rendering may fall behind real time on a small machine: wait for late frames as record does
        with Capture(rig.board, rig.cameras, rate_hz=rig.rate_hz, count=count, take=writer, detector=detector,
                     deadline_s=10.0 + SECONDS) as cap:
            for _ in cap.framesets():
                pass
        take = Take.open(path)
        truth = {}
        for fs in take.framesets(images=False):
            for name in fs.detections:
                truth[name, fs.strobe.seq] = rig.backend.view_truth(name, fs.strobe.seq)
    return take, truth, count


def test_the_take_has_detections_for_most_frames(recorded):
    take, truth, count = recorded
    assert list(take.cameras) == ["cam0", "cam1"]
    for name in take.cameras:
        frames = sum(1 for cam, _ in truth if cam == name)
        assert frames >= 0.9 * count, f"{name}: detections in only {frames} of {count} framesets"


def test_lone_markers_are_found_where_the_renderer_drew_them(recorded):
    take, truth, _ = recorded
    found, errs, lone_total = 0, [], 0
    for fs in take.framesets(images=False):
        for name, det in fs.detections.items():
            t = truth[name, fs.strobe.seq]
            lone = t.visible & ~t.occluded & (t.nearest_px > LONE_PX)
            xy = np.asarray(det.xy, float).reshape(-1, 2)
            ok = (np.asarray(det.flags, int).reshape(-1) & MERGED) == 0
            lone_total += int(lone.sum())
            if not lone.any() or not ok.any():
                continue
            d = np.linalg.norm(t.xy[lone][:, None] - xy[ok][None], axis=2).min(axis=1)
            hit = d <= FOUND_PX
            found += int(hit.sum())
            errs.append(d[hit])
    assert lone_total > 1000  # 2 cameras x 120 framesets x ~20 lone markers
    assert found >= 0.99 * lone_total, f"found {found} of {lone_total} lone visible markers within {FOUND_PX} px"
    e = np.concatenate(errs)
    rms = float(np.sqrt(np.mean(e ** 2)))
    assert rms < 0.1, f"RMS {rms:.3f} px"
