"""Hardware in the loop: the same checks on the cameras MOCAP_RIG_CAMERAS names, or on a sim rig's.

    MOCAP_RIG_CAMERAS=oak://14442C10D13EABCE00,uvc://0 MOCAP_RIG_BOARD=serial:///dev/ttyACM0 \
        python -m pytest -q tests/host_sdk/cameras/test_cameras_hardware.py

Without MOCAP_RIG_CAMERAS the cameras are sim:// ones of a hw_mocks SimRig wired to its mock
board, so this module always runs. Triggered cameras need the board that strobes them.
"""

import os
import time

import numpy as np
import pytest

from host_sdk.board import TriggerBoard
from host_sdk.cameras import CameraDisconnected, open_camera
from hw_mocks.rig import SimRig

pytestmark = pytest.mark.hardware

URLS = [u.strip() for u in os.environ.get("MOCAP_RIG_CAMERAS", "").split(",") if u.strip()]
RATE_HZ = float(os.environ.get("MOCAP_RIG_TEST_RATE", "200"))
STROBES = 200
EXPOSURE_US = 500.0


@pytest.fixture
def rig():
    """(board URL or None, open cameras)."""
    if URLS:
        cams = [open_camera(u) for u in URLS]
        try:
            yield os.environ.get("MOCAP_RIG_BOARD"), cams
        finally:
            for c in cams:
                c.close()
    else:
        with SimRig(cameras=3, rate=RATE_HZ, seed=11) as sim:
            yield sim.board_url, [open_camera(f"sim://{n}", rig=sim) for n in sim.camera_names]


def collect(cams, seconds):
    frames = {c.info.name: [] for c in cams}
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        for c in cams:
            while (f := c.read(0.0)) is not None:
                frames[c.info.name].append(f)
        time.sleep(0.002)
    return frames


def test_cameras_deliver_ordered_frames_on_the_strobes(rig):
    board_url, cams = rig
    triggered = [c.info.name for c in cams if c.info.hardware_sync]
    if triggered and board_url is None:
        pytest.fail(f"{', '.join(triggered)} expose on the strobe: set MOCAP_RIG_BOARD to the board that drives them")
    for c in cams:
        c.configure(exposure_us=EXPOSURE_US, external_trigger=True)
    board = TriggerBoard.open(board_url) if board_url else None
    try:
        if board is not None:
            board.configure(rate_hz=RATE_HZ, count=STROBES)
        t0 = time.monotonic_ns()
        for c in cams:
            c.start()
        if board is not None:
            board.start()
        frames = collect(cams, STROBES / RATE_HZ + 1.0)
        for c in cams:
            c.stop()
        frames_after_stop = collect(cams, 0.3)
        t1 = time.monotonic_ns()
    finally:
        if board is not None:
            board.close()
    period_us = 1e6 / RATE_HZ
    for c in cams:
        got = frames[c.info.name] + frames_after_stop[c.info.name]  # delivered before stop stays readable
        assert got, f"{c.info.url} delivered no frames"
        assert all(f.camera == c.info.name for f in got)
        for f in got:
            assert f.image is None or (f.image.shape == (c.info.height, c.info.width) and f.image.dtype == np.uint8)
        seq = np.array([f.seq for f in got])
        assert np.all(np.diff(seq) > 0), f"{c.info.url}: frame counter not increasing"
        # Device clocks may wrap (sim cam0 starts 2 s before 2**32 µs): steps are positive modulo 2**32.
        dt = np.diff(np.array([f.t_device_us for f in got], dtype=np.int64)) % (1 << 32)
        assert np.all((dt > 0) & (dt < 1 << 31)), f"{c.info.url}: device time went backwards"
        host = np.array([f.t_host_ns for f in got])
        assert t0 <= host.min() and host.max() <= t1 and np.all(np.diff(host) >= 0)
        if c.info.hardware_sync:
            # One exposure per strobe: all (or nearly) of them, spaced by the strobe period.
            assert 0.95 * STROBES <= len(got) <= STROBES, f"{c.info.url}: {len(got)} frames for {STROBES} strobes"
            assert abs(np.median(dt / np.diff(seq)) - period_us) < 0.01 * period_us
    for c in cams:
        c.close()
        with pytest.raises(CameraDisconnected):
            c.read(0.0)
