"""Chessboard and ChArUco boards rendered in a strongly distorted camera, found by OpenCV's detectors."""

import cv2
import numpy as np
import pytest

from host_sdk.geometry.camera import CameraModel
from hw_mocks.scene import SceneError
from hw_mocks.scene.boards import CharucoTarget, Chessboard, board_pose_in_view, render_board_view

STRONG = (-0.38, 0.16, 0.0025, -0.0018, -0.03)


def _camera(dist=STRONG):
    return CameraModel.look_at("c", (1280, 800), 800.0, (0.0, -1.0, 1.0), (0.0, 0.0, 1.0), dist=dist,
                               principal=(647.3, 396.8))


@pytest.mark.parametrize("pose", [
    dict(at_px=(900, 250), tilt_deg=(20, -15), roll_deg=10),
    dict(at_px=(380, 540), tilt_deg=(-20, 15), roll_deg=-25),
])
def test_chessboard_found_where_the_model_projects_its_corners(pose):
    cam = _camera()
    board = Chessboard(9, 6, 0.03)
    R, t = board_pose_in_view(cam, board, 0.45, **pose)
    img, truth = render_board_view(cam, board, R, t, rng=np.random.default_rng(2))
    assert np.isfinite(truth.corners_px).all()
    found, c = cv2.findChessboardCorners(img, (9, 6), flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
    assert found
    c = cv2.cornerSubPix(img, c, (11, 11), (-1, -1),
                         (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 100, 1e-5)).reshape(-1, 2)
    d = np.linalg.norm(c[:, None] - truth.corners_px[None], axis=-1)
    match = d.argmin(axis=1)
    assert len(set(match)) == 54  # one detected corner per true one
    err = d.min(axis=1)
    # cornerSubPix itself is biased by up to ~0.05 px per axis with the corner's sub-pixel
    # phase, even on an ideal image: most of what is left here is the detector's.
    assert np.sqrt(np.mean(err ** 2)) < 0.1 and err.max() < 0.25
    # The undistorted projections are pixels away: the board is drawn through the lens model.
    flat = CameraModel("c", cam.size, cam.K, np.zeros(5), cam.R, cam.t).project(truth.corners_board @ R.T + t)
    assert np.sqrt(np.mean(np.sum((flat - truth.corners_px) ** 2, axis=1))) > 3.0


def test_charuco_detected_with_its_ids():
    cam = _camera()
    target = CharucoTarget(7, 5, 0.04, 0.03)
    R, t = board_pose_in_view(cam, target, 0.6, at_px=(420, 480), tilt_deg=(-20, 10), roll_deg=-5)
    img, truth = render_board_view(cam, target, R, t, rng=np.random.default_rng(4))
    corners, ids, _, marker_ids = cv2.aruco.CharucoDetector(target.cv_board()).detectBoard(img)
    assert marker_ids is not None and len(marker_ids) == 17  # every ArUco marker of a 7x5 board
    assert ids is not None and len(ids) == len(target.corners()) == 24
    err = np.linalg.norm(corners.reshape(-1, 2) - truth.corners_px[ids.ravel()], axis=1)
    assert np.sqrt(np.mean(err ** 2)) < 0.2


def test_board_behind_the_camera_is_a_clear_error():
    cam = _camera()
    board = Chessboard()
    R, t = board_pose_in_view(cam, board, 0.5)
    behind = 2 * cam.center - (R @ np.array([0.15, 0.1, 0]) + t)  # mirrored through the camera centre
    with pytest.raises(SceneError, match="behind the camera"):
        render_board_view(cam, board, R, behind - R @ np.array([0.15, 0.1, 0]))


def test_board_past_the_distortion_fold_is_not_drawn():
    # k1 = -0.3 folds back at 46 deg off-axis: a board 70 deg off-axis is outside the lens's field
    # (it would otherwise land inside the image, folded), so it is refused, never drawn.
    lens = (-0.3, 0.0, 0.0, 0.0, 0.0)
    cam = CameraModel.look_at("a", (640, 480), 500.0, (0.0, 0.0, 1.0), (0.0, 1.0, 1.0), dist=lens)
    aside = np.radians(70)
    other = CameraModel.look_at("b", (640, 480), 500.0, (0.0, 0.0, 1.0),
                                (np.sin(aside), np.cos(aside), 1.0), dist=lens)
    board = Chessboard(9, 6, 0.03)
    R, t = board_pose_in_view(other, board, 0.5)
    with pytest.raises(SceneError, match="outside its lens's field"):
        render_board_view(cam, board, R, t, rng=np.random.default_rng(3))
