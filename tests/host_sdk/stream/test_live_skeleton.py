"""The skeleton and the 2D figures in the live stream, read by Qualisys' own client (qtm-rt).

The skeleton is checked against the simulated actor's true joints (the walk scene's actor is
the plug-in-gait-39 template, so the marker set's subject has its very bones) and against the
offline solve of the same take; the 2D drop rate against the take's own record of which
camera missed which strobe, with a camera made to drop a fifth of its frames.
"""

from __future__ import annotations

import asyncio
import json
import xml.etree.ElementTree as ET

import numpy as np
import pytest
import qtm_rt
from qtm_rt.packet import QRTPacket
from scipy.spatial.transform import Rotation
from threadpoolctl import threadpool_limits

from host_sdk.animation.from_markers import load_subject, world_to_skeleton
from host_sdk.markers import Markers3D
from host_sdk.stream import RigParameters, StreamFrame
from host_sdk.stream.live import LiveSkeleton
from host_sdk.stream.packets import Component, data_packet
from host_sdk.stream.params import parameters_xml
from host_sdk.stream.rates import FrameRates
from hw_mocks.scene import Scene
from sync.types import MISSING_DROPPED, MISSING_TIMEOUT, MISSING_UNSYNCED

from test_live_cli import CLI, EXPOSURE_S, _start, world_calibration

# 4 cameras label the walk's markers well from 60 Hz (at 30 Hz too few are labelled to solve).
RATE, SECONDS, CAMERAS, DROP = 60.0, 6.0, 4, 0.05
# The walk actor's joints by the names of the marker set's segments (where each segment turns).
TRUE_JOINT = {"pelvis": "Hips", "l_thigh": "LeftHip", "l_shank": "LeftKnee", "l_foot": "LeftAnkle",
              "r_thigh": "RightHip", "r_shank": "RightKnee", "r_foot": "RightAnkle", "l_upper_arm": "LeftShoulder",
              "l_forearm": "LeftElbow", "l_hand": "LeftWrist", "r_upper_arm": "RightShoulder",
              "r_forearm": "RightElbow", "r_hand": "RightWrist", "head": "Head"}


def _live_skeleton() -> LiveSkeleton:
    subject = load_subject("plug-in-gait-39")
    return LiveSkeleton("plug-in-gait-39", subject.skeleton, subject.markerset, world_to_skeleton(subject.skeleton))


def _truth_joints(t: np.ndarray) -> np.ndarray:
    """times (F,) s -> (F, len(TRUE_JOINT), 3) m: the actor's joints, in TRUE_JOINT's order."""
    motion = Scene.default(seed=0).part("body").motion
    at = motion.sample(motion.positions, t)
    return at[:, [motion.names.index(v) for v in TRUE_JOINT.values()]]


def _global_from_local(parents, local_xyz, local_quat):
    """Chains the local (parent-relative) poses down the hierarchy -> world positions, rotations."""
    pos, rot = np.zeros_like(local_xyz), [None] * len(parents)
    for s, p in enumerate(parents):
        r = Rotation.from_quat(local_quat[s])
        pos[s] = local_xyz[s] if p < 0 else pos[p] + rot[p].apply(local_xyz[s])
        rot[s] = r if p < 0 else rot[p] * r
    return pos, rot


def test_skeleton_component_and_parameters_as_qtm_rt_reads_them():
    skel = _live_skeleton()
    d = skel.definition
    scene = Scene.default(seed=0)
    t = np.arange(5) / RATE
    truth_markers = scene.markers_at(t)[:, :39]
    labels = list(skel.solver.markerset.labels)
    with threadpool_limits(limits=1, user_api="blas"):
        poses = [skel(Markers3D(labels, truth_markers[f:f + 1], RATE)) for f in range(len(t))]
    p = poses[-1]
    frame = StreamFrame(4, 123, np.zeros((0, 3)), skeletons=((d, p),))
    got = {}
    for kind in (Component.SKELETON, Component.SKELETON_GLOBAL):
        packet = QRTPacket(data_packet(frame, (kind,))[8:])  # qtm-rt's parser, on the body after the header
        info, skeletons = packet.get_skeletons()
        assert info.skeleton_count == 1 and len(skeletons) == 1
        got[kind] = skeletons[0]
    ids = [s[0] for s in got[Component.SKELETON_GLOBAL]]
    assert ids == list(d.ids)
    g_mm = np.array([[s[1].x, s[1].y, s[1].z] for s in got[Component.SKELETON_GLOBAL]])
    g_q = np.array([[s[2].x, s[2].y, s[2].z, s[2].w] for s in got[Component.SKELETON_GLOBAL]])
    l_mm = np.array([[s[1].x, s[1].y, s[1].z] for s in got[Component.SKELETON]])
    l_q = np.array([[s[2].x, s[2].y, s[2].z, s[2].w] for s in got[Component.SKELETON]])
    # Solved from exact markers, the world positions are the actor's joints (mm on the wire). The
    # walk bends its spine and neck where the marker set's subject has fewer joints, so even the
    # best fit (the same with 100 evaluations a frame) leaves the upper body ~0.05-0.22 mm off.
    want = 1e3 * _truth_joints(t[-1:])[0]
    at = [d.segments.index(k) for k in TRUE_JOINT]
    np.testing.assert_allclose(g_mm[at], want, atol=0.3)
    # Local poses chained down the hierarchy give the global ones.
    pos, rot = _global_from_local(d.parents, l_mm, l_q)
    np.testing.assert_allclose(pos, g_mm, atol=0.01)
    for s in range(d.n_segments):
        assert (rot[s].inv() * Rotation.from_quat(g_q[s])).magnitude() < 1e-5
    # The segment's markers, placed by its world pose, land on the measured markers.
    for s in range(d.n_segments):
        for label, off in d.markers[s]:
            placed = g_mm[s] + Rotation.from_quat(g_q[s]).apply(1e3 * off)
            np.testing.assert_allclose(placed, 1e3 * truth_markers[-1, labels.index(label)], atol=0.3)
    # A skeleton not solved yet goes out with no segments.
    info, skeletons = QRTPacket(data_packet(StreamFrame(0, 0, np.zeros((0, 3)), skeletons=((d, None),)),
                                            (Component.SKELETON,))[8:]).get_skeletons()
    assert info.skeleton_count == 1 and skeletons == [[]]

    params = RigParameters(labels, 30.0, skeletons=(d,))
    for group, rest in (("skeleton", d.rest_offsets), ("skeleton:global", d.rest_global())):
        root = ET.fromstring(parameters_xml([group], params))
        (sk,) = root.findall("./Skeletons/Skeleton")
        assert sk.get("Name") == "plug-in-gait-39"
        parent_of, position = {}, {}

        def walk(el, parent):
            for seg in el.findall("Segment"):
                parent_of[seg.get("Name")] = parent
                pos = seg.find("./Transform/Position")
                position[seg.get("Name")] = [float(pos.get(a)) for a in "XYZ"]
                walk(seg, seg.get("Name"))

        walk(sk.find("Segments"), None)
        assert sorted(parent_of) == sorted(d.segments)
        assert [parent_of[n] for n in d.segments] == [None if p < 0 else d.segments[p] for p in d.parents]
        np.testing.assert_allclose(np.array([position[n] for n in d.segments]), 1e3 * rest, atol=1e-5)
        assert sorted(m.get("Name") for m in sk.iter("Marker")) == sorted(labels)


def test_frame_rates_count_camera_frames_per_thousand_over_the_window():
    rates = FrameRates(cameras=4, window=10)
    out = [rates.add({}) for _ in range(10)]
    assert out[-1] == (0, 0)
    assert rates.add({"cam1": MISSING_DROPPED}) == (25, 0)          # 1 of 40 camera frames
    assert rates.add({"cam1": MISSING_TIMEOUT, "cam2": MISSING_UNSYNCED}) == (50, 25)
    for _ in range(8):
        rates.add({})
    assert rates.add({}) == (25, 25)  # the first miss has left the window: only the second's remain
    assert rates.add({}) == (0, 0)


async def _client(port: int, frames: int) -> tuple[str, list]:
    for _ in range(100):
        conn = await qtm_rt.connect("127.0.0.1", port=port, version="1.25", timeout=10)
        if conn is not None:
            break
        await asyncio.sleep(0.1)
    xml = await conn.get_parameters(["skeleton"])
    got, done = [], asyncio.get_running_loop().create_future()

    def on_packet(p):
        try:
            _keep(p)
        except Exception as exc:  # qtm-rt would swallow it: end the wait with it instead
            if not done.done():
                done.set_exception(exc)

    def _keep(p):
        info, markers = p.get_3d_markers()
        _, skeletons = p.get_skeletons()
        segs = skeletons[0]
        got.append((p.framenumber, info.drop_rate, info.out_of_sync_rate,
                    np.array([[m.x, m.y, m.z] for m in markers]),
                    np.array([[s[1].x, s[1].y, s[1].z, s[2].x, s[2].y, s[2].z, s[2].w] for s in segs]).reshape(-1, 7)))
        if p.framenumber >= frames - 1 and not done.done():
            done.set_result(None)

    await conn.stream_frames(frames="allframes", components=["3d", "skeleton:global"], on_packet=on_packet)
    await asyncio.wait_for(done, 120)
    await conn.stream_frames_stop()
    conn.disconnect()
    return xml, got


def _offline(take_path, calibration_path, carried: set) -> tuple[dict, dict]:
    """The take again through the same reconstruction and the same warm-started solve, skipping the
    solves the live run skipped -> ({frame: global poses (S, 7) mm, quaternion}, {frame: reasons})."""
    from host_sdk.cli.live import LiveMarkers
    from host_sdk.io.calibfile import load_calibration
    from host_sdk.io.take import Take
    from host_sdk.recon import Reconstructor

    take = Take.open(take_path)
    cal = load_calibration(calibration_path)
    live = LiveMarkers(Reconstructor([cal.cameras[n] for n in take.cameras], "plug-in-gait-39", rate_hz=RATE))
    skel = _live_skeleton()
    poses, latest = {}, None
    with threadpool_limits(limits=1, user_api="blas"):
        for fs in take.framesets(images=False):
            markers = live(fs)
            if fs.strobe.seq not in carried:
                latest = skel(markers) or latest
            poses[fs.strobe.seq] = None if latest is None else \
                np.concatenate([1e3 * latest.global_xyz, latest.global_quat], axis=1)
    return poses, dict(take.missing_reasons())


def test_live_streams_the_solved_skeleton_and_the_real_drop_rate(tmp_path):
    frames = round(RATE * SECONDS)
    cal = world_calibration(tmp_path, CAMERAS)
    take = tmp_path / "live.take"
    proc, port = _start("--rig", "sim", "--cameras", str(CAMERAS), "--rate", str(RATE), "--seconds", str(SECONDS),
                        "--calibration", str(cal), "--take", str(take), "--wait-clients", "1", "--queue", "180",
                        "--fault", f"drop:cam=1,rate={DROP}", "--json")
    try:
        xml, got = asyncio.run(_client(port, frames))
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err
    summary = json.loads(out)
    assert [k for k, *_ in got] == list(range(frames))  # every frameset, in order
    k = summary["skeleton"]
    assert k["solved"] + k["carried"] == frames and k["failed"] == 0

    d = _live_skeleton().definition
    (sk,) = ET.fromstring(xml).findall("./Skeletons/Skeleton")
    assert {s.get("Name"): int(s.get("ID")) for s in sk.iter("Segment")} == dict(zip(d.segments, d.ids.tolist()))

    offline, reasons = _offline(take, cal, set(k["carried_frames"]))
    assert sorted(offline) == list(range(frames))
    # The 2D drop rate is the take's record of missed strobes, per thousand camera frames over
    # the last second; camera 1 drops a share DROP of its frames (at random: the take says which).
    rates = FrameRates(CAMERAS, round(RATE))
    want = [rates.add(reasons.get(f, {})) for f in range(frames)]
    assert [(dr, oos) for _, dr, oos, _, _ in got] == want
    drop = np.array([dr for _, dr, _, _, _ in got])
    assert drop.max() > 0 and {c for r in reasons.values() for c in r} == {"cam1"}  # the faulty camera's, only
    assert all(oos == 0 for _, _, oos, _, _ in got)

    solved = [f for f in range(frames) if offline[f] is not None]
    assert len(solved) > frames - round(RATE)  # from the first framesets that show 3 markers on
    for f in range(frames):
        if offline[f] is None:
            assert len(got[f][4]) == 0  # nothing solved yet: no segments, as QTM sends it
            continue
        # what was streamed is the offline solve of the take's markers (float32 on the wire)
        np.testing.assert_allclose(got[f][4], offline[f], atol=0.01)
    # Against the actor's true joints at each strobe's mid-exposure.
    at = [d.segments.index(s) for s in TRUE_JOINT]
    live_mm = np.stack([got[f][4][at, :3] for f in solved])
    true_mm = 1e3 * _truth_joints(np.array(solved) / RATE + EXPOSURE_S / 2)
    err = np.linalg.norm(live_mm - true_mm, axis=2)
    carried = np.isin(solved, k["carried_frames"])
    # Half the joints within 5 mm, three in five within 10 mm: the rest are frames where 4 cameras'
    # reconstruction put a label on the wrong marker (the offline solve of the same markers errs
    # alike, above), not the solve's.
    assert np.median(err[~carried]) < 5.0 and np.mean(err[~carried] < 10.0) > 0.6


@pytest.mark.parametrize("args, message", [
    (["--skeleton", "walker.bvh"], "give --skeleton-markers TOML"),
    (["--skeleton-markers", "bind.toml"], "--skeleton-markers needs --skeleton FILE"),
    (["--skeleton", "none", "--skeleton-markers", "bind.toml"], "drop it with --skeleton none"),
    (["--skeleton", "missing.bvh", "--skeleton-markers", "missing.toml"], "missing.bvh"),
])
def test_a_bad_skeleton_option_is_one_line(args, message):
    import subprocess

    r = subprocess.run([*CLI, "live", "--rig", "sim", "--serve", "127.0.0.1:0", *args], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 1
    assert message in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_a_free_running_camera_is_the_out_of_sync_rate():
    """One camera of 3 ignores the trigger: a third of the camera frames follow no strobe."""
    rate, seconds = 30.0, 4.0
    frames = round(rate * seconds)
    proc, port = _start("--rig", "sim", "--cameras", "3", "--rate", str(rate), "--seconds", str(seconds),
                        "--skeleton", "none", "--wait-clients", "1", "--fault", "freerun:cam=1,hz=23", "--json")

    async def read() -> list:
        for _ in range(100):
            conn = await qtm_rt.connect("127.0.0.1", port=port, version="1.25", timeout=10)
            if conn is not None:
                break
            await asyncio.sleep(0.1)
        got, done = [], asyncio.get_running_loop().create_future()

        def on_packet(p):
            info, _ = p.get_3d_markers()
            got.append((info.drop_rate, info.out_of_sync_rate))
            if p.framenumber >= frames - 1 and not done.done():
                done.set_result(None)

        await conn.stream_frames(frames="allframes", components=["3d"], on_packet=on_packet)
        await asyncio.wait_for(done, 120)
        conn.disconnect()
        return got

    try:
        got = asyncio.run(read())
        proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert len(got) == frames
    assert got[-round(rate):] == [(0, 333)] * round(rate)  # the last second: 1 of 3 cameras, none lost
