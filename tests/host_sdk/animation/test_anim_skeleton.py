"""Skeleton and marker-set definitions from TOML; Motion resampling."""

import numpy as np
import pytest

from host_sdk.animation import AnimationError, Motion
from host_sdk.animation.skeleton import load_skeleton_toml
from host_sdk.animation.solve import load_markerset_toml
from hw_mocks.scene.motion import procedural_walk_bvh

LEGS = """
version = 1
units = "cm"
up = "y"
[[joints]]
name = "pelvis"
offset = [0, 95, 0]
[[joints]]
name = "thigh"
parent = "pelvis"
offset = [9, -8, 0]
limits = { X = [-120, 30] }
[[joints]]
name = "shin"
parent = "thigh"
offset = [0, -42, 0]
order = "XYZ"
end_site = [0, -41, 0]
"""


def test_toml_skeleton_in_metres_with_limits(tmp_path):
    path = tmp_path / "legs.toml"
    path.write_text(LEGS)
    sk = load_skeleton_toml(path)
    assert sk.names == ["pelvis", "thigh", "shin"] and list(sk.parents) == [-1, 0, 1]
    np.testing.assert_allclose(sk.rest_positions()[2], [0.09, 0.45, 0.0])
    assert sk.height() == pytest.approx(0.95 - 0.04)  # pelvis at 0.95 m down to the end site at 0.04 m
    assert sk.orders == ["ZYX", "ZYX", "XYZ"]
    np.testing.assert_allclose(np.degrees(sk.limits[1, 2]), [-120, 30])  # X is ZYX's third angle
    assert np.all(np.isinf(sk.limits[2]))


@pytest.mark.parametrize("change, message", [
    (lambda t: t.replace('units = "cm"', 'units = "furlong"'), "unknown unit"),
    (lambda t: t.replace('parent = "pelvis"', 'parent = "shin"'), "must be a joint listed before it"),
    (lambda t: t.replace("{ X = [-120, 30] }", "{ X = [30, -120] }"), "low < high"),
    (lambda t: t.replace("version = 1", "version = 7"), "version 7 is not 1"),
    (lambda t: t.replace("offset = [0, -42, 0]", "offset = [0, -42]"), "needs name and offset"),
    (lambda t: t + "\n[[[", "not valid TOML"),
])
def test_toml_skeleton_errors_name_the_file_and_the_problem(tmp_path, change, message):
    path = tmp_path / "legs.toml"
    path.write_text(change(LEGS))
    with pytest.raises(AnimationError, match=message) as e:
        load_skeleton_toml(path)
    assert str(path) in str(e.value)


def test_toml_marker_set(tmp_path):
    (tmp_path / "legs.toml").write_text(LEGS)
    sk = load_skeleton_toml(tmp_path / "legs.toml")
    ms = tmp_path / "markers.toml"
    ms.write_text('[[markers]]\nlabel = "KNE"\nsegment = "thigh"\noffset = [0.06, -0.42, 0]\n'
                  '[[markers]]\nlabel = "ANK"\nsegment = "shin"\noffset = [0.05, -0.41, 0]\n')
    m = load_markerset_toml(ms, sk)
    assert m.labels == ["KNE", "ANK"] and list(m.segments) == [1, 2]
    ms.write_text('[[markers]]\nlabel = "X"\nsegment = "arm"\noffset = [0, 0, 0]\n')
    with pytest.raises(AnimationError, match="marker 1"):
        load_markerset_toml(ms, sk)


def test_resampled_keeps_the_poses_at_shared_times():
    walk = Motion.from_bvh(procedural_walk_bvh(2.0, 120.0), 1.0)
    half = walk.resampled(1 / 60)
    assert half.n_frames == 120
    np.testing.assert_allclose(half.rotations, walk.rotations[::2], atol=1e-9)
    slow = walk.resampled(walk.frame_time, 0.5)  # half speed: twice the frames
    assert slow.n_frames == 2 * walk.n_frames - 1
    np.testing.assert_allclose(slow.root[::2], walk.root, atol=1e-12)
