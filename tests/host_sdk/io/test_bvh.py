"""BVH reader against the CMU 131_01 file: header figures, root values, FK by hand."""

import functools

import numpy as np
import pytest

from host_sdk.io.bvh import BvhError, parse_bvh, read_bvh



def _Rx(a):
    c, s = np.cos(np.radians(a)), np.sin(np.radians(a))
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _Ry(a):
    c, s = np.cos(np.radians(a)), np.sin(np.radians(a))
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _Rz(a):
    c, s = np.cos(np.radians(a)), np.sin(np.radians(a))
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


_AXIS = {"Xrotation": _Rx, "Yrotation": _Ry, "Zrotation": _Rz}


@functools.lru_cache(maxsize=1)
def _read(path):
    return read_bvh(path)


@pytest.fixture
def bvh_path(shared_data):
    return shared_data / "bvh" / "cmu_131_01_walk.bvh"


@pytest.fixture
def bvh(bvh_path):
    return _read(bvh_path)


def test_header_figures(bvh):
    assert bvh.n_frames == 994
    assert bvh.frame_time == pytest.approx(0.008333, abs=1e-6)
    assert len(bvh.joints) == 31
    assert bvh.joints[0].channels == ("Xposition", "Yposition", "Zposition", "Zrotation", "Yrotation", "Xrotation")
    assert all(len(j.channels) == 3 for j in bvh.joints[1:])
    # The arms list Z X Y, unlike the rest.
    assert bvh.joints[bvh.index("LeftElbow")].channels == ("Zrotation", "Xrotation", "Yrotation")
    assert bvh.frames.shape == (994, 96)


def test_root_position_of_frame_0_is_the_files(bvh, bvh_path):
    # The first three numbers after 'Frame Time:' in the file.
    first = bvh_path.read_text().split("Frame Time:")[1].split()[1:4]
    assert [float(v) for v in first] == [5.2300, 16.9002, -33.8986]
    pos, _ = bvh.forward_kinematics()
    np.testing.assert_allclose(pos[0, 0], [5.2300, 16.9002, -33.8986])


def _by_hand(bvh, frame, chain):
    """World position of chain[-1]'s joint, composing the chain's offsets and Euler matrices by hand."""
    cols = bvh.channel_columns()
    p = np.zeros(3)
    R = np.eye(3)
    for name in chain:
        j = bvh.index(name)
        joint = bvh.joints[j]
        values = bvh.frames[frame, cols[j]]
        t = joint.offset.copy()
        Rj = np.eye(3)
        for ch, v in zip(joint.channels, values):
            if ch.endswith("position"):
                t["XYZ".index(ch[0])] += v
            else:
                Rj = Rj @ _AXIS[ch](v)
        p = p + R @ t
        R = R @ Rj
    return p


@pytest.mark.parametrize("chain", [
    ["Hips", "LHipJoint", "LeftHip", "LeftKnee", "LeftAnkle"],
    ["Hips", "lowerback", "Chest", "Chest2", "LeftCollar", "LeftShoulder", "LeftElbow", "LeftWrist"],
])
@pytest.mark.parametrize("frame", [0, 500])
def test_forward_kinematics_matches_a_hand_computation(bvh, chain, frame):
    pos, _ = bvh.forward_kinematics()
    np.testing.assert_allclose(pos[frame, bvh.index(chain[-1])], _by_hand(bvh, frame, chain), atol=1e-9)


def test_bone_lengths_are_kept_by_fk(bvh):
    pos, _ = bvh.forward_kinematics()
    k, a = bvh.index("LeftKnee"), bvh.index("LeftAnkle")
    length = np.linalg.norm(pos[:, a] - pos[:, k], axis=1)
    np.testing.assert_allclose(length, np.linalg.norm(bvh.joints[a].offset), rtol=1e-9)


def test_truncated_file_is_a_clear_error():
    text = ("HIERARCHY\nROOT A\n{\nOFFSET 0 0 0\nCHANNELS 3 Xposition Yposition Zposition\n"
            "End Site\n{\nOFFSET 0 1 0\n}\n}\nMOTION\nFrames: 2\nFrame Time: 0.01\n1 2 3\n")
    with pytest.raises(BvhError, match="truncated"):
        parse_bvh(text)
    with pytest.raises(BvhError, match="line 6: unknown channel"):
        parse_bvh(text.replace("Zposition", "Wposition"))
    ok = parse_bvh(text + "4 5 6\n")
    np.testing.assert_allclose(ok.forward_kinematics()[0][1, 0], [4, 5, 6])


def test_binary_or_missing_file_names_the_file(tmp_path):
    bad = tmp_path / "walk.bvh"
    bad.write_bytes(b"HIERARCHY\nROOT A\n\xff\xfe{\n")
    with pytest.raises(BvhError, match=r"walk\.bvh line 3: byte 17 \(0xff\) is not UTF-8 text") as info:
        read_bvh(bad)
    assert "\n" not in str(info.value)
    with pytest.raises(BvhError, match=r"cannot read BVH file .*absent\.bvh"):
        read_bvh(tmp_path / "absent.bvh")
