"""BVH out: our writer against our reader, and against bvhio, a maintained BVH library that is not ours."""

import bvhio
import numpy as np
import pytest

from host_sdk.animation.motion import Motion
from host_sdk.io.bvh import BvhError, parse_bvh, read_bvh
from host_sdk.io.bvh_write import format_bvh, write_bvh
from host_sdk.io.units import CMU_UNIT_M
from hw_mocks.scene.motion import procedural_walk_bvh


def _cmu(shared_data):
    return read_bvh(shared_data / "bvh" / "cmu_131_01_walk.bvh")


def test_motion_round_trip_keeps_the_clip_values(shared_data):
    bvh = _cmu(shared_data)
    motion = Motion.from_bvh(bvh, CMU_UNIT_M)
    again = parse_bvh(format_bvh(motion.to_bvh(CMU_UNIT_M, reference=bvh)))
    assert again.names == bvh.names and again.n_frames == bvh.n_frames
    assert again.frame_time == pytest.approx(bvh.frame_time, abs=1e-7)
    # The reference makes every Euler triple the file's own (CMU's values have 4-5 decimals).
    np.testing.assert_allclose(again.frames, bvh.frames, atol=1e-6)


def test_euler_without_reference_is_continuous_and_poses_agree(shared_data):
    bvh = _cmu(shared_data)
    out = Motion.from_bvh(bvh, CMU_UNIT_M).to_bvh(CMU_UNIT_M)
    # The file itself wraps one angle by 339° between frames; ours never jumps by half a turn.
    assert np.abs(np.diff(bvh.frames, axis=0)).max() > 300
    assert np.abs(np.diff(out.frames[:, 3:], axis=0)).max() < 180
    p_ref, _ = bvh.forward_kinematics()
    p_out, _ = parse_bvh(format_bvh(out)).forward_kinematics()
    np.testing.assert_allclose(p_out, p_ref, atol=1e-4)  # file units (1/0.45 in): 1e-4 is 6 µm


def test_bvhio_reads_our_file_with_the_same_joints_frames_and_poses(tmp_path, shared_data):
    for name, bvh, unit in (("walk", procedural_walk_bvh(3.0, 60.0), 1.0), ("cmu", _cmu(shared_data), CMU_UNIT_M)):
        motion = Motion.from_bvh(bvh, unit)
        path = write_bvh(motion.to_bvh(unit), tmp_path / f"{name}.bvh")
        ours = read_bvh(path)
        pos, _ = ours.forward_kinematics()
        theirs = bvhio.readAsBvh(str(path))
        assert theirs.FrameCount == motion.n_frames
        assert theirs.FrameTime == pytest.approx(motion.frame_time, rel=1e-8)
        assert [j.Name for j, _, _ in theirs.Root.layout()] == motion.skeleton.names
        root = bvhio.readAsHierarchy(str(path))
        joints = {j.Name: j for j, _, _ in root.layout()}
        for f in (0, motion.n_frames // 2, motion.n_frames - 1):
            root.loadPose(f)
            got = np.array([list(joints[n].PositionWorld) for n in motion.skeleton.names])
            np.testing.assert_allclose(got, pos[f], atol=1e-3 * np.abs(pos[f]).max())


def test_writer_refuses_what_it_cannot_write(tmp_path):
    bvh = procedural_walk_bvh(0.5, 30.0)
    bvh.frames[3, 7] = np.nan
    with pytest.raises(BvhError, match="frame 3 holds a value that is not finite"):
        write_bvh(bvh, tmp_path / "x.bvh")
    assert not (tmp_path / "x.bvh").exists()
