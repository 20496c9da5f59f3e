"""The simulated rig: spec parsing, and mock cameras exposing on the mock board's strobes."""

import pytest

from host_sdk.board import TriggerBoard
from host_sdk.cameras import CameraError, open_camera
from hw_mocks.rig import RigSpecError, SimRig, parse_fault, parse_rig_spec


def test_specs_parse_and_bad_ones_say_what_is_wrong():
    assert parse_rig_spec("sim") == {}
    assert parse_rig_spec("sim:cameras=8,rate=240") == {"cameras": 8, "rate": 240.0}
    f = parse_fault("delay:cam=3,us=200")
    assert (f.kind, f.camera, f.params["us"]) == ("delay", 3, 200.0)
    with pytest.raises(RigSpecError, match="known: drop"):
        parse_fault("melt:cam=1")
    with pytest.raises(RigSpecError, match="needs rate"):
        parse_fault("drop:cam=1")
    with pytest.raises(RigSpecError, match="is not a number of type float"):
        parse_fault("drop:cam=1,rate=lots")
    with pytest.raises(RigSpecError, match="sim rig takes cameras="):
        parse_rig_spec("sim:lenses=2")
    with pytest.raises(RigSpecError, match="camera 5"):
        SimRig(cameras=2, faults=[parse_fault("drop:cam=5,rate=0.1")])


def test_every_strobe_exposes_every_camera_once():
    with SimRig(cameras=3, rate=240, seed=4) as rig:
        cams = [open_camera(f"sim://{n}", rig=rig) for n in rig.camera_names]
        with pytest.raises(CameraError, match="no such camera"):
            open_camera("sim://cam9", rig=rig)
        with TriggerBoard.open(rig.board_url) as board:
            for c in cams:
                c.start()
            board.configure(rate_hz=240, count=120)
            board.start()
            strobes = list(board.strobes(timeout=1.0))
        frames = {c.info.name: [] for c in cams}
        for c in cams:
            while (f := c.read(0.3)) is not None:
                frames[c.info.name].append(f)
    assert [s.seq for s in strobes] == list(range(120))
    for name, fs in frames.items():
        truth = rig.camera(name).exposures
        assert [k for _, k in truth] == list(range(120))  # ground truth: exposure k on strobe k
        assert [f.seq for f in fs] == [seq for seq, _ in truth]
        # Device clocks wrap at 2**32 µs; successive stamps step by the strobe period.
        steps = [(b.t_device_us - a.t_device_us) % (1 << 32) for a, b in zip(fs, fs[1:])]
        assert all(abs(d - 1e6 / 240) < 10 for d in steps)
