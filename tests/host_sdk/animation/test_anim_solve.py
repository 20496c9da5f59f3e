"""Skeleton solve against known truth: markers made from a real BVH clip, solved back to joints."""

from pathlib import Path

import numpy as np
import pytest

from host_sdk.animation import AnimationError
from host_sdk.animation.motion import Motion
from host_sdk.animation.solve import MarkerSet, Z_UP_TO_Y_UP, model_markers, scale_to_static, solve
from host_sdk.io.bvh import read_bvh
from host_sdk.io.bvh_write import write_bvh
from host_sdk.markers import Markers3D
from hw_mocks.scene.markerset import BodyMarkers
from host_sdk.io.units import CMU_UNIT_M
from hw_mocks.scene.motion import SkeletonMotion


CMU_CLIP = Path(__file__).resolve().parents[4] / "shared" / "data" / "bvh" / "cmu_131_01_walk.bvh"


@pytest.fixture(scope="module")
def take():
    """50 frames of CMU 131_01 (mid-walk), its 39 Plug-in-Gait markers in the rig's world (Z up)."""
    path = CMU_CLIP
    if not path.exists():
        pytest.skip(f"reference clip {path} is absent")
    bvh = read_bvh(path)
    bvh.frames = bvh.frames[480:530]
    scene = SkeletonMotion.from_bvh(bvh)
    body = BodyMarkers(scene)
    truth = Motion.from_bvh(bvh, CMU_UNIT_M)
    J = truth.skeleton.n_joints
    joints = scene.positions[:, :J] @ Z_UP_TO_Y_UP.T  # the truth in the skeleton's axes
    markerset = MarkerSet(body.labels, body.bones, body.offsets @ Z_UP_TO_Y_UP.T)
    markers = Markers3D(body.labels, body.track, 1.0 / bvh.frame_time)
    return truth.skeleton, markerset, markers, joints


def _joint_rms(motion: Motion, joints: np.ndarray) -> float:
    pos, _ = motion.forward()
    return float(np.sqrt(np.mean(np.sum((pos - joints) ** 2, axis=2))))


def test_ik_recovers_joint_positions_from_noisy_markers_with_gaps(take):
    skeleton, markerset, markers, joints = take
    rng = np.random.default_rng(3)
    xyz = markers.xyz + rng.normal(0, 0.0005, markers.xyz.shape)  # 0.5 mm of reconstruction noise
    gone = rng.random(xyz.shape[:2]) < 0.05                        # 5 % of samples missing
    xyz[gone] = np.nan
    motion, rms = solve(skeleton, markerset, Markers3D(markers.labels, xyz, markers.rate_hz), Z_UP_TO_Y_UP)
    assert motion.n_frames == markers.n_frames
    assert motion.frame_time == pytest.approx(1 / markers.rate_hz)
    assert np.nanmax(rms) < 0.002
    assert _joint_rms(motion, joints) <= 0.005


def test_the_exported_bvh_reproduces_the_markers(take, tmp_path):
    skeleton, markerset, markers, joints = take
    markers = markers.frames(0, 25)
    motion, _ = solve(skeleton, markerset, markers, Z_UP_TO_Y_UP)
    path = write_bvh(motion.to_bvh(CMU_UNIT_M), tmp_path / "solved.bvh")
    again = Motion.from_bvh(read_bvh(path), CMU_UNIT_M)
    got = model_markers(again, markerset) @ Z_UP_TO_Y_UP  # back to the rig's Z up
    err = np.linalg.norm(got - markers.xyz, axis=2)
    assert np.sqrt(np.mean(err ** 2)) < 0.001 and err.max() < 0.005


def test_static_trial_scales_a_template_to_the_performer(take):
    skeleton, markerset, markers, joints = take
    big = skeleton.scaled(1.1)
    scaled, scaled_markers, factor = scale_to_static(big, markerset.scaled(1.1), markers.frames(0, 1), Z_UP_TO_Y_UP)
    assert factor * 1.1 == pytest.approx(1.0, abs=1e-3)
    assert scaled.height() == pytest.approx(skeleton.height(), rel=1e-3)
    motion, _ = solve(scaled, scaled_markers, markers.frames(0, 10), Z_UP_TO_Y_UP)
    assert _joint_rms(motion, joints[:10]) <= 0.005


def test_joint_limits_hold(take):
    skeleton, markerset, markers, _ = take
    knee = skeleton.index("LeftKnee")
    limited = skeleton.scaled(1.0)
    limited.limits = skeleton.limits.copy()
    limited.limits[knee, 2] = np.radians([-5.0, 5.0])  # Xrotation is the knee's flexion in CMU's rig
    free, _ = solve(skeleton, markerset, markers.frames(0, 8), Z_UP_TO_Y_UP)
    held, _ = solve(limited, markerset, markers.frames(0, 8), Z_UP_TO_Y_UP)
    flex = lambda m: m.to_bvh(CMU_UNIT_M).frames[:, m.to_bvh(CMU_UNIT_M).channel_columns()[knee]][:, 2]
    assert np.abs(flex(free)).max() > 10  # the walk bends the knee well past the limit
    assert np.abs(flex(held)).max() <= 5.0 + 1e-6


def test_markers_the_set_needs_but_the_take_lacks_are_named(take):
    skeleton, markerset, markers, _ = take
    with pytest.raises(AnimationError, match="lack LFHD"):
        solve(skeleton, markerset, markers.select([s for s in markers.labels if s != "LFHD"]), Z_UP_TO_Y_UP)
