"""The capture loop on the simulated rig, checked against the mock cameras' ground truth.

MockCamera.exposures holds (frame seq, strobe k) for every exposure, delivered or not: a
frame placed under strobe s must have been exposed by strobe s, and a camera missing from
a frameset must have had that exposure lost (or be unplugged).
"""

import threading

import cv2
import numpy as np
import pytest

from host_sdk.board import TriggerBoard
from host_sdk.cameras import open_camera
from host_sdk.capture import Capture
from host_sdk.io.take import (EXTRA_LATE, MISSING_DISCONNECTED, MISSING_DROPPED, MISSING_HOST_BUFFER, MISSING_TIMEOUT,
                              Take, TakeWriter)
from hw_mocks.render import Sensor, SpotRenderer
from hw_mocks.rig import SimRig
from sync.types import Detections


def open_rig(rig):
    board = TriggerBoard.open(rig.board_url)
    cams = [open_camera(f"sim://{n}", rig=rig) for n in rig.camera_names]
    return board, cams


def check_against_truth(rig, framesets, names):
    """Every placed frame was exposed by its frameset's strobe; returns {camera: truth seq -> k}."""
    truth = {n: dict(rig.camera(n).exposures) for n in names}
    for fs in framesets:
        for n, f in fs.frames.items():
            assert f.camera == n
            assert truth[n][f.seq] == fs.strobe.seq, f"{n} frame {f.seq} under strobe {fs.strobe.seq}"
        assert set(fs.frames) | set(fs.missing) == set(names) and not set(fs.frames) & set(fs.missing)
    return truth


def test_eight_cameras_240hz_10s_with_a_dropping_camera(tmp_path):
    with SimRig.from_spec("sim:cameras=8,rate=240", faults=["drop:cam=2,rate=0.05"], seed=3) as rig:
        board, cams = open_rig(rig)
        names = rig.camera_names
        writer = TakeWriter(tmp_path / "t.take", rig={"version": 1, "sim": "sim:cameras=8,rate=240"}, cameras=names)
        # A generous deadline: this checks placement and accounting, and a loaded 2-core machine
        # can stall the simulator's threads for longer than the default 0.7 s (late frames have
        # their own test).
        with board, Capture(board, cams, rate_hz=240, count=2400, take=writer, deadline_s=5.0) as cap:
            got = list(cap.framesets())
        stats = cap.stats()
        truth = check_against_truth(rig, got, names)
        mocks = {n: rig.camera(n) for n in names}
    assert [fs.strobe.seq for fs in got] == list(range(2400))  # one per strobe, in order
    for n in names:
        exposed = {k for _, k in mocks[n].exposures}
        assert exposed == set(range(2400))
        placed = {fs.strobe.seq for fs in got if n in fs.frames}
        # The mock knows which exposures it lost: exactly those strobes are missing.
        delivered = {truth[n][s] for s in {f.seq for f in _frames_of(got, n)}}
        assert placed == delivered
        c = stats["cameras"][n]
        assert c["delivered"] == mocks[n].delivered and c["placed"] == len(placed)
        assert c["dropped_device"] == mocks[n].dropped == 2400 - len(placed)
        assert c["dropped_host"] == c["late"] == c["unexpected"] == c["duplicate"] == 0
        if n != "cam2":
            assert len(placed) == 2400
    assert 60 < mocks["cam2"].dropped < 180  # 5 % of 2400: the fault did bite
    assert stats["complete_framesets"] == 2400 - mocks["cam2"].dropped

    take = Take.open(tmp_path / "t.take")
    assert take.ended_cleanly and not take.truncated
    back = list(take.framesets())
    assert [(b.strobe, b.frames, b.missing) for b in back] == [(g.strobe, g.frames, g.missing) for g in got]
    reasons = dict(take.missing_reasons())
    assert {r for m in reasons.values() for r in m.values()} == {MISSING_DROPPED}
    info = take.info()
    assert info["framesets"] == 2400 and info["cameras"]["cam2"]["missing"] == mocks["cam2"].dropped
    assert info["complete_framesets"] == stats["complete_framesets"]


def _frames_of(framesets, name):
    return [fs.frames[name] for fs in framesets if name in fs.frames]


def test_unplugged_camera_mid_take_leaves_a_gap_and_the_others_go_on(tmp_path):
    events = []
    with SimRig.from_spec("sim:cameras=4,rate=240", seed=5) as rig:
        board, cams = open_rig(rig)
        names = rig.camera_names
        writer = TakeWriter(tmp_path / "u.take", rig={"version": 1}, cameras=names)
        got = []
        with board, Capture(board, cams, rate_hz=240, count=600, take=writer, on_event=events.append) as cap:
            for fs in cap.framesets():
                got.append(fs)
                if fs.strobe.seq == 300:
                    threading.Thread(target=rig.camera("cam1").close).start()  # unplugged
        check_against_truth(rig, got, names)
        status = cap.status
    assert status == {"cam0": "ok", "cam1": "disconnected", "cam2": "ok", "cam3": "ok"}
    assert [fs.strobe.seq for fs in got] == list(range(600))
    for n in ("cam0", "cam2", "cam3"):
        assert all(n in fs.frames for fs in got)
    have = [fs.strobe.seq for fs in got if "cam1" in fs.frames]
    # Whole up to the unplug, which came when frameset 300 went out: at most a deadline (0.7 s) later.
    assert have == list(range(have[-1] + 1)) and 300 <= have[-1] < 300 + 240
    gone = [e for e in events if e["kind"] == "disconnected"]
    assert len(gone) == 1 and gone[0]["camera"] == "cam1" and "closed" in gone[0]["error"]

    take = Take.open(tmp_path / "u.take")
    reasons = dict(take.missing_reasons())
    after = [s for s in range(have[-1] + 1, 600)]
    # Frames in flight when it went never came: not the device's drops (it did not skip them) but
    # timeouts; from its disconnect on, all are "disconnected".
    assert all(reasons[s]["cam1"] in (MISSING_DISCONNECTED, MISSING_TIMEOUT) for s in after)
    assert cap.stats()["cameras"]["cam1"]["dropped_device"] == 0
    assert all(reasons[s]["cam1"] == MISSING_DISCONNECTED for s in after if s >= gone[0]["strobe_seq"])
    info = take.info()
    assert info["cameras"]["cam1"]["gap_ranges"] == [[have[-1] + 1, 599]]
    assert [e["kind"] for e in info["cameras"]["cam1"]["events"]] == ["locked", "disconnected"]
    assert take.stats["cameras"]["cam1"]["status"] == "disconnected"


def test_slow_consumer_sheds_payload_counts_it_as_host_loss_and_keeps_association(tmp_path):
    with SimRig.from_spec("sim:cameras=2,rate=240", seed=7) as rig:
        board, cams = open_rig(rig)
        got = []
        writer = TakeWriter(tmp_path / "s.take", rig={"version": 1}, cameras=rig.camera_names)
        with board, Capture(board, cams, rate_hz=240, count=360, ring_size=8, take=writer) as cap:
            for fs in cap.framesets():
                got.append(fs)
                if fs.strobe.seq == 100:
                    threading.Event().wait(0.3)  # the consumer stalls: ~70 frames per camera pile up
        check_against_truth(rig, got, rig.camera_names)
        stats = cap.stats()
    assert [fs.strobe.seq for fs in got] == list(range(360))
    for n in rig.camera_names:
        c = stats["cameras"][n]
        assert c["shed"] > 30 and c["dropped_host"] == c["shed"] and c["dropped_device"] == 0
        assert c["placed"] + c["shed"] == 360 == c["delivered"]
        assert sum(n not in fs.frames for fs in got) == c["shed"]
    reasons = [r for _, m in Take.open(tmp_path / "s.take").missing_reasons() for r in m.values()]
    assert reasons and set(reasons) == {MISSING_HOST_BUFFER}


class Spots:
    """Renders one spot whose position encodes the strobe: a frame under the wrong strobe shows."""

    sensor = Sensor(96, 64)

    def __init__(self):
        self.r = SpotRenderer(self.sensor, noise_seed=1)

    @staticmethod
    def where(k):
        return np.array([10.0 + (k % 70) * 1.1, 8.0 + (k % 40) * 1.2])

    def __call__(self, k, start_ns, end_ns, period_ns, rng):
        return self.r.render(self.where(k)[None, None, :], np.array([4000.0]), 1.3, rng)


def detect(frame):
    """A plain blob detector (threshold, components, intensity-weighted centroid) for the test."""
    img = frame.image
    mask = (img > 40).astype(np.uint8)
    n, lab, st, _ = cv2.connectedComponentsWithStats(mask)
    xy, size, peak = [], [], []
    w = np.clip(img.astype(np.float64) - 6.0, 0, None)
    ys, xs = np.mgrid[:img.shape[0], :img.shape[1]]
    for i in range(1, n):
        m = lab == i
        xy.append([(w[m] * xs[m]).sum() / w[m].sum(), (w[m] * ys[m]).sum() / w[m].sum()])
        size.append(st[i, cv2.CC_STAT_AREA])
        peak.append(img[m].max())
    k = len(xy)
    return Detections(frame.camera, frame.seq, np.array(xy).reshape(k, 2), np.array(size, float),
                      np.array(peak, float), np.ones(k), np.zeros(k, np.uint8))


def test_detections_and_raw_frames_go_into_framesets_and_the_take(tmp_path):
    with SimRig.from_spec("sim:cameras=2,rate=120", seed=2, render=Spots()) as rig:
        board, cams = open_rig(rig)
        writer = TakeWriter(tmp_path / "d.take", rig={"version": 1}, cameras=rig.camera_names)
        with board, Capture(board, cams, rate_hz=120, count=120, take=writer, detector=detect, raw=True) as cap:
            got = list(cap.framesets())
    assert len(got) == 120
    for fs in got:
        for n in fs.frames:
            d = fs.detections[n]
            assert d.seq == fs.frames[n].seq and d.xy.shape == (1, 2)
            # The spot drawn for strobe k is found where strobe k put it: right frame, right strobe
            # (a threshold centroid is good to ~0.1 px; neighbouring strobes are >= 1.1 px apart).
            np.testing.assert_allclose(d.xy[0], Spots.where(fs.strobe.seq), atol=0.3)
    back = list(Take.open(tmp_path / "d.take").framesets())
    assert len(back) == 120
    for a, b in zip(back, got):
        assert a.frames.keys() == b.frames.keys()
        for n in b.frames:
            np.testing.assert_array_equal(a.frames[n].image, b.frames[n].image)
            np.testing.assert_array_equal(a.detections[n].xy, b.detections[n].xy)


def test_ctrl_c_in_the_callers_loop_stops_threads_and_flushes_the_take(tmp_path):
    with SimRig.from_spec("sim:cameras=3,rate=240", seed=9) as rig:
        board, cams = open_rig(rig)
        writer = TakeWriter(tmp_path / "c.take", rig={"version": 1}, cameras=rig.camera_names)
        got = []
        with board:
            with pytest.raises(KeyboardInterrupt):
                with Capture(board, cams, rate_hz=240, take=writer) as cap:  # no count: runs until stopped
                    for fs in cap.framesets():
                        got.append(fs)
                        if len(got) == 200:
                            raise KeyboardInterrupt
            assert not any(g.is_alive() for g in cap.grabbers)
            assert board.status().state == "IDLE"
    take = Take.open(tmp_path / "c.take")
    assert take.ended_cleanly and take.stats["interrupted"]
    seqs = [fs.strobe.seq for fs in take.framesets()]
    assert seqs == list(range(len(seqs))) and len(seqs) >= 200  # in flight ones flushed too
    assert seqs[:200] == [fs.strobe.seq for fs in got]
    assert len(seqs) == len(take.strobes)  # every strobe the board sent has its frameset


def test_framesets_decided_together_all_reach_the_take_when_the_caller_stops_midway(tmp_path):
    # The caller stalls, so that the next step decides many framesets at once, and is interrupted
    # after taking the first of them: the rest of that batch must reach the take all the same.
    with SimRig.from_spec("sim:cameras=2,rate=240", seed=4) as rig:
        board, cams = open_rig(rig)
        writer = TakeWriter(tmp_path / "s.take", rig={"version": 1}, cameras=rig.camera_names)
        got = []
        with board:
            with pytest.raises(KeyboardInterrupt):
                with Capture(board, cams, rate_hz=240, take=writer) as cap:
                    for fs in cap.framesets():
                        got.append(fs)
                        if len(got) == 100:
                            threading.Event().wait(0.3)  # ~70 strobes' framesets become due meanwhile
                        if len(got) == 101:
                            raise KeyboardInterrupt
    seqs = [fs.strobe.seq for fs in Take.open(tmp_path / "s.take").framesets()]
    assert seqs == list(range(len(seqs))) and len(seqs) > 150


def test_frames_later_than_the_deadline_are_kept_as_late_never_placed_wrong(tmp_path):
    # For 0.5 s, 1.5 s into the run, every frame reaches the host 0.9 s late: past the 0.7 s deadline.
    with SimRig.from_spec("sim:cameras=2,rate=240", faults=["host-latency:ms=900"], seed=11) as rig:
        board, cams = open_rig(rig)
        writer = TakeWriter(tmp_path / "l.take", rig={"version": 1}, cameras=rig.camera_names)
        with board, Capture(board, cams, rate_hz=240, count=720, take=writer) as cap:
            got = list(cap.framesets())
        truth = check_against_truth(rig, got, rig.camera_names)
        stats = cap.stats()
    assert cap.deadline_s < 0.9
    assert [fs.strobe.seq for fs in got] == list(range(720))
    take = Take.open(tmp_path / "l.take")
    for i, n in enumerate(rig.camera_names):
        c = stats["cameras"][n]
        assert 60 < c["late"] == c["missing"]  # each frame that missed its frameset came, late
        assert c["dropped_device"] == 0 and c["placed"] + c["late"] == 720
        assert take.info()["cameras"][n]["missing_by_reason"]["late"] == c["late"]
        late = take.frames(n)
        late = late[late["extra"] == EXTRA_LATE]
        assert len(late) == c["late"]
        # Kept with the strobe the associator gave it: the one that exposed it.
        assert all(truth[n][int(f["seq"])] == int(f["strobe_seq"]) for f in late)
    # Every frame came, late: each went out missing at its deadline, never as a device drop.
    reasons = {r for _, m in take.missing_reasons() for r in m.values()}
    assert reasons == {MISSING_TIMEOUT}


def test_free_running_camera_is_never_waited_for_nor_placed():
    with SimRig.from_spec("sim:cameras=2,rate=240", faults=["freerun:cam=1,hz=180"], seed=11) as rig:
        board, cams = open_rig(rig)
        with board, Capture(board, cams, rate_hz=240, count=360) as cap:
            got = list(cap.framesets())
        check_against_truth(rig, got, rig.camera_names)
        stats = cap.stats()["cameras"]
    assert all("cam0" in fs.frames and fs.missing == ("cam1",) for fs in got)
    c = stats["cam1"]
    assert c["sync"] == "other_rate" and c["placed"] == 0 and c["unexpected"] == c["delivered"] > 180
    assert c["missing_unsynced"] > 250  # after the associator saw it: no frameset waits for it
    assert c["missing_unsynced"] + c["missing_timeout"] == 360


def test_board_unplugged_mid_take_ends_the_take_cleanly(tmp_path):
    with SimRig.from_spec("sim:cameras=2,rate=240", seed=12) as rig:
        board, cams = open_rig(rig)
        writer = TakeWriter(tmp_path / "b.take", rig={"version": 1}, cameras=rig.camera_names)
        got = []
        with board, Capture(board, cams, rate_hz=240, count=480, take=writer) as cap:
            for fs in cap.framesets():  # no exception leaves the loop
                got.append(fs)
                if fs.strobe.seq == 200:
                    threading.Thread(target=rig.board.close).start()  # the board's cable comes out
        check_against_truth(rig, got, rig.camera_names)
    assert cap.board_error and "unplugged" in cap.board_error
    assert [fs.strobe.seq for fs in got] == list(range(cap.strobes_received)) and 200 < len(got) < 480
    take = Take.open(tmp_path / "b.take")
    assert take.ended_cleanly and take.stats["board_error"] == cap.board_error and len(take) == len(got)
    assert any(e["kind"] == "board_error" for e in take.events)


@pytest.mark.parametrize("rate, count", [(240, 40), (30, 20)])
def test_take_shorter_than_the_associators_lock_places_every_frame(rate, count):
    # Fewer strobes than SyncParams.acquire_frames (64): the associator locks only at finish(),
    # so no frameset may go out by deadline before it (they all went out "timeout", frames LATE).
    with SimRig.from_spec(f"sim:cameras=2,rate={rate}", seed=5) as rig:
        board, cams = open_rig(rig)
        with board, Capture(board, cams, rate_hz=rate, count=count) as cap:
            got = list(cap.framesets())
        check_against_truth(rig, got, rig.camera_names)
        stats = cap.stats()
        exposed = {n: {k for _, k in rig.camera(n).exposures} for n in rig.camera_names}
    assert [fs.strobe.seq for fs in got] == list(range(count))
    for n in rig.camera_names:
        assert exposed[n] == set(range(count))
        assert stats["cameras"][n]["late"] == 0 and stats["cameras"][n]["placed"] == count
    assert stats["complete_framesets"] == count
