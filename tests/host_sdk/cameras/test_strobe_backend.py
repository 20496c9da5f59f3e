"""A third-party camera backend, end to end through public names only: installed as a plugin
(its own dist-info on sys.path), built on BufferedCamera, named in a rig file, triggered by
the board's strobes through TriggerBoard.add_strobe_listener, captured beside the capture
loop's own use of the strobes. Ground truth: the backend exposes on every strobe it hears, so
every frameset is complete and each frame carries its strobe's board time."""

from __future__ import annotations

import importlib
import sys
import textwrap
import threading

import pytest

from host_sdk.board import TriggerBoard
from host_sdk.cameras import BufferedCamera, CameraDisconnected, CameraInfo
from host_sdk.capture import Capture
from host_sdk.capture.rig import open_rig
from sync.types import Frame

PLUGIN = '''
"""A software-triggered camera: it exposes when the trigger board strobes."""
import time

import numpy as np

from host_sdk.cameras import BufferedCamera, CameraInfo
from sync.types import Frame

EXPOSURE_US = 250


class StrobeCamera(BufferedCamera):
    def __init__(self, url):
        name = url.split("://", 1)[1]
        super().__init__(CameraInfo(name, url, 16, 8, hardware_sync=True, model="Strobe 1"))
        self.count = 0
        self.remove = None

    def attach_board(self, board):
        self.remove = board.add_strobe_listener(self.on_strobe)

    def on_strobe(self, strobe):
        if self.deliver(Frame(self.info.name, self.count, strobe.t_board_us + EXPOSURE_US, time.monotonic_ns(),
                              np.full((8, 16), strobe.seq % 256, np.uint8))):
            self.count += 1

    def on_close(self):
        if self.remove is not None:
            self.remove()


def open_camera(url, **kw):
    return StrobeCamera(url)
'''

RATE = 120.0


@pytest.fixture
def strobecam(tmp_path, monkeypatch):
    (tmp_path / "mocap_strobecam.py").write_text(textwrap.dedent(PLUGIN))
    info = tmp_path / "mocap_strobecam-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: mocap-strobecam\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[mocap_rig.cameras]\nstrobecam = mocap_strobecam:open_camera\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    importlib.invalidate_caches()
    yield tmp_path
    sys.modules.pop("mocap_strobecam", None)


def test_a_plugin_camera_in_a_rig_file_is_triggered_by_the_boards_strobes(strobecam, tmp_path):
    (tmp_path / "rig.toml").write_text(
        'version = 1\n[board]\nurl = "sim://"\nrate_hz = 120.0\n'
        '[[cameras]]\nname = "left"\nurl = "strobecam://left"\n[[cameras]]\nname = "right"\nurl = "strobecam://right"\n')
    n = int(RATE)
    with open_rig(tmp_path / "rig.toml") as rig:
        assert [type(c).__module__ for c in rig.cameras] == ["mocap_strobecam"] * 2
        with Capture(rig.board, rig.cameras, rate_hz=rig.rate_hz, count=n) as cap:
            got = list(cap.framesets())
        stats = cap.stats()
    assert [fs.strobe.seq for fs in got] == list(range(n))
    assert stats["complete_framesets"] == n and stats["timing"] == "ok"
    for fs in got:
        for name in ("left", "right"):
            f = fs.frames[name]
            assert f.t_device_us == fs.strobe.t_board_us + 250  # exposed on this strobe
            assert int(f.image[0, 0]) == fs.strobe.seq % 256


def test_several_listeners_each_hear_every_strobe_beside_the_consumer():
    with TriggerBoard.open("sim://") as board:
        heard: list[list[int]] = [[], []]
        consumed: list[int] = []
        done = threading.Event()
        remove = [board.add_strobe_listener(lambda s, i=i: heard[i].append(s.seq)) for i in range(2)]
        board.add_strobe_listener(lambda s: 1 / 0)  # a broken listener is logged, the others go on
        board.on_strobe(lambda s: (consumed.append(s.seq), s.seq == 59 and done.set()))
        board.configure(rate_hz=240, count=60)
        board.start()
        assert done.wait(10)
        remove[1]()
        board.remove_strobe_listener(remove)  # never added: no error
    assert heard[0] == heard[1] == consumed == list(range(60))


def test_buffered_camera_queues_drops_oldest_and_reports_a_disconnect():
    cam = BufferedCamera(CameraInfo("c", "x://c", 4, 4, hardware_sync=False), max_frames=2)
    f = [Frame("c", i, i, i) for i in range(3)]
    assert not cam.deliver(f[0])  # not started: discarded
    cam.start()
    assert all(cam.deliver(x) for x in f)
    assert cam.dropped == 1 and cam.read(0.0) == f[1] and cam.read(0.0) == f[2] and cam.read(0.01) is None
    cam.deliver(f[0])
    cam.disconnect("unplugged")
    assert cam.read(0.0) == f[0]  # what came before the disconnect is still read
    with pytest.raises(CameraDisconnected, match="unplugged"):
        cam.read(0.1)
    cam.close()
    with pytest.raises(CameraDisconnected):
        cam.start()
