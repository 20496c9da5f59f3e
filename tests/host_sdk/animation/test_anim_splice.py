"""Splicing: the seed's blend at its ends and middle, C¹ joins, following a target, keys files, CLI."""

import json
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation
import pytest

from host_sdk.animation import AnimationError
from host_sdk.animation.motion import Motion
from host_sdk.animation.splice import Keys, blend_weight, channel_names, join, parse_keys, splice
from host_sdk.cli.main import main
from host_sdk.io.bvh import read_bvh
from host_sdk.io.bvh_write import write_bvh
from host_sdk.io.units import CMU_UNIT_M
from hw_mocks.scene.motion import procedural_walk_bvh

CMU_CLIP = Path(__file__).resolve().parents[4] / "shared" / "data" / "bvh" / "cmu_131_01_walk.bvh"
LEGS = ["LeftHip.Xrotation", "LeftKnee.Xrotation", "RightHip.Xrotation", "RightKnee.Xrotation"]


@pytest.fixture(scope="module")
def cmu():
    if not CMU_CLIP.exists():
        pytest.skip(f"reference clip {CMU_CLIP} is absent")
    motion = Motion.from_bvh(read_bvh(CMU_CLIP), CMU_UNIT_M)
    return motion, motion.to_bvh(CMU_UNIT_M)  # continuous Euler channels


@pytest.mark.parametrize("n", [5, 11, 20])
def test_blend_weight_at_its_ends_and_middle(n):
    assert blend_weight(0, n) == pytest.approx(1.0)
    assert blend_weight((2 * n + 1) / 4, n) == pytest.approx(0.5)
    assert blend_weight(n + 0.5, n) == pytest.approx(0.0, abs=1e-15)
    f = blend_weight(np.arange(n + 1), n)
    assert np.all(np.diff(f) < 0) and f[-1] == pytest.approx(np.sin(np.pi / (4 * n + 2)) ** 2)


def test_join_starts_on_the_old_path_and_ends_on_the_new():
    n = 10
    t = np.arange(-30, 0, dtype=float)
    old = (2.0 + 0.3 * t + 0.01 * t ** 2)[:, None]            # a quadratic: the fit reproduces it exactly
    new = (50.0 + 0.1 * np.arange(40.0))[:, None]             # another clip, 40 units away
    s = join(old, new, n)
    cont = lambda tau: 2.0 + 0.3 * tau + 0.01 * tau ** 2
    assert s[0, 0] == pytest.approx(cont(0.0))               # t = 0: q, one step past the old clip's last frame
    # C¹: f is flat at the join, so the velocity leaving it is the old path's, less the one-frame
    # step of f (1 - f(1), second order in 1/N) across the gap.
    gap = abs(cont(1.0) - new[1, 0])
    assert abs((s[1, 0] - s[0, 0]) - (cont(1.0) - cont(0.0))) <= (1 - blend_weight(1, n)) * gap * 1.001
    mid = n // 2
    f = blend_weight(mid, n)
    assert s[mid, 0] == pytest.approx(f * cont(mid) + (1 - f) * new[mid, 0])
    assert abs(s[n, 0] - new[n, 0]) <= blend_weight(n, n) * 60
    np.testing.assert_array_equal(s[n + 1:], new[n + 1:])    # past the blend: the new clip itself
    with pytest.raises(AnimationError):
        join(old, new, 4)


def test_spliced_joins_are_c1_and_follow_a_target_from_elsewhere(cmu):
    motion, lib = cmu
    names = channel_names(lib)
    cols = [names.index(c) for c in LEGS]
    slow = motion.resampled(motion.frame_time, 0.8).to_bvh(CMU_UNIT_M).frames  # a walk the library lacks
    keys = Keys(np.arange(25) * 0.1, LEGS, slow[600:900:12][:, cols])
    r = splice([lib.frames], names, motion.frame_time, keys)
    assert r.report["joins"], "a target not in the library needs joins"
    assert 5 <= r.report["blend_frames"] <= 20
    rot = [k for k, c in enumerate(names) if c.endswith("rotation")]
    within = np.abs(np.diff(lib.frames[:, rot], 2, axis=0)).max(axis=0)  # each channel's own largest
    keyed = [rot.index(c) for c in cols]
    for j in r.report["joins"]:
        jump = np.abs(np.diff(r.frames[j - 2:j + 3, rot], 2, axis=0)).max(axis=0)
        assert jump.max() <= within.max(), j          # the bar: no larger than the largest in the clips
        assert np.all(jump[keyed] <= within[keyed]), j  # and the keyed legs each within their own
    # Without the blend the same cuts would jump further than any frame of the clip.
    hard = np.concatenate([lib.frames[s["start"]:s["start"] + s["frames"]] for s in r.segments])
    hard_jump = max(np.abs(np.diff(hard[j - 2:j + 3, rot], 2, axis=0)).max() for j in r.report["joins"])
    blended_jump = max(np.abs(np.diff(r.frames[j - 2:j + 3, rot], 2, axis=0)).max() for j in r.report["joins"])
    assert hard_jump > 2 * blended_jump
    assert r.report["target_rms_deg"] < 10


def test_a_target_from_the_library_is_found_whole(cmu):
    motion, lib = cmu
    names = channel_names(lib)
    cols = [names.index(c) for c in LEGS]
    keys = Keys(np.arange(25) * 0.1, LEGS, lib.frames[500:800:12][:, cols])
    r = splice([lib.frames], names, motion.frame_time, keys)
    assert r.report["joins"] == []
    assert r.segments[0]["start"] == 500
    np.testing.assert_allclose(r.frames[::12, cols], keys.values, atol=1e-9)


@pytest.mark.parametrize("text, message", [
    ("", "no keys"),
    ("t, LeftKnee.Xrotation\n0, 1\n", "header must be"),
    ("time, LeftKnee.Xrotation\n0, x\n", "line 2: cells must be numbers"),
    ("time, LeftKnee.Xrotation\n0, 1\n0, 2\n", "increase"),
    ("time, LeftKnee.Xrotation, LeftHip.Xrotation\n0, 1,\n", "LeftHip.Xrotation has no key"),
    ("time, LeftKnee.Xrotation\n0, 1, 2\n", "line 2: 3 cells for 2 columns"),
])
def test_keys_files_that_cannot_be_used(text, message):
    with pytest.raises(AnimationError, match=message):
        parse_keys(text, "k.csv")


def test_keys_curves_hold_outside_their_keys_and_pass_through_them():
    k = parse_keys("# legs\ntime, A.Xrotation, B.Xrotation\n0, 0, \n0.5, 10, 5\n1.0, 0,\n", "k")
    c = k.curves(0.1)
    assert len(c) == 11
    assert c[0, 0] == 0 and c[5, 0] == 10 and c[10, 0] == 0
    assert np.all(c[:, 1] == 5)  # one key: held


def test_cli_splice(tmp_path, cmu, capsys):
    motion, lib = cmu
    names = channel_names(lib)
    cols = [names.index(c) for c in LEGS]
    keys = tmp_path / "keys.csv"
    rows = [f"{0.1 * i:.1f}, " + ", ".join(f"{v:.4f}" for v in lib.frames[600 + 10 * i, cols]) for i in range(20)]
    keys.write_text("time, " + ", ".join(LEGS) + "\n" + "\n".join(rows) + "\n")
    slow = write_bvh(motion.resampled(1 / 100, 0.8).to_bvh(CMU_UNIT_M), tmp_path / "slow.bvh")
    out = tmp_path / "spliced.bvh"
    assert main(["splice", str(CMU_CLIP), str(slow), "--target", str(keys), "--out", str(out), "--units", "cmu",
                 "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    got = read_bvh(out)
    assert got.names == lib.names and got.n_frames == report["frames"] == round(1.9 / motion.frame_time) + 1
    assert got.frame_time == pytest.approx(motion.frame_time)
    walker = write_bvh(procedural_walk_bvh(2.0, 120.0), tmp_path / "walker.bvh")
    assert main(["splice", str(CMU_CLIP), str(walker), "--target", str(keys), "--out", str(out),
                 "--units", "cmu"]) == 1
    assert "already exists; pass --force" in capsys.readouterr().err
    assert main(["splice", str(CMU_CLIP), str(walker), "--target", str(keys), "--out", str(out),
                 "--units", "cmu", "--force"]) == 1
    assert "differ" in capsys.readouterr().err
    assert main(["splice", str(CMU_CLIP), "--target", str(keys), "--out", str(keys), "--force"]) == 1
    assert "never overwritten" in capsys.readouterr().err


def test_a_join_carries_on_the_heading_and_the_path(cmu):
    motion, lib = cmu
    names = channel_names(lib)
    cols = [names.index(c) for c in LEGS]
    turn = Rotation.from_euler("Y", 90, degrees=True).as_matrix()
    rotations = motion.rotations.copy()
    rotations[:, 0] = turn @ rotations[:, 0]
    turned = Motion(motion.skeleton, motion.root @ turn.T, rotations, motion.frame_time).to_bvh(CMU_UNIT_M)
    # The library: the first half of the walk as it was, the second half turned a quarter round.
    clips = [lib.frames[:640], turned.frames[640:]]
    slow = motion.resampled(motion.frame_time, 0.8).to_bvh(CMU_UNIT_M).frames
    keys = Keys(np.arange(25) * 0.1, LEGS, slow[600:900:12][:, cols])
    r = splice(clips, names, motion.frame_time, keys)
    assert {s["clip"] for s in r.segments} == {0, 1}, "the path must use both clips"

    def heading(frames):
        R = Rotation.from_euler("ZYX", frames[:, 3:6], degrees=True).as_matrix()
        return np.unwrap(np.arctan2(R[:, 0, 2], R[:, 2, 2]))

    within = max(np.abs(np.diff(heading(c))).max() for c in clips)
    out = heading(r.frames)
    # The quadratic run-on of a turning walk and the blend out of it may turn a little faster
    # than the clips ever do, never by the quarter turn between the clips.
    assert np.abs(np.diff(out)).max() <= 1.5 * within
    n = r.report["blend_frames"] + 1
    span = max(np.abs(heading(c)[n:] - heading(c)[:-n]).max() for c in clips)  # the clips' own turn over n frames
    for j in r.report["joins"]:
        assert abs(out[j + n - 1] - out[j - 1]) <= span
    # The root travels on: its horizontal acceleration where two clips of different pace meet stays
    # near the clips' own largest (measured 1.24 times it here; a hard cut without the carry is a jump
    # of metres).
    v_within = max(np.abs(np.diff(c[:, [0, 2]], 2, axis=0)).max() for c in clips)
    assert np.abs(np.diff(r.frames[:, [0, 2]], 2, axis=0)).max() <= 1.5 * v_within
