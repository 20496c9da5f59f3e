"""Issue 17: a second Ctrl-C while the capture flushes the take waits until every strobe has its
frameset, and the take's END record says it came; an --out path under a file says so."""

from __future__ import annotations

import signal

import pytest

from host_sdk.board import TriggerBoard
from host_sdk.cameras import open_camera
from host_sdk.cli.main import main
from host_sdk.capture.loop import Capture
from host_sdk.io.take import Take, TakeWriter
from hw_mocks.rig import SimRig


def test_a_second_ctrl_c_while_flushing_still_writes_every_frameset(tmp_path, monkeypatch):
    real_stop = Capture.stop

    def stop_then_ctrl_c(self):
        real_stop(self)
        signal.raise_signal(signal.SIGINT)  # the second Ctrl-C: frames of the last strobes are still in flight

    monkeypatch.setattr(Capture, "stop", stop_then_ctrl_c)
    with SimRig.from_spec("sim:cameras=3,rate=240", seed=5) as rig:
        board = TriggerBoard.open(rig.board_url)
        cams = [open_camera(f"sim://{n}", rig=rig) for n in rig.camera_names]
        writer = TakeWriter(tmp_path / "d.take", rig={"version": 1}, cameras=rig.camera_names)
        got = 0
        with board:
            with pytest.raises(KeyboardInterrupt):
                with Capture(board, cams, rate_hz=240, take=writer) as cap:
                    for _ in cap.framesets():
                        got += 1
                        if got == 120:
                            signal.raise_signal(signal.SIGINT)  # the first Ctrl-C
    take = Take.open(tmp_path / "d.take")
    seqs = [fs.strobe.seq for fs in take.framesets()]
    # every strobe the board sent has its frameset, the last ones included
    assert len(take.strobes) > 120 and seqs == [int(s) for s in take.strobes[:, 0]]
    assert take.ended_cleanly and take.stats["interrupted"] and take.stats["interrupts_while_flushing"] == 1
    complete = take.info()["complete_framesets"]
    assert complete == len(seqs)  # no frame of the last strobes called missing


def test_out_under_a_file_says_the_file_is_not_a_folder(tmp_path, capsys):
    (tmp_path / "t.take").write_bytes(b"")
    for out in ("t.take/x.take", "t.take/a/b.take"):
        code = main(["record", "--rig", "sim:cameras=1,rate=60", "--seconds", "0.2", "--out", str(tmp_path / out)])
        err = capsys.readouterr().err.strip()
        assert code != 0 and err.endswith(f"{tmp_path / 't.take'} is a file, not a folder; give a path inside a folder")
        assert len(err.splitlines()) == 1
