"""Reconstruction inside the capture loop: every frameset of the simulated rig carries its labelled markers."""

from __future__ import annotations

import numpy as np

from host_sdk.board import TriggerBoard
from host_sdk.cameras import open_camera
from host_sdk.capture import Capture
from host_sdk.markers import Markers3D
from host_sdk.recon import Reconstructor
from host_sdk.vision import RigDetector
from hw_mocks.rig import SimRig


def test_capture_carries_each_framesets_labelled_markers():
    rate, count = 120.0, 24
    with SimRig(cameras=8, rate=rate, seed=0, scene="walk") as rig:
        board = TriggerBoard.open(rig.board_url)
        cams = [open_camera(f"sim://{n}", rig=rig) for n in rig.camera_names]
        recon = Reconstructor(rig.camera_models, "plug-in-gait-39", rate_hz=rate)
        with board, Capture(board, cams, rate_hz=rate, count=count, detector=RigDetector(), deadline_s=20.0,
                            reconstructor=recon) as cap:
            got = list(cap.framesets())
        truth = {fs.strobe.seq: rig.view_truth("cam0", fs.strobe.seq).xyz for fs in got}
    assert [fs.strobe.seq for fs in got] == list(range(count))
    labelled = errors = 0
    for fs in got:
        m = fs.markers
        assert isinstance(m, Markers3D) and m.n_frames == 1 and m.first_frame == fs.strobe.seq
        assert m.labels == rig.scene.labels[:39]
        seen = m.visible()[0]
        labelled += int(seen.sum())
        # each label's point is that marker (the truth at mid-exposure, to the chain's accuracy)
        d = np.linalg.norm(m.xyz[0, seen] - truth[fs.strobe.seq][:39][seen], axis=1)
        errors += int((d > 0.002).sum())
    print(f"\n{labelled} labelled marker-frames of {count * 39}, {errors} off their marker")
    assert errors == 0
    assert labelled >= 0.9 * count * 39
