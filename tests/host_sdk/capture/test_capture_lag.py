"""Cameras that fall behind real time: their frames come late in wall time but keep their
modelled stamps (as the simulated rig's cameras do when rendering a scene is slower than
real time). A late frame is placed if it beats its deadline, kept as LATE if not, and never
counted as a device drop: only a frame the camera really skipped is one.

Truth: MockCamera.exposures (frame seq, strobe k); the lagging wrapper records every frame
the mock delivered, so the exposures it lost are known exactly.
"""

import collections
import time

from host_sdk.board import TriggerBoard
from host_sdk.cameras import open_camera
from host_sdk.capture import Capture
from host_sdk.io.take import EXTRA_LATE, MISSING_DROPPED, MISSING_TIMEOUT, Take, TakeWriter
from hw_mocks.rig import SimRig


class LaggingCamera:
    """A camera whose frames reach the reader later and later: frame f is handed on at
    f.t_host_ns + slowdown x (f.t_host_ns - first frame's t_host_ns), stamps unchanged."""

    def __init__(self, camera, slowdown: float):
        self._cam = camera
        self.info = camera.info
        self.slowdown = slowdown
        self._held: collections.deque = collections.deque()
        self._t0: int | None = None
        self.received: list = []  # every frame the device delivered, read or not
        self.handed: list = []    # the frames read from this wrapper
        self.max_lag_ns = 0       # longest a frame came after its stamp

    def __getattr__(self, name):  # configure, start, stop, close: the camera's own
        return getattr(self._cam, name)

    def _due_ns(self, f) -> int:
        return f.t_host_ns + round(self.slowdown * (f.t_host_ns - self._t0))

    def read(self, timeout: float):
        end = time.monotonic_ns() + round(timeout * 1e9)
        while True:
            now = time.monotonic_ns()
            if self._held and self._due_ns(self._held[0]) <= now:
                f = self._held.popleft()
                self.handed.append(f)
                self.max_lag_ns = max(self.max_lag_ns, now - f.t_host_ns)
                return f
            wait_ns = end - now
            if self._held:
                wait_ns = min(wait_ns, self._due_ns(self._held[0]) - now)
            f = self._cam.read(max(wait_ns, 0) / 1e9)
            if f is not None:
                if self._t0 is None:
                    self._t0 = f.t_host_ns
                self._held.append(f)
                self.received.append(f)
            elif time.monotonic_ns() >= end:
                return None


def run_lagging(tmp_path, *, deadline_s: float, count: int = 240, slowdown: float = 1.0):
    with SimRig.from_spec("sim:cameras=4,rate=120", faults=["drop:cam=1,rate=0.05"], seed=7) as rig:
        board = TriggerBoard.open(rig.board_url)
        cams = [LaggingCamera(open_camera(f"sim://{n}", rig=rig), slowdown) for n in rig.camera_names]
        writer = TakeWriter(tmp_path / "lag.take", rig={"version": 1}, cameras=rig.camera_names)
        with board, Capture(board, cams, rate_hz=120, count=count, take=writer, deadline_s=deadline_s) as cap:
            got = list(cap.framesets())
        truth = {n: dict(rig.camera(n).exposures) for n in rig.camera_names}
        stats = cap.stats()
    return got, truth, {c.info.name: c for c in cams}, stats, Take.open(tmp_path / "lag.take")


def lost_by_device(truth: dict, cam: LaggingCamera) -> set:
    """Strobes whose exposure the device lost, up to the last strobe it delivered a frame for."""
    delivered = {f.seq for f in cam.received}
    last = max(truth[f.seq] for f in cam.handed)
    return {k for seq, k in truth.items() if seq not in delivered and k < last}


def test_lagging_cameras_with_a_long_deadline_have_every_frame_placed(tmp_path):
    # 2 s of strobes; the cameras' frames come at half speed: the last ones 2 s late.
    got, truth, cams, stats, take = run_lagging(tmp_path, deadline_s=6.0)
    assert [fs.strobe.seq for fs in got] == list(range(240))
    for n, cam in cams.items():
        placed = {fs.strobe.seq: fs.frames[n] for fs in got if n in fs.frames}
        assert all(truth[n][f.seq] == s for s, f in placed.items()), n
        c = stats["cameras"][n]
        lost = lost_by_device(truth[n], cam)
        # every frame the camera delivered reached its frameset, however late in wall time
        assert len(cam.handed) == len(cam.received) == c["delivered"] == c["placed"] == len(placed)
        assert set(placed) | lost == set(range(240)), n
        assert c["dropped_device"] == len(lost) and c["late"] == c["missing_timeout"] == 0, (n, c)
        missing = {s: m[n] for s, m in take.missing_reasons() if n in m}
        assert set(missing) == lost and set(missing.values()) <= {MISSING_DROPPED}
    assert len(lost_by_device(truth["cam1"], cams["cam1"])) > 3  # the drop fault did bite
    assert all(c.max_lag_ns > 1.5e9 for c in cams.values())  # and the last frames came seconds behind their stamps


def test_frames_later_than_the_deadline_are_late_never_device_drops(tmp_path):
    # Same lag, a 1.2 s deadline: the frames of the first second make it (the lock takes 64 frames,
    # ~1.1 s of wall time at half speed), the later ones miss their framesets.
    got, truth, cams, stats, take = run_lagging(tmp_path, deadline_s=1.2)
    assert [fs.strobe.seq for fs in got] == list(range(240))
    late_frames = {n: take.frames(n) for n in cams}
    for n, cam in cams.items():
        c = stats["cameras"][n]
        placed = {fs.strobe.seq: fs.frames[n] for fs in got if n in fs.frames}
        assert all(truth[n][f.seq] == s for s, f in placed.items()), n
        late = late_frames[n][late_frames[n]["extra"] == EXTRA_LATE]
        assert all(truth[n][int(f["seq"])] == int(f["strobe_seq"]) for f in late)  # kept under their strobe
        assert 40 < c["late"] == len(late) and c["placed"] > 60, (n, c)
        # each frame read either made its frameset or is kept late (or was read as the take closed)
        assert c["placed"] + c["late"] == c["delivered"] == len(cam.handed) - c["after_end"], (n, c)
        # Drops are the device's only: a frame that missed its deadline, or never came before the
        # take ended, is not one.
        assert c["dropped_device"] == len(lost_by_device(truth[n], cam)), (n, c)
        missing = {s: m[n] for s, m in take.missing_reasons() if n in m}
        # (a drop the camera's later frames showed only after its frameset went out left it by timeout)
        assert {s for s, why in missing.items() if why == MISSING_DROPPED} <= lost_by_device(truth[n], cam)
        assert set(missing.values()) <= {MISSING_DROPPED, MISSING_TIMEOUT}
        assert c["missing"] == 240 - c["placed"]


def run_rendered(monkeypatch, *, deadline_s: float | None, slowdown: float, count: int = 240):
    """Two cameras that say they lag real time (as a rendered scene's do), handed on `slowdown`
    times slower than real time, with the associator's strobe memory cut to ~2 deadlines:
    the lag then outruns the memory deterministically, whatever the machine's load."""
    import dataclasses

    import host_sdk.capture.loop as loop
    from sync.camclock import SyncParams

    monkeypatch.setattr(loop, "LAG_MARGIN_S", 0.3)
    monkeypatch.setattr(loop, "LAG_FACTOR", 0.0)
    seen = []
    with SimRig.from_spec("sim:cameras=2,rate=120", seed=3) as rig:
        board = TriggerBoard.open(rig.board_url)
        cams = [LaggingCamera(open_camera(f"sim://{n}", rig=rig), slowdown) for n in rig.camera_names]
        for c in cams:
            c.info = dataclasses.replace(c.info, lags_real_time=True)
        with board, Capture(board, cams, rate_hz=120, count=count, deadline_s=deadline_s, on_event=seen.append,
                            params=SyncParams(strobe_memory_s=0.5)) as cap:
            memory_s = cap.params.strobe_memory_s
            got = list(cap.framesets())
        truth = {n: dict(rig.camera(n).exposures) for n in rig.camera_names}
        stats = cap.stats()
    return got, truth, {c.info.name: c for c in cams}, stats, seen, memory_s


def test_a_camera_lagging_far_past_the_strobe_memory_keeps_its_lock_and_every_frame(monkeypatch):
    # 2 s of strobes handed on at a quarter of real time: the last frames come 6 s behind, past the
    # 2.5 s of strobes the associator keeps (evicted a second at a time). Its time follows the
    # camera's frames, not the wall clock, so no strobe is given up before its frame came (on the
    # wall clock: the lock lost after ~1.2 s of strobes, the rest of the take unplaced).
    got, truth, cams, stats, events, memory_s = run_rendered(monkeypatch, deadline_s=None, slowdown=3.0)
    assert memory_s < 3.0
    assert [fs.strobe.seq for fs in got] == list(range(240))
    assert not [e for e in events if e["kind"] not in ("locked",)], events
    for n, cam in cams.items():
        assert cam.max_lag_ns > 1e9 * (memory_s + 2)  # the premise: frames came later than strobes are kept
        placed = {fs.strobe.seq: fs.frames[n] for fs in got if n in fs.frames}
        assert all(truth[n][f.seq] == s for s, f in placed.items()), n
        assert set(placed) == set(range(240)), n
        c = stats["cameras"][n]
        assert c["status"] == "ok" and c["placed"] == c["delivered"] == 240 and c["unexpected"] == 0, c
        assert c["beyond_memory"] == 0 and c["behind_s_max"] < memory_s
    assert stats["complete_framesets"] == 240 and stats["timing"] == "ok"


def test_frames_further_behind_the_strobes_than_their_memory_make_the_take_late(monkeypatch):
    # A 0.3 s deadline keeps strobes 0.9 s; the strobes run up to 1.5 s ahead of the frames
    # handed on at a quarter of real time: the take says "late", with the figures and a warning.
    import logging

    records = []

    class Keep(logging.Handler):
        def emit(self, record):
            records.append(record.getMessage())

    h = Keep(logging.WARNING)
    logging.getLogger("host_sdk.capture").addHandler(h)
    try:
        got, truth, cams, stats, events, memory_s = run_rendered(monkeypatch, deadline_s=0.3, slowdown=3.0)
    finally:
        logging.getLogger("host_sdk.capture").removeHandler(h)
    assert abs(memory_s - 0.9) < 1e-9
    assert stats["timing"] == "late"
    for n in cams:
        c = stats["cameras"][n]
        assert c["timing"] == "late" and c["beyond_memory"] > 0 and c["behind_s_max"] > memory_s, c
        assert c["dropped_device"] == 0, c  # the host fell behind, not the camera
        assert any(f"camera {n} is " in r and "behind the strobes" in r for r in records), records


def test_frames_behind_the_strobe_memory_are_counted_from_their_stamps():
    from host_sdk.capture.health import TimingMonitor

    mon = TimingMonitor(["a", "b"], rate_hz=40, deadline_s=0.5, memory_s=2.0)
    mon.frames_drained("a", [0, 500_000_000, 1_000_000_000], now_ns=9_000_000_000, rig_ns=2_600_000_000)
    mon.frames_drained("b", [1_000_000_000], now_ns=9_000_000_000, rig_ns=2_600_000_000)
    s = mon.stats()
    assert s["a"]["beyond_memory"] == 2 and s["a"]["timing"] == "late" and s["a"]["behind_s_max"] == 2.6
    assert s["b"]["beyond_memory"] == 0 and s["b"]["timing"] == "ok" and s["b"]["lag_s_max"] == 8.0
