"""Wand extrinsics on a simulated 8-camera ring: labelling, spanning tree, and the whole calibration
against ground truth. Observations are the scene's wand (hw_mocks.scene) projected with the true
cameras plus Gaussian noise at the blob detector's precision, so the truth is exact.

The solution lives in camera 0's frame; it is compared with the truth after the rigid transform
that maps solved camera 0 onto true camera 0 (no scale: the scale is the wand's to get right).
"""

from __future__ import annotations

import argparse
import functools
import json
import logging

import numpy as np
import pytest

from host_sdk.geometry.camera import CameraModel
from host_sdk.geometry.errors import CalibrationError
from host_sdk.geometry.wand import Wand, calibrate_wand, covisibility, label_wand_blobs, spanning_tree, wand_stats
from hw_mocks.scene.layout import ring_layout
from hw_mocks.scene.wand import WAND_SPACING_M
from hw_mocks.scene.wand import Wand as SceneWand

from host_sdk.cli.calibrate_extrinsics import add_commands
from host_sdk.geometry.observations import blobs_from_take
from host_sdk.geometry.calibration import Calibration
from host_sdk.io.calibfile import load_calibration, save_calibration
from host_sdk.io.take import Take, TakeWriter
from host_sdk.vision import detect_blobs
from hw_mocks.scene import Scene
from hw_mocks.scene_render import render_take
from sync.types import Frame, FrameSet, Strobe

SIGMA_PX = 0.05  # the blob detector's centroid precision on well-lit markers
WAND = Wand(WAND_SPACING_M)


def intrinsics_only(cameras):
    """The cameras as an intrinsic calibration hands them over: no pose."""
    return [CameraModel(c.name, c.size, c.K.copy(), c.dist.copy()) for c in cameras]


def wand_observations(cameras, n_frames: int, sigma: float, seed: int, dropout: float = 0.03,
                      spacing=WAND_SPACING_M):
    """-> true wand points (F, M, 3) and labelled noisy pixels (C, F, M, 2), NaN if not seen."""
    rng = np.random.default_rng(seed)
    X = SceneWand(seed=seed, spacing=spacing).positions_at(np.arange(n_frames) * 0.05)
    M = len(spacing)
    obs = np.full((len(cameras), n_frames, M, 2), np.nan)
    for c, cam in enumerate(cameras):
        uv = cam.project(X.reshape(-1, 3)).reshape(n_frames, M, 2) + rng.normal(0, sigma, (n_frames, M, 2))
        vis = cam.in_image(uv, 3.0) & (rng.random((n_frames, M)) > dropout)
        obs[c][vis] = uv[vis]
    return X, obs


def scramble(obs: np.ndarray, seed: int, spurious: float = 0.02) -> np.ndarray:
    """Labelled (C, F, M, 2) -> unlabelled blobs (C, F, M + 1, 2): shuffled, sometimes one extra reflection."""
    rng = np.random.default_rng(seed)
    C, F, M, _ = obs.shape
    out = np.full((C, F, M + 1, 2), np.nan)
    for c in range(C):
        for f in range(F):
            b = obs[c, f][np.all(np.isfinite(obs[c, f]), axis=1)]
            if rng.random() < spurious:
                b = np.vstack([b, rng.uniform(0, 800, 2)])
            out[c, f, :len(b)] = b[rng.permutation(len(b))]
    return out


def align_by_camera0(solved, truth):
    """Solved cameras (camera 0's frame) -> the same in the true world, via solved camera 0 = true camera 0."""
    R0, t0 = truth[0].R, truth[0].t
    # X_solved = R0 X_world + t0, so x_c = R_s X_solved + t_s = (R_s R0) X_world + (R_s t0 + t_s)
    return [CameraModel(s.name, s.size, s.K, s.dist, s.R @ R0, s.R @ t0 + s.t) for s in solved]


def pose_errors(cams, truth):
    """-> centre errors (C,) mm and rotation errors (C,) degrees."""
    import cv2

    d_mm = np.array([1e3 * np.linalg.norm(a.center - b.center) for a, b in zip(cams, truth)])
    d_deg = np.array([np.degrees(np.linalg.norm(cv2.Rodrigues(a.R @ b.R.T)[0])) for a, b in zip(cams, truth)])
    return d_mm, d_deg


@functools.lru_cache(maxsize=None)
def ring_calibration(n_cameras: int = 8, n_frames: int = 1500, sigma: float = SIGMA_PX, seed: int = 4):
    """The whole path from unlabelled blobs: -> (truth cameras, labelled, WandCalibration, true points)."""
    truth = ring_layout(n_cameras)
    X, obs = wand_observations(truth, n_frames, sigma, seed)
    labelled = label_wand_blobs(scramble(obs, seed), WAND, truth)
    return truth, obs, labelled, calibrate_wand(labelled, intrinsics_only(truth), WAND), X


def test_labelling_matches_truth_and_drops_ambiguous_frames():
    truth, obs, labelled, _, _ = ring_calibration()
    kept = np.all(np.isfinite(labelled), axis=(2, 3))
    full = np.all(np.isfinite(obs), axis=(2, 3))
    assert not np.any(kept & ~full)                      # a frame missing a marker is never kept
    assert np.array_equal(labelled[kept], obs[kept])     # every kept frame labelled as the truth
    assert kept.sum() >= 0.85 * full.sum()               # and few good frames are lost


def test_labelling_ignores_strays_but_not_a_second_wand_or_a_missing_marker():
    truth = ring_layout(2)
    _, obs = wand_observations(truth, 50, SIGMA_PX, 1, dropout=0.0)
    full = np.all(np.isfinite(obs), axis=(2, 3))
    blobs = np.full(obs.shape[:2] + (6, 2), np.nan)
    blobs[:, :, :3] = obs
    blobs[0, :, 3] = [100.0, 100.0]                      # camera 0: a reflection in every frame
    blobs[1, :, 3:] = obs[1] + [0.0, 40.0]               # camera 1: a second wand-like line
    blobs[0, :5, 1] = np.nan                             # camera 0, frames 0-4: the middle marker missed
    lab = label_wand_blobs(blobs, WAND, truth)
    keep0 = full[0] & (np.arange(50) >= 5)
    assert keep0.sum() > 30 and np.array_equal(lab[0][keep0], obs[0][keep0])
    assert np.all(np.isnan(lab[0, :5]))
    assert np.all(np.isnan(lab[1]))
    with pytest.raises(CalibrationError, match="give the cameras"):
        label_wand_blobs(blobs, Wand((0.0, 0.5)))
    with pytest.raises(CalibrationError, match="unequal spacing"):
        Wand((0.0, 0.25, 0.5))


def test_two_marker_wand_labelled_by_epipolar_geometry_and_calibrated():
    truth = ring_layout(8)
    wand2 = Wand((0.0, 0.5))
    _, obs = wand_observations(truth, 1200, SIGMA_PX, 6, spacing=wand2.offsets)
    lab = label_wand_blobs(scramble(obs, 6), wand2, truth)
    kept = np.all(np.isfinite(lab), axis=(2, 3))
    full = np.all(np.isfinite(obs), axis=(2, 3))
    assert not np.any(kept & ~full) and kept.sum() >= 0.8 * full.sum()
    # index 0 is one marker in every camera of a frame (which one is camera 0's stored order)
    same = np.all(np.isclose(lab, obs), axis=(2, 3))
    swapped = np.all(np.isclose(lab, obs[:, :, ::-1]), axis=(2, 3))
    assert np.all(same | swapped | ~kept)
    mixed = (same & kept).any(axis=0) & (swapped & kept).any(axis=0)
    assert not mixed.any()
    cal = calibrate_wand(lab, intrinsics_only(truth), wand2)
    d_mm, d_deg = pose_errors(align_by_camera0(cal.cameras, truth), truth)
    assert d_mm.max() < 1.0 and d_deg.max() < 0.05, (d_mm, d_deg)
    assert abs(1e3 * cal.stats.length_mean_m - 500.0) < 0.05 and 1e3 * cal.stats.length_sd_m <= 0.2


def test_spanning_tree_keeps_the_best_shared_edges():
    W = np.array([[0, 50, 5, 0], [50, 0, 40, 1], [5, 40, 0, 30], [0, 1, 30, 0]])
    assert sorted(spanning_tree(W)) == [(0, 1), (1, 2), (2, 3)]
    W2 = np.array([[0, 9, 0], [9, 0, 0], [0, 0, 0]])
    with pytest.raises(CalibrationError, match=r"\['c'\]"):
        spanning_tree(W2, ["a", "b", "c"])


def test_covisibility_counts_whole_wand_frames():
    lab = np.full((2, 4, 3, 2), np.nan)
    lab[:, :3] = 1.0
    lab[1, 0, 2] = np.nan                                # camera 1 misses a marker in frame 0
    assert covisibility(lab).tolist() == [[0, 2], [2, 0]]


def test_ring_calibration_matches_truth(caplog):
    caplog.set_level(logging.INFO)
    truth, _, labelled, cal, _ = ring_calibration()
    d_mm, d_deg = pose_errors(align_by_camera0(cal.cameras, truth), truth)
    assert d_mm.max() < 1.0, d_mm
    assert d_deg.max() < 0.05, d_deg
    # the noise floor: the same statistics from the true cameras on the same observations
    floor = wand_stats(labelled, truth, WAND)
    assert 0.98 * floor.rms_px <= cal.stats.rms_px <= 1.02 * floor.rms_px   # fitting absorbs a little noise
    assert np.all(cal.stats.per_camera_rms_px <= 1.05 * floor.per_camera_rms_px)
    assert cal.stats.rms_px < SIGMA_PX * np.sqrt(2)        # the 2D residual norm of pure noise, sqrt(2) sigma
    assert abs(1e3 * cal.stats.length_mean_m - 500.0) < 0.05
    assert 1e3 * cal.stats.length_sd_m <= min(0.2, 1.1 * 1e3 * floor.length_sd_m)
    assert np.array_equal(cal.stats.samples_per_camera, np.all(np.isfinite(labelled), axis=(2, 3)).sum(axis=1))
    assert len(cal.edges) == len(truth) - 1
    # as a Calibration: the same cameras, the wand in metres against its nominal, each camera's figures
    c = cal.to_calibration()
    assert c.method == "wand" and list(c.cameras) == [t.name for t in truth] and c.wand is cal.stats
    assert c.wand.nominal_m == WAND.length and abs(c.wand.length_mean_m - 0.5) < 5e-5
    for i, t in enumerate(truth):
        r = c.residuals[t.name]
        assert r.rms_px == cal.stats.per_camera_rms_px[i] and r.views == cal.stats.samples_per_camera[i]
        assert r.samples == np.isfinite(cal.bundle.residuals[i]).sum() and 0.15 < r.coverage <= 1


def test_calibration_needs_enough_wand_frames():
    truth = ring_layout(3)
    _, obs = wand_observations(truth, 300, SIGMA_PX, 2)
    obs[2, 10:] = np.nan
    with pytest.raises(CalibrationError, match="cam2"):
        calibrate_wand(obs, intrinsics_only(truth), WAND)


# --- the real path: frames rendered by the mock cameras' renderer, markers found by the detector,
# --- a take on disk, the CLI.

RENDER_PERIOD_S = 0.1      # one frame in twelve of a 120 Hz take: the wand moves between them


@functools.lru_cache(maxsize=None)
def rendered(n_wand: int = 300, n_lframe: int = 30):
    """The scene's calibration take rendered (hw_mocks.scene_render) and detected (host_sdk.vision).

    The wand is waved for n_wand frames, then leaves; the L-frame lies at the world origin
    throughout. -> (true cameras, scene, frame times (F,), [{camera: Detections}] per frame).
    """
    cams = ring_layout(8)
    t_end = n_wand * RENDER_PERIOD_S
    scene = Scene.calibration(seed=3, present=(-1.0, t_end))
    times = np.r_[np.arange(n_wand) * RENDER_PERIOD_S, t_end + 1.0 + np.arange(n_lframe) * RENDER_PERIOD_S]
    dets = [{cam.name: detect_blobs(img, camera=cam.name, seq=i) for cam, img in zip(cams, images)}
            for i, (_, images, _) in enumerate(render_take(scene, cams, times))]
    return cams, scene, times, dets


def write_take(path, cams, dets, times) -> str:
    """Detections per frame -> a take file, as `mocap-rig record --detect` writes one."""
    w = TakeWriter(path, rig={"name": "sim-ring"}, cameras=[c.name for c in cams])
    strobes = [Strobe(i, int(round(t * 1e6))) for i, t in enumerate(times)]
    w.write_strobes(strobes)
    for s, d in zip(strobes, dets):
        frames = {n: Frame(n, s.seq, s.t_board_us, 0, None) for n in d}
        w.write_frameset(FrameSet(s, frames, d, ()))
    w.close()
    return str(path)


def write_intrinsics(path, cams) -> str:
    """The rig's intrinsic calibration file (as `calibrate intrinsics` leaves it): no poses."""
    save_calibration(Calibration({c.name: c for c in intrinsics_only(cams)}, method="intrinsics"), path)
    return str(path)


def cli(capsys, *argv) -> dict:
    """Run one of our calibrate subcommands with --json -> its JSON output."""
    ap = argparse.ArgumentParser()
    add_commands(ap.add_subparsers())
    args = ap.parse_args([*argv, "--json"])
    assert args.func(args) == 0
    return json.loads(capsys.readouterr().out)


def wand_cli(tmp_path, capsys):
    """A wand take of the rendered frames through `calibrate wand` -> (truth, take path, JSON, calibration)."""
    cams, scene, times, dets = rendered()
    n = int(np.sum(times < scene.part("wand").present[1]))
    take = write_take(tmp_path / "wand.take", cams, dets[:n], times[:n])
    out = tmp_path / "calibration.toml"
    js = cli(capsys, "wand", "--take", take, "--intrinsics", write_intrinsics(tmp_path / "intrinsics.toml", cams),
             "--wand-length", "500", "--wand-middle", "200", "--out", str(out), "--report", str(tmp_path / "q.png"))
    assert (tmp_path / "q.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"  # the quality report
    return cams, take, js, load_calibration(out, max_age_days=None)


def test_rendered_wand_take_through_detection_matches_truth(tmp_path, capsys):
    truth, take, js, cal = wand_cli(tmp_path, capsys)
    solved = [cal.cameras[c.name] for c in truth]
    d_mm, d_deg = pose_errors(align_by_camera0(solved, truth), truth)
    assert d_mm.max() < 1.0, d_mm
    assert d_deg.max() < 0.05, d_deg
    # the noise floor: the true cameras on the same labelled detections
    labelled = label_wand_blobs(blobs_from_take(Take.open(take), 12), WAND, truth)
    floor = wand_stats(labelled, truth, WAND)
    assert js["rms_px"] <= 1.02 * floor.rms_px
    assert js["wand_length_sd_mm"] <= min(0.2, 1.1 * 1e3 * floor.length_sd_m)
    assert abs(js["wand_length_mean_mm"] - 500.0) < 0.1
    assert min(c["samples"] for c in js["cameras"].values()) >= 200
    assert all(0.15 <= c["coverage"] <= 1 for c in js["cameras"].values())
    assert cal.method == "wand" and abs(cal.wand.length_mean_m - 0.5) < 1e-4
    assert not js["warnings"]


@pytest.mark.long
def test_live_sim_recording_calibrates_to_truth(tmp_path, capsys):
    """`mocap-rig record` on the simulated rig filming the wand (real time: 30 s), then wand and
    ground on that one take (the L-frame lies in view throughout)."""
    from host_sdk.cli.main import main

    take = str(tmp_path / "live.take")
    assert main(["record", "--rig", "sim:scene=wand,cameras=8,rate=10", "--seconds", "30", "--detect",
                 "--out", take]) == 0
    capsys.readouterr()
    truth = ring_layout(8, seed=0)
    js = cli(capsys, "wand", "--take", take, "--intrinsics", write_intrinsics(tmp_path / "i.toml", truth),
             "--wand-length", "500", "--wand-middle", "200", "--out", str(tmp_path / "c.toml"))
    assert js["wand_length_sd_mm"] <= 0.2
    cli(capsys, "ground", "--take", take, "--calibration", str(tmp_path / "c.toml"), "--out", str(tmp_path / "w.toml"))
    world = load_calibration(tmp_path / "w.toml", max_age_days=None)
    d_mm, d_deg = pose_errors([world.cameras[c.name] for c in truth], truth)
    assert d_mm.max() < 1.0 and d_deg.max() < 0.05, (d_mm, d_deg)


def test_wand_cli_names_the_real_cause(tmp_path, capsys):
    """A one-camera take, and --markers 2 on a 3-marker take, each get the error that says what is wrong."""
    cams, scene, times, dets = rendered()
    n = int(np.sum(times < scene.part("wand").present[1]))
    intrinsics = write_intrinsics(tmp_path / "intrinsics.toml", cams)
    one = write_take(tmp_path / "one.take", cams[:1], [{cams[0].name: d[cams[0].name]} for d in dets[:n]], times[:n])
    with pytest.raises(ValueError, match=r"has 1 camera \(cam0\); a wand calibration needs at least 2 cameras"):
        cli(capsys, "wand", "--take", one, "--intrinsics", intrinsics, "--wand-length", "500")
    with pytest.raises(CalibrationError, match="at least 2 cameras"):
        label_wand_blobs(np.full((1, 5, 3, 2), np.nan), WAND)
    take = write_take(tmp_path / "wand.take", cams, dets[:n], times[:n])
    with pytest.raises(CalibrationError,
                       match=r"shows [34] blobs in most of its \d+ frames .* and 2 in only 0, .* check --markers"):
        cli(capsys, "wand", "--take", take, "--intrinsics", intrinsics, "--wand-length", "500", "--markers", "2")
    out = tmp_path / "c.toml"
    with pytest.raises(ValueError, match=r"^--report .*q\.txt: the quality report is a PNG"):
        cli(capsys, "wand", "--take", take, "--intrinsics", intrinsics, "--wand-length", "500", "--out", str(out),
            "--report", str(tmp_path / "q.txt"))
    assert not out.exists()  # checked before the work, so nothing was written
