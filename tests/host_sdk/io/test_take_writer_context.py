"""TakeWriter as a context manager, and the detection counts of `take info`, against what was written."""

from __future__ import annotations

import json

import numpy as np
import pytest

from host_sdk.cli.main import main
from host_sdk.io import Take, TakeWriter
from sync.types import Detections, Frame, FrameSet, Strobe

CAMS = ["cam0", "cam1", "cam2"]


def detections(cam: str, seq: int, n: int) -> Detections:
    xy = np.arange(2 * n, dtype=float).reshape(n, 2)
    return Detections(cam, seq, xy, np.ones(n), np.ones(n), np.ones(n), np.zeros(n, np.uint8))


def framesets(n: int, markers: dict[str, int]) -> list[FrameSet]:
    """n framesets; camera c detects markers[c] + (k % 3) markers on strobe k (cam2 runs no detector)."""
    out = []
    for k in range(n):
        frames = {c: Frame(c, k, 1000 * k, 10**9 + k, None) for c in CAMS}
        dets = {c: detections(c, k, m + k % 3) for c, m in markers.items()}
        out.append(FrameSet(Strobe(k, 1000 * k), frames, dets, ()))
    return out


def test_a_clean_exit_ends_the_take_and_an_exception_keeps_what_was_written(tmp_path):
    fss = framesets(5, {"cam0": 2})
    with TakeWriter(tmp_path / "ok.take", rig={}, cameras=CAMS) as w:
        for fs in fss:
            w.write_frameset(fs)
    assert Take.open(tmp_path / "ok.take").ended_cleanly
    with pytest.raises(RuntimeError, match="the consumer broke"):
        with TakeWriter(tmp_path / "cut.take", rig={}, cameras=CAMS) as w:
            for fs in fss[:3]:
                w.write_frameset(fs)
            raise RuntimeError("the consumer broke")
    take = Take.open(tmp_path / "cut.take")
    assert not take.ended_cleanly and len(take) == 3  # no END record, nothing lost


def test_take_info_counts_each_cameras_detections(tmp_path, capsys):
    fss = framesets(10, {"cam0": 4, "cam1": 0})
    with TakeWriter(tmp_path / "d.take", rig={}, cameras=CAMS) as w:
        for fs in fss:
            w.write_frameset(fs)
    truth = {c: sum(len(fs.detections[c].xy) for fs in fss if c in fs.detections) for c in CAMS}
    assert truth == {"cam0": 49, "cam1": 9, "cam2": 0}  # the premise: (4, 0) + 0,1,2,0,1,2,0,1,2,0
    assert main(["take", "info", str(tmp_path / "d.take"), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    got = {c: info["cameras"][c]["detections"] for c in CAMS}
    assert got == {"cam0": {"frames": 10, "markers": 49}, "cam1": {"frames": 10, "markers": 9},
                   "cam2": {"frames": 0, "markers": 0}}
    assert info["detections"] == 58
    assert main(["take", "info", str(tmp_path / "d.take")]) == 0
    text = capsys.readouterr().out
    assert "detections: 58 markers in 20 frames" in text


def test_take_info_of_a_take_without_detections_says_how_to_get_them(tmp_path, capsys):
    with TakeWriter(tmp_path / "n.take", rig={}, cameras=CAMS) as w:
        for fs in framesets(3, {}):
            w.write_frameset(fs)
    assert main(["take", "info", str(tmp_path / "n.take")]) == 0
    assert "detections: none (record with --detect" in capsys.readouterr().out
