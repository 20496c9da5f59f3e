"""`mocap-rig convert` as a user runs it: formats by extension, BVH joints as markers, no
overwriting, one-line errors for damaged files."""

import hashlib
import shutil
import subprocess
import sys

import numpy as np
import pytest

from host_sdk.cli.main import main
from host_sdk.io.bvh import read_bvh
from host_sdk.io.c3d import read_c3d
from host_sdk.io.markerfile import bvh_markers, convert, read_markers
from host_sdk.io.trc import read_trc

CLI = [shutil.which("mocap-rig") or sys.executable, *([] if shutil.which("mocap-rig") else ["-m", "host_sdk.cli.main"])]
CMU_M = 0.0254 / 0.45


@pytest.fixture
def walk(shared_data):
    return shared_data / "bvh" / "cmu_131_01_walk.bvh"


@pytest.fixture
def qualisys(shared_data):
    return shared_data / "c3d" / "ezc3d_Qualisys.c3d"


def _digest(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_qualisys_through_trc_and_csv_back_to_c3d(qualisys, tmp_path):
    before = _digest(qualisys)
    for src, dst in ((qualisys, "q.trc"), ("q.trc", "q.csv"), ("q.csv", "q.c3d")):
        src = src if src == qualisys else tmp_path / src
        r = subprocess.run([*CLI, "convert", str(src), str(tmp_path / dst)], capture_output=True, text=True,
                           timeout=120)
        assert r.returncode == 0, r.stderr
        assert "55 markers, 340 frames at 200 Hz from frame 704" in r.stdout
    assert _digest(qualisys) == before
    a, b = read_c3d(qualisys), read_c3d(tmp_path / "q.c3d")
    assert a.labels == b.labels and a.first_frame == b.first_frame == 704 and b.rate_hz == 200
    np.testing.assert_allclose(b.xyz, a.xyz, atol=1e-6)               # 1e-3 mm through two text formats


def test_bvh_in_gives_its_joints_paths_in_metres_z_up(walk, tmp_path):
    assert main(["convert", str(walk), str(tmp_path / "walk.trc")]) == 0
    m = read_trc(tmp_path / "walk.trc")
    bvh = read_bvh(walk)
    assert m.n_frames == 994 and m.rate_hz == pytest.approx(120.0, rel=1e-4)
    ends = [j.name + "_end" for j in bvh.joints if j.end_site is not None]
    assert m.labels == bvh.names + ends and len(m.labels) == 31 + 7
    # The root's path is its position channels: (x, y, z)_bvh -> (x, -z, y) m.
    x, y, z = bvh.frames[:, 0], bvh.frames[:, 1], bvh.frames[:, 2]
    np.testing.assert_allclose(m.xyz[:, m.index("Hips")], np.stack([x, -z, y], 1) * CMU_M, atol=1e-8)
    assert m.xyz[0, m.index("Hips"), 2] == pytest.approx(0.954, abs=0.001)    # the hips 0.95 m up
    # Bone lengths survive (a rigid skeleton): the left shin from the file's OFFSET.
    shin = np.linalg.norm(m.xyz[:, m.index("LeftAnkle")] - m.xyz[:, m.index("LeftKnee")], axis=1)
    np.testing.assert_allclose(shin, np.linalg.norm(bvh.joints[bvh.index("LeftAnkle")].offset) * CMU_M, rtol=1e-6)


def test_bvh_units_inferred_said_and_overridden(walk, tmp_path, capsys):
    assert main(["convert", str(walk), str(tmp_path / "a.csv")]) == 0
    err = capsys.readouterr().err
    assert "inferred as cmu" in err and "--units" in err and err.count("\n") == 1
    assert main(["convert", str(walk), str(tmp_path / "b.csv"), "--units", "cm"]) == 0
    assert "inferred" not in capsys.readouterr().err
    a, _ = read_markers(tmp_path / "a.csv")
    b, _ = read_markers(tmp_path / "b.csv")
    np.testing.assert_allclose(b.xyz, a.xyz * 0.01 / CMU_M, rtol=1e-10, atol=1e-12)  # 12 digits in CSV


def test_bvh_markers_matches_forward_kinematics(walk):
    bvh = read_bvh(walk)
    m = bvh_markers(bvh, 1.0)
    pos, _ = bvh.forward_kinematics()
    np.testing.assert_allclose(m.xyz[:, :31, 0], pos[..., 0])
    np.testing.assert_allclose(m.xyz[:, :31, 1], -pos[..., 2])
    np.testing.assert_allclose(m.xyz[:, :31, 2], pos[..., 1])


def _cli(args):
    return subprocess.run([*CLI, "convert", *args], capture_output=True, text=True, timeout=120)


def test_never_overwrites_the_input_nor_an_output_without_force(qualisys, tmp_path, capsys):
    src = tmp_path / "in.trc"
    assert main(["convert", str(qualisys), str(src)]) == 0
    before = _digest(src)
    r = _cli([str(src), str(src), "--force"])           # as a user sees it: one line, no traceback
    assert r.returncode == 1 and "is the input file" in r.stderr and "Traceback" not in r.stderr
    (tmp_path / "sub").mkdir()
    (tmp_path / "link.trc").hardlink_to(src)
    for same in (tmp_path / "sub" / ".." / "in.trc", tmp_path / "link.trc"):
        assert main(["convert", str(src), str(same), "--force"]) == 1
        assert "is the input file" in capsys.readouterr().err
    assert _digest(src) == before
    out = tmp_path / "out.csv"
    out.write_text("mine")
    assert main(["convert", str(src), str(out)]) == 1
    assert "exists; pass --force" in capsys.readouterr().err and out.read_text() == "mine"
    assert main(["convert", str(src), str(out), "--force"]) == 0
    assert read_markers(out)[0].n_frames == 340


@pytest.mark.parametrize("args, message", [
    (["{q}", "{t}/x.bvh"], "writing a BVH solves a skeleton to the markers: give --markerset SET"),
    (["{w}", "{t}/x.bvh", "--markerset", "plug-in-gait-39"], "is a BVH already"),
    (["{q}", "{t}/x.trc", "--markerset", "plug-in-gait-39"], "are for writing a BVH"),
    (["{q}", "{t}/x.bvh", "--markerset", "plug-in-gait-39", "--skeleton", "{t}/x.fbx"], "give a .bvh"),
    (["{q}", "{t}/x.bvh", "--markerset", "plug-in-gait-39", "--skeleton", "{w}"], "with --skeleton, give a .toml"),
    (["{q}", "{t}/x.bvh", "--markerset", "plug-in-gait-39"], "lack "),
    (["{q}", "{t}/x.fbx"], "unknown marker file type '.fbx'"),
    (["{t}/x.fbx", "{t}/x.c3d"], "unknown marker file type '.fbx'"),
    (["{t}/absent.c3d", "{t}/x.trc"], "no such file"),
    (["{q}", "{t}/nofolder/x.trc"], "does not exist"),
    (["{w}", "{t}/x.trc", "--units", "furlong"], "unknown unit 'furlong'"),
])
def test_user_errors_are_one_line(qualisys, walk, tmp_path, args, message, capsys):
    # In process: an exception main() does not turn into a line would fail the test here.
    assert main(["convert", *[a.format(q=qualisys, w=walk, t=tmp_path) for a in args]]) == 1
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
    assert not (tmp_path / "x.trc").exists()


@pytest.mark.parametrize("kind", ["c3d", "trc", "csv", "bvh"])
def test_truncated_inputs_are_one_line_naming_the_file(kind, qualisys, walk, tmp_path, capsys):
    src = tmp_path / f"full.{kind}"
    if kind == "bvh":
        shutil.copy(walk, src)
    elif kind == "c3d":
        shutil.copy(qualisys, src)
    else:
        convert(qualisys, src)
    cut = tmp_path / f"cut.{kind}"
    cut.write_bytes(src.read_bytes()[: src.stat().st_size // 2])
    out = tmp_path / "out.c3d"
    assert main(["convert", str(cut), str(out)]) == 1
    err = capsys.readouterr().err
    assert str(cut) in err and "truncated" in err and err.count("\n") == 1
    assert not out.exists()


def test_bvh_byte_flips_are_bvh_errors_or_reads(walk, tmp_path):
    from host_sdk.io.bvh import BvhError
    from host_sdk.io.units import UnitsError

    raw = walk.read_bytes()
    hierarchy = raw.index(b"MOTION") + 40
    rng = np.random.default_rng(9)
    for _ in range(60):
        b = bytearray(raw)
        b[int(rng.integers(0, hierarchy))] ^= int(rng.integers(1, 256))
        bad = tmp_path / "f.bvh"
        bad.write_bytes(bytes(b))
        try:
            m, _ = read_markers(bad)
        except (BvhError, UnitsError) as e:
            assert "\n" not in str(e)
        else:
            assert np.isfinite(m.xyz).all()


@pytest.mark.parametrize("frames, xyz", [(0, 0.0), (5, np.nan)], ids=["no-frames", "no-marker-seen"])
def test_markers_with_nothing_to_solve_are_one_line(frames, xyz, tmp_path, capsys):
    from host_sdk.io.markerfile import write_markers
    from host_sdk.markers import Markers3D
    from host_sdk.recon.markerset import load_markerset

    labels = list(load_markerset("plug-in-gait-39").labels)
    write_markers(tmp_path / "m.trc", Markers3D(labels, np.full((frames, len(labels), 3), xyz), 120.0))
    assert main(["convert", str(tmp_path / "m.trc"), str(tmp_path / "m.bvh"), "--markerset", "plug-in-gait-39"]) == 1
    err = capsys.readouterr().err
    assert "nothing to solve" in err and err.count("\n") == 1
    assert not (tmp_path / "m.bvh").exists()


def test_markers_made_from_a_bvh_convert_back_to_its_joints(walk, tmp_path, capsys):
    """Plug-in-Gait markers on half a second of CMU 131_01 (hw_mocks' scene: the clip's joints
    known) -> C3D -> `convert OUT.bvh --skeleton walk.bvh --markerset SET.toml`: the written
    BVH's joints lie where the clip's are (RMS within the IK target, 5 mm) and it reproduces
    the markers."""
    from host_sdk.animation.motion import Motion
    from host_sdk.animation.solve import MarkerSet, model_markers
    from host_sdk.io.bvh import BVH_TO_WORLD, WORLD_TO_BVH
    from host_sdk.io.markerfile import write_markers
    from host_sdk.markers import Markers3D
    from hw_mocks.scene.markerset import BodyMarkers
    from hw_mocks.scene.motion import SkeletonMotion

    bvh = read_bvh(walk)
    bvh.frames = bvh.frames[480:540]
    scene = SkeletonMotion.from_bvh(bvh)
    body = BodyMarkers(scene)
    skeleton = Motion.from_bvh(bvh, CMU_M).skeleton
    write_markers(tmp_path / "walk.c3d", Markers3D(body.labels, body.track, 1 / bvh.frame_time))
    offsets = body.offsets @ WORLD_TO_BVH.T
    (tmp_path / "set.toml").write_text("".join(
        f'[[markers]]\nlabel = "{label}"\nsegment = "{skeleton.names[seg]}"\noffset = {[float(v) for v in o]}\n'
        for label, seg, o in zip(body.labels, body.bones, offsets)))
    out = tmp_path / "solved.bvh"
    assert main(["convert", str(tmp_path / "walk.c3d"), str(out), "--skeleton", str(walk),
                 "--markerset", str(tmp_path / "set.toml"), "--units", "cmu"]) == 0
    assert "31 joints, 60 frames at 120 Hz" in capsys.readouterr().out
    solved = Motion.from_bvh(read_bvh(out), CMU_M)
    assert solved.skeleton.names == skeleton.names and solved.n_frames == 60
    pos, _ = solved.forward()
    truth = scene.positions[:, :skeleton.n_joints] @ WORLD_TO_BVH.T   # the clip's joints, as the scene placed them
    err = np.linalg.norm(pos - truth, axis=2)
    assert np.sqrt(np.mean(err ** 2)) <= 0.005
    ms = MarkerSet(body.labels, np.asarray(body.bones), offsets)
    back = model_markers(solved, ms) @ BVH_TO_WORLD.T
    assert np.sqrt(np.mean(np.sum((back - body.track) ** 2, axis=2))) < 0.001


def test_markers_to_bvh_through_the_subject_of_a_built_in_marker_set(tmp_path, capsys):
    """The simulated actor's 39 markers (the procedural walk) -> TRC -> `convert OUT.bvh --markerset
    plug-in-gait-39`: the subject the set describes is solved, written in cm (said), and the BVH
    read back puts its markers back on the measured ones."""
    from host_sdk.animation.from_markers import load_subject
    from host_sdk.animation.motion import Motion
    from host_sdk.animation.solve import MarkerSet, model_markers
    from host_sdk.io.bvh import BVH_TO_WORLD
    from host_sdk.io.markerfile import write_markers
    from host_sdk.markers import Markers3D
    from hw_mocks.scene.markerset import BodyMarkers
    from hw_mocks.scene.motion import SkeletonMotion, procedural_walk_bvh

    body = BodyMarkers(SkeletonMotion.from_bvh(procedural_walk_bvh(0.5, 120.0), 1.0))
    write_markers(tmp_path / "walk.trc", Markers3D(body.labels, body.track, 120.0))
    out = tmp_path / "walk.bvh"
    assert main(["convert", str(tmp_path / "walk.trc"), str(out), "--markerset", "plug-in-gait-39"]) == 0
    assert "the BVH is written in cm" in capsys.readouterr().err
    subject = load_subject("plug-in-gait-39")
    solved = Motion.from_bvh(read_bvh(out), 0.01)
    assert sorted(solved.skeleton.names) == sorted(subject.skeleton.names)
    assert solved.n_frames == body.track.shape[0]
    # The file lists joints depth first; the subject's toes come last in its own order.
    order = [solved.skeleton.index(name) for name in subject.skeleton.names]
    np.testing.assert_allclose(solved.skeleton.offsets[order], subject.skeleton.offsets, atol=1e-6)  # cm in the file
    ms = subject.markerset
    back = model_markers(solved, MarkerSet(ms.labels, np.array(order)[ms.segments], ms.offsets)) @ BVH_TO_WORLD.T
    order = [body.labels.index(label) for label in subject.markerset.labels]
    err = np.linalg.norm(back - body.track[:, order], axis=2)
    assert np.sqrt(np.mean(err ** 2)) < 0.005
