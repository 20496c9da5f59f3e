"""Capture tells the truth about keeping up: a camera whose frames mostly miss their framesets
(here: a detector too slow for the rate holds its grab thread back) is warned of with the
figures within a second of strobes, and the stats say ``timing: "late"``, not "ok"."""

from __future__ import annotations

import logging
import time

import numpy as np

from host_sdk.board import TriggerBoard
from host_sdk.cameras import open_camera
from host_sdk.capture import Capture
from host_sdk.capture.loop import lag_bound_s
from host_sdk.capture.rig import open_rig
from hw_mocks.rig import SimRig
from sync.types import MISSING_HOST_BUFFER, MISSING_TIMEOUT, Detections

RATE = 120.0


def slow_on(camera: str, seconds: float):
    """A detector that finds nothing and takes `seconds` per frame on one camera."""
    def detect(frame) -> Detections:
        if frame.camera == camera:
            time.sleep(seconds)
        return Detections(frame.camera, frame.seq, np.zeros((0, 2)), np.zeros(0), np.zeros(0), np.zeros(0),
                          np.zeros(0, np.uint8))
    return detect


class Warnings(logging.Handler):
    def __init__(self):
        super().__init__(logging.WARNING)
        self.records: list[logging.LogRecord] = []

    def emit(self, record):
        self.records.append(record)


def test_a_detector_slower_than_the_strobes_is_warned_of_and_reported():
    seen = Warnings()
    logging.getLogger("host_sdk.capture").addHandler(seen)
    try:
        with SimRig.from_spec("sim:cameras=2,rate=120", seed=5) as rig:
            board = TriggerBoard.open(rig.board_url)
            cams = [open_camera(f"sim://{n}", rig=rig) for n in rig.camera_names]
            # cam1's frames take 2.5 strobe periods each to detect: it falls further behind every strobe.
            with board, Capture(board, cams, rate_hz=RATE, count=int(2.5 * RATE), ring_size=8,
                                detector=slow_on("cam1", 2.5 / RATE)) as cap:
                got = list(cap.framesets())
            stats = cap.stats()
    finally:
        logging.getLogger("host_sdk.capture").removeHandler(seen)
    behind = [fs.strobe.seq for fs in got if "cam1" in fs.missing]
    assert len(behind) > len(got) / 2  # the premise: most of cam1's framesets went out without it
    late = stats["cameras"]["cam1"]
    assert late["timing"] == "late" and stats["timing"] == "late"
    assert late["missing_timeout"] + late["dropped_host"] > 0
    assert late["lag_s_max"] > 0.1  # its frames reached the loop long after the camera delivered them
    warned = [r for r in seen.records if "cam1 is falling behind" in r.getMessage()]
    assert warned, [r.getMessage() for r in seen.records]
    # Within a second of strobes of the first frameset it missed, counted in strobes (not wall time).
    first_missed = min(fs.strobe.seq for fs in got if "cam1" in fs.missing)
    assert late["first_late_seq"] - first_missed <= RATE
    assert f"to strobe {late['first_late_seq']}" in warned[0].getMessage()
    assert not [r for r in seen.records if "cam0 is falling behind" in r.getMessage()]
    assert stats["cameras"]["cam0"]["timing"] == "ok"


def test_reasons_that_count_as_falling_behind():
    from host_sdk.capture.health import BEHIND_REASONS, TimingMonitor
    assert set(BEHIND_REASONS) == {MISSING_TIMEOUT, MISSING_HOST_BUFFER}
    mon = TimingMonitor(["a", "b"], rate_hz=40, deadline_s=0.5)  # a window of 20 framesets
    for seq in range(20):  # a: exactly half missed, not behind; b: all shed by the host's ring
        mon.frameset_out(seq, {"b": MISSING_HOST_BUFFER, **({"a": MISSING_TIMEOUT} if seq % 2 else {})}, {})
    s = mon.stats()
    assert s["a"]["timing"] == "ok" and s["a"]["worst_fraction"] == 0.5
    assert s["b"]["timing"] == "late" and s["b"]["first_late_seq"] == 19  # the first full window


def test_a_rendered_simulated_scene_is_waited_for_on_its_own_clock():
    with open_rig("sim:cameras=2,rate=60,scene=walk") as rig:
        assert all(c.info.lags_real_time for c in rig.cameras)
        cap = Capture(rig.board, rig.cameras, rate_hz=60, count=120)
        assert cap.lagging == rig.camera_names
        assert cap.deadline_s < 2.0  # the rate's own: the lag is absorbed by the cameras' clock, not the deadline
        assert cap.params.strobe_memory_s >= lag_bound_s(2.0)  # frames that far behind still find their strobe
    with open_rig("sim:cameras=2,rate=60") as rig:  # nothing rendered: the wall clock rules
        assert not any(c.info.lags_real_time for c in rig.cameras)
        assert Capture(rig.board, rig.cameras, rate_hz=60, count=120).lagging == []


def test_the_detector_steps_at_the_capture_rate_unless_told():
    from host_sdk.track import KalmanModel, TrackParams
    from host_sdk.vision import RigDetector

    with open_rig("sim:cameras=1,rate=240") as rig:
        plain, told = RigDetector(), RigDetector(track=TrackParams(model=KalmanModel(dt=1 / 50)))
        assert plain.track.model.dt == 1 / 120  # the tracker's own default, before any capture
        Capture(rig.board, rig.cameras, rate_hz=240, detector=plain)
        Capture(rig.board, rig.cameras, rate_hz=240, detector=told)
    assert plain.track.model.dt == 1 / 240
    assert told.track.model.dt == 1 / 50
