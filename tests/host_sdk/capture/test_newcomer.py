"""What a newcomer writes from the README, on the simulated rig: 5 s of the walk, 4 cameras at
120 Hz, with detection, and no deadline or other tuning passed by hand; plus the rule that makes
"5 s" 600 framesets, and the refusal of a board the cameras are not wired to."""

from __future__ import annotations

import pytest

from host_sdk.board import TriggerBoard
from host_sdk.capture import Capture, CaptureError, strobe_count
from host_sdk.capture.rig import open_rig
from host_sdk.vision import RigDetector


def test_a_ten_line_script_captures_five_seconds_of_the_walk_complete():
    with open_rig("sim:cameras=4,rate=120,scene=walk") as rig:
        with Capture(rig.board, rig.cameras, rate_hz=rig.rate_hz, detector=RigDetector()) as cap:
            got = []
            for fs in cap.framesets(seconds=5):
                got.append((fs.strobe.seq, fs.missing, {n: len(d.xy) for n, d in fs.detections.items()}))
        stats = cap.stats()
    assert [seq for seq, _, _ in got] == list(range(600))  # round(5 s x 120 Hz): one frameset per strobe
    assert not any(missing for _, missing, _ in got) and stats["complete_framesets"] == 600
    assert stats["timing"] == "ok" and stats["strobes"] == 600
    # Detection ran on every camera's every frame, and finds the body (39 markers, some hidden).
    assert all(len(n) == 4 for _, _, n in got)
    assert min(sum(n.values()) for _, _, n in got) >= 4 * 15


@pytest.mark.parametrize(("seconds", "rate", "n"), [(5, 120, 600), (1, 240, 240), (0.3, 10, 3), (0.01, 10, 1),
                                                    (2.5, 59.94, 150)])
def test_seconds_of_capture_are_round_seconds_times_rate_strobes(seconds, rate, n):
    assert strobe_count(seconds, rate) == n
    with pytest.raises(ValueError, match="must be positive"):
        strobe_count(0, rate)


def test_seconds_and_count_together_run_the_fewer_strobes():
    with open_rig("sim:cameras=1,rate=200") as rig:
        with Capture(rig.board, rig.cameras, rate_hz=200, count=30) as cap:
            assert [fs.strobe.seq for fs in cap.framesets(seconds=1)] == list(range(30))
        with Capture(rig.board, rig.cameras, rate_hz=200, count=1000) as cap:
            assert len(list(cap.framesets(seconds=0.1))) == 20


def test_a_board_of_its_own_beside_a_simulated_rigs_cameras_is_refused_naming_the_fix():
    with open_rig("sim:cameras=2,rate=120") as rig, TriggerBoard.open("sim://") as other:
        with pytest.raises(CaptureError) as err:
            Capture(other, rig.cameras, rate_hz=120, count=120)
        assert rig.board.info.board_id != other.info.board_id
        msg = str(err.value)
        assert "cam0, cam1" in msg and rig.board.info.board_id in msg and other.info.board_id in msg
        assert "open_rig(" in msg and "Capture(rig.board, rig.cameras" in msg
        # The rig's own board is the one: the same cameras capture with it.
        with Capture(rig.board, rig.cameras, rate_hz=120, count=12) as cap:
            assert sum(not fs.missing for fs in cap.framesets()) == 12
