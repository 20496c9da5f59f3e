"""A capture that cannot start or fails midway: a one-line CaptureError, and a take that says it failed."""

import numpy as np
import pytest

from host_sdk.board import TriggerBoard
from host_sdk.board.errors import BoardError
from host_sdk.cameras import open_camera
from host_sdk.capture import Capture, CaptureError
from host_sdk.io.take import Take, TakeWriter
from hw_mocks.rig import SimRig
from sync.types import Detections


def open_rig(rig):
    return TriggerBoard.open(rig.board_url), [open_camera(f"sim://{n}", rig=rig) for n in rig.camera_names]


def test_board_that_fails_its_ping_is_a_capture_error_and_the_take_says_so(tmp_path):
    with SimRig(cameras=2, rate=240, seed=1) as rig:
        board, cams = open_rig(rig)

        def ping():
            raise BoardError("board does not answer ping")

        board.ping = ping
        writer = TakeWriter(tmp_path / "p.take", rig={}, cameras=rig.camera_names)
        with board:
            cap = Capture(board, cams, rate_hz=240, count=100, take=writer)
            with pytest.raises(CaptureError, match="cannot start the capture: board does not answer ping"):
                cap.start()
    assert not any(g.is_alive() for g in cap.grabbers)
    info = Take.open(tmp_path / "p.take").info()
    assert not info["ended_cleanly"] and "board does not answer ping" in info["capture_error"]


def test_exception_mid_take_leaves_a_take_that_did_not_end_cleanly(tmp_path):
    with SimRig(cameras=2, rate=240, seed=2) as rig:
        board, cams = open_rig(rig)
        writer = TakeWriter(tmp_path / "x.take", rig={}, cameras=rig.camera_names)
        got = []
        with board, pytest.raises(RuntimeError, match="consumer broke"):
            with Capture(board, cams, rate_hz=240, count=2400, take=writer, deadline_s=5.0) as cap:
                for fs in cap.framesets():
                    got.append(fs)
                    if len(got) == 100:
                        raise RuntimeError("consumer broke")
    take = Take.open(tmp_path / "x.take")
    info = take.info()
    assert not take.ended_cleanly and info["capture_error"] == "RuntimeError: consumer broke"
    assert info["framesets"] >= 100  # what was captured up to the failure is in, and flushed
    assert [fs.strobe.seq for fs in take.framesets()][:100] == [fs.strobe.seq for fs in got]


def bad_detections(frame):
    """Columns of unequal length: xy has one blob, size two."""
    return Detections(frame.camera, frame.seq, np.zeros((1, 2)), np.ones(2), np.ones(1), np.ones(1),
                      np.zeros(1, np.uint8))


@pytest.mark.parametrize("detector", [bad_detections, lambda frame: "not detections"])
def test_malformed_detections_are_detect_errors_not_a_crash(tmp_path, detector):
    with SimRig(cameras=2, rate=240, seed=3) as rig:
        board, cams = open_rig(rig)
        writer = TakeWriter(tmp_path / "d.take", rig={}, cameras=rig.camera_names)
        with board, Capture(board, cams, rate_hz=240, count=120, take=writer, detector=detector) as cap:
            got = list(cap.framesets())
        stats = cap.stats()
    assert len(got) == 120 and all(not fs.detections for fs in got)
    for c in stats["cameras"].values():
        assert c["detect_errors"] == c["delivered"] == 120 and "Detections" in c["detect_error"]
    take = Take.open(tmp_path / "d.take")
    assert take.ended_cleanly and len(take) == 120
