"""Association through clock drift, on the simulated rig, in `record` and in `sync-test`.

The board's crystal runs B ppm against the host (``board-drift``) and every camera's device
clock C ppm against the board's (``camera-drift``): every frame must sit on the strobe that
exposed it (the mock cameras' own record), from the first frames on; sync-test's only
failures may be its board-drift verdicts.  Beyond what association follows, the verdict
names the clock that drifts and its figure, and the frames are kept unplaced.
"""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from host_sdk.cli.main import main
from host_sdk.io.take import EXTRA_UNEXPECTED, MISSING_UNSYNCED, Take
from hw_mocks.rig import SimRig

BOARD_PPM = (-1000, -500, -100, 0, 100, 500, 1000)
CAMERA_PPM = (-500, 0, 500)
SEEDS = (0, 1, 2)
SWEEP = [(b, c, s) for b in BOARD_PPM for c in CAMERA_PPM for s in SEEDS]
# The default suite's slice: the corners, where board and cameras drift furthest apart.
SHORT = [(1000, -500, 0), (-1000, 500, 1)]
# Past the 10 s after which the free-running check judges a lock; MOCAP_RIG_SWEEP_S shortens
# a run of the whole sweep on a busy machine.
LONG_S = float(os.environ.get("MOCAP_RIG_SWEEP_S", "12"))
SHORT_S = 3.0


@pytest.fixture
def rigs(monkeypatch):
    """The SimRigs the CLI opens (their mock cameras hold the truth: which strobe exposed each frame)."""
    made = []
    orig = SimRig.from_spec.__func__

    def spy(cls, *a, **kw):
        rig = orig(cls, *a, **kw)
        made.append(rig)
        return rig

    monkeypatch.setattr(SimRig, "from_spec", classmethod(spy))
    return made


def faults(board: float, camera: float) -> list[str]:
    return ["--fault", f"board-drift:ppm={board}", "--fault", f"camera-drift:ppm={camera}"]


def record_and_check(tmp_path, rigs, capsys, board, camera, seed, seconds):
    out = tmp_path / f"b{board}c{camera}s{seed}.take"
    # A generous deadline: on a loaded machine the simulator's frames may reach the loop late.
    rc = main(["record", "--rig", "sim:cameras=8,rate=240", "--seconds", str(seconds), "--seed", str(seed),
               "--out", str(out), "--deadline", "5", "--json", *faults(board, camera)])
    stats = json.loads(capsys.readouterr().out)
    assert rc == 0
    rig = rigs[-1]
    take = Take.open(out)
    n_strobes = round(240 * seconds)
    assert len(take) == n_strobes
    for name in rig.camera_names:
        truth = dict(rig.camera(name).exposures)     # frame counter -> strobe that exposed it
        rows = take.frames(name)
        c = stats["cameras"][name]
        # every frame the take lacks was shed by the host's grab ring (a loaded machine), none by association
        assert len(rows) + c["dropped_host"] >= n_strobes and len(rows) > 0
        assert not (rows["extra"] == EXTRA_UNEXPECTED).any(), f"{name}: frames placed on no strobe"
        got = rows["strobe_seq"]
        want = np.array([truth[int(s)] for s in rows["seq"]])
        assert np.array_equal(got, want), f"{name}: {int((got != want).sum())} frames on another strobe"
        assert c["status"] == "ok" and c["sync"] == "locked" and c["unexpected"] == 0 and c["dropped_device"] == 0
        # from the first frames: the first strobe has this camera's frame, unless the host shed it
        assert got.min() == 0 or c["dropped_host"] > 0


def sync_test_and_check(rigs, capsys, board, camera, seed, seconds, cameras=8):
    rc = main(["sync-test", "--rig", "sim", "--cameras", str(cameras), "--rate", "240", "--seconds", str(seconds),
               "--seed", str(seed), "--json", *faults(board, camera)])
    report = json.loads(capsys.readouterr().out)
    rig = rigs[-1]
    # each clock's estimate within 4 σ of the truth, by the σ the report states
    assert abs(report["board_drift_ppm"] - board) <= 4 * report["board_drift_sigma_ppm"], report["board_drift_ppm"]
    # Frames sync-test never got: on a loaded machine the simulated cameras fall behind real
    # time, and the run ends before they deliver the last ones (the mock exposed them all).
    # Of those, the ones the host shed are said as the host's load, not as the camera's drops.
    by = {v["name"]: v for v in report["cameras"]}
    unread = {n: v["expected"] - v["received"] for n, v in by.items()}
    for r in report["reasons"]:
        # the drift verdict; or those unread frames, and nothing else
        name, _, what = r.partition(": ")
        if r.startswith("board clock drifts"):
            continue
        for part in what.split("; "):
            assert (part.startswith("the host fell behind") and (by[name]["shed_by_host"] or by[name]["timing"] != "ok")) \
                or part.startswith(f"dropped {unread[name] - by[name]['shed_by_host'] - by[name]['unread']} of "), \
                report["reasons"]
    assert rc == (1 if report["reasons"] else 0)
    for v in report["cameras"]:
        assert len(rig.camera(v["name"]).exposures) == v["expected"]
        assert v["status"] == "locked" and v["unexpected"] == 0 and v["duplicated"] == 0, v
        assert v["timecode_mismatches"] == 0 and v["timecode_read"] > 0.9 * v["received"]   # the LED code agrees
        assert v["dropped"] == unread[v["name"]]   # every frame it got is placed, each on its own strobe
        # the camera's clock fit reads the fault back (drift = board rate / device rate − 1, with the
        # board's rate against the host and the camera's, as the mock runs them)
        board_rate = 1 + rig.board.clock.ppm * 1e-6
        truth = (board_rate / (1 + rig.camera(v["name"]).sim.device_ppm * 1e-6) - 1) * 1e6
        assert v["drift_sigma_ppm"] < 0.5 and abs(v["drift_ppm"] - truth) <= 4 * v["drift_sigma_ppm"], (truth, v)


@pytest.mark.parametrize("board,camera,seed", SHORT)
def test_record_places_every_frame_through_drift(tmp_path, rigs, capsys, board, camera, seed):
    record_and_check(tmp_path, rigs, capsys, board, camera, seed, SHORT_S)


@pytest.mark.parametrize("board,camera,seed", SHORT)
def test_sync_test_fails_only_on_the_drift_verdict(rigs, capsys, board, camera, seed):
    sync_test_and_check(rigs, capsys, board, camera, seed, SHORT_S)


@pytest.mark.long
@pytest.mark.parametrize("board,camera,seed", SWEEP)
def test_record_drift_sweep(tmp_path, rigs, capsys, board, camera, seed):
    record_and_check(tmp_path, rigs, capsys, board, camera, seed, LONG_S)


@pytest.mark.long
@pytest.mark.parametrize("board,camera,seed", SWEEP)
def test_sync_test_drift_sweep(rigs, capsys, board, camera, seed):
    sync_test_and_check(rigs, capsys, board, camera, seed, LONG_S)


def test_board_drift_alone_as_in_the_issue(tmp_path, rigs, capsys):
    # The cameras keep their own crystals (a few ppm off the host), so they run −500 ppm against
    # the board: once four of eight cameras were called free-running and placed nothing.
    out = tmp_path / "bd.take"
    assert main(["record", "--rig", "sim:cameras=8,rate=240", "--seconds", "2", "--out", str(out), "--deadline",
                 "5", "--json", "--fault", "board-drift:ppm=500"]) == 0
    stats = json.loads(capsys.readouterr().out)
    rig = rigs[-1]
    for name in rig.camera_names:
        assert stats["cameras"][name]["sync"] == "locked" and stats["cameras"][name]["unexpected"] == 0
        truth = dict(rig.camera(name).exposures)
        rows = Take.open(out).frames(name)
        assert [truth[int(s)] for s in rows["seq"]] == rows["strobe_seq"].tolist()


def test_a_camera_clock_beyond_following_is_named_and_its_frames_kept(tmp_path, rigs, capsys):
    out = tmp_path / "cd.take"
    assert main(["record", "--rig", "sim:cameras=2,rate=240", "--seconds", "1.5", "--out", str(out), "--json",
                 "--fault", "camera-drift:ppm=2500"]) == 0
    stats = json.loads(capsys.readouterr().out)
    take = Take.open(out)
    for name in ("cam0", "cam1"):
        c = stats["cameras"][name]
        assert c["status"] == "clock_drift" and c["sync"] == "clock_drift" and c["placed"] == 0
        rows = take.frames(name)
        assert len(rows) == c["delivered"] > 300 and (rows["extra"] == EXTRA_UNEXPECTED).all()  # kept, unplaced
    assert all(set(r.values()) == {MISSING_UNSYNCED} for _, r in take.missing_reasons())
    said = [e["value"] for e in take.events if e["kind"] == "clock_drift"]
    assert len(said) == 2
    for v in said:   # the camera is named, with its figure (the board runs true)
        ppm = float(v.split("camera clock runs ")[1].split(" ppm")[0])
        assert abs(ppm - 2500) < 30, v   # the strobe period itself is known to ~20 ppm after 0.3 s


def test_a_board_clock_beyond_following_is_named_and_the_frames_kept(tmp_path, rigs, capsys):
    out = tmp_path / "bb.take"
    assert main(["record", "--rig", "sim:cameras=2,rate=240", "--seconds", "6", "--out", str(out), "--json",
                 "--fault", "board-drift:ppm=2500", "--fault", "camera-drift:ppm=0"]) == 0
    stats = json.loads(capsys.readouterr().out)
    take = Take.open(out)
    said = [e["value"] for e in take.events if e["kind"] == "clock_drift"]
    assert said and all(v.startswith("the board's clock runs +") for v in said)
    ppm = float(said[0].split("runs ")[1].split(" ppm")[0])
    assert abs(ppm - 2500) < 50
    for name in ("cam0", "cam1"):
        c = stats["cameras"][name]
        assert c["status"] == "clock_drift" and c["sync"] == "clock_drift"
        rows = take.frames(name)
        assert len(rows) == c["delivered"]   # every frame kept; once the board's drift is known, unplaced
        assert (rows["extra"] == EXTRA_UNEXPECTED).sum() > 0.3 * len(rows)


def test_sync_test_names_a_camera_clock_beyond_following(rigs, capsys):
    rc = main(["sync-test", "--rig", "sim", "--cameras", "2", "--rate", "240", "--seconds", "2", "--json",
               "--fault", "camera-drift:ppm=-2500"])
    report = json.loads(capsys.readouterr().out)
    assert rc == 1
    for v in report["cameras"]:
        assert v["status"] == "clock_drift" and v["verdict"] == "FAIL"
        said = v["reasons"][0]
        assert said.startswith("camera clock runs -"), said
        assert abs(float(said.split("runs ")[1].split(" ppm")[0]) + 2500) < 30, said
