"""Ctrl-C lands wherever the main thread happens to be: the take must lose nothing to it.

A SIGINT is raised from inside the capture loop's own work (feeding a batch of frames to the
assembler, the associator releasing a held frame), the places a real Ctrl-C hits in a few
recordings in a hundred: what was taken from the grab rings must still be placed, and no
camera may be called dropping a frame it delivered.
"""

from __future__ import annotations

import signal

import pytest

from host_sdk.board import TriggerBoard
from host_sdk.cameras import open_camera
from host_sdk.capture import framesets as framesets_mod
from host_sdk.capture.loop import Capture
from host_sdk.io.take import MISSING_DROPPED, Take, TakeWriter
from hw_mocks.rig import SimRig
from sync import online


def interrupt_inside(monkeypatch, owner, name: str, at: int) -> list:
    """Raise SIGINT on the at-th call of owner.name, before the call does its work."""
    orig = getattr(owner, name)
    calls = [0]

    def wrapped(self, *a, **kw):
        calls[0] += 1
        if calls[0] == at:
            signal.raise_signal(signal.SIGINT)
        return orig(self, *a, **kw)

    monkeypatch.setattr(owner, name, wrapped)
    return calls


@pytest.mark.parametrize("owner,name", [(framesets_mod.FrameSetAssembler, "add_batch"),
                                        (online.OnlineAssociator, "_feed")])
def test_ctrl_c_inside_the_loops_work_loses_no_frame(tmp_path, monkeypatch, owner, name):
    with SimRig.from_spec("sim:cameras=3,rate=240", seed=4) as rig:
        board = TriggerBoard.open(rig.board_url)
        cams = [open_camera(f"sim://{n}", rig=rig) for n in rig.camera_names]
        writer = TakeWriter(tmp_path / "i.take", rig={"version": 1}, cameras=rig.camera_names)
        calls = interrupt_inside(monkeypatch, owner, name, at=900)
        got = []
        with board:
            with pytest.raises(KeyboardInterrupt):
                with Capture(board, cams, rate_hz=240, take=writer) as cap:
                    for fs in cap.framesets():
                        got.append(fs)
        stats = cap.stats()
    assert calls[0] > 900
    take = Take.open(tmp_path / "i.take")
    assert take.ended_cleanly and take.stats["interrupted"]
    seqs = [fs.strobe.seq for fs in take.framesets()]
    assert seqs == list(range(len(seqs))) and len(seqs) == len(take.strobes) > 250
    assert [fs.strobe.seq for fs in got] == seqs[:len(got)]
    for n in rig.camera_names:
        assert stats["cameras"][n]["dropped_device"] == 0, stats["cameras"][n]
    dropped = [(s, r) for s, r in take.missing_reasons() if MISSING_DROPPED in r.values()]
    assert dropped == []
