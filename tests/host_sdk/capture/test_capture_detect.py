"""Detection inside the capture loop (issue 5, part 3) on rendered frames, against the scene's truth.

The rig films the walking body; each grab thread runs the tracked detector: the full frame when a
camera's tracks are lost, windows around the 2D predictions (and the rolling band of rows) while
they hold. Every marker drawn apart from other spots must come back, under the right strobe, at
its true position -- the only misses allowed are those the band explains: a marker that comes
into view (out of an occlusion) on rows the band has not reached yet is found within band_frames
frames of the camera, and from then on on every frame.
"""

import numpy as np

from host_sdk.board import TriggerBoard
from host_sdk.cameras import open_camera
from host_sdk.capture import Capture
from host_sdk.vision import RigDetector
from hw_mocks.rig import SimRig


def test_tracked_detection_in_the_capture_loop_matches_the_rendered_truth():
    rate, count = 240.0, 120
    with SimRig(cameras=2, rate=rate, seed=4, scene="walk") as rig:
        board = TriggerBoard.open(rig.board_url)
        cams = [open_camera(f"sim://{n}", rig=rig) for n in rig.camera_names]
        detector = RigDetector()
        with board, Capture(board, cams, rate_hz=rate, count=count, detector=detector, deadline_s=5.0) as cap:
            got = list(cap.framesets())
        truths = {(n, fs.strobe.seq): rig.view_truth(n, fs.strobe.seq) for fs in got for n in fs.frames}
    assert [fs.strobe.seq for fs in got] == list(range(count))
    band = next(iter(detector.cameras.values())).band_frames
    errors, found, expected, late = [], 0, 0, []
    run: dict[str, np.ndarray] = {}  # camera -> (M,) delivered frames in a row each marker has been lone and visible
    for fs in got:
        assert set(fs.detections) == set(fs.frames)
        for n, det in fs.detections.items():
            assert det.seq == fs.frames[n].seq
            truth = truths[n, fs.strobe.seq]
            lone = truth.visible & (truth.nearest_px > 8) & np.all(np.isfinite(truth.xy), axis=1)
            run[n] = np.where(lone, run.get(n, np.zeros(len(lone), int)) + 1, 0)
            d = np.linalg.norm(truth.xy[lone, None, :] - det.xy[None, :, :], axis=2)
            expected += int(lone.sum())
            hit = d.min(axis=1, initial=np.inf) < 0.5
            found += int(hit.sum())
            errors.extend(d.min(axis=1, initial=np.inf)[hit])
            late.extend(run[n][np.flatnonzero(lone)[~hit]])
    assert expected > 1000
    # A miss only while the band has not yet reached a marker that just came into view.
    assert max(late, default=0) <= band, sorted(late)
    assert expected - found <= 0.01 * expected, (expected, found)
    assert np.sqrt(np.mean(np.square(errors))) < 0.1  # blurred spots: the 0.1 px
    for n, cd in detector.cameras.items():
        # Windows carried most frames: full frames only at the start, after a track died or was
        # freshly lost, or every 30th.
        assert cd.full_frames < 0.5 * count, (n, cd.full_frames)
