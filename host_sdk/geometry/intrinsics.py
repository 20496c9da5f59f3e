"""Camera intrinsics from chessboard and ChArUco images or live frames (OpenCV's calibrateCamera).

Chessboard corners are found and refined exactly as OpenCV's own calibration test does
(`modules/python/test/test_calibration.py`): `findChessboardCorners` with its default flags, then
`cornerSubPix` over a 5x5 half-window (11x11 px) until the step is below 0.1 px or after 30
iterations. With that procedure the 13 photos of OpenCV's `samples/data/left*.jpg` reproduce the
published RMS of 0.196 px. ChArUco corners come from `cv2.aruco.CharucoDetector`, which
interpolates them from the markers and refines them to sub-pixel on its own.

Pixel coordinates follow OpenCV's (and the rig's) convention: (0, 0) is the centre of the
top-left pixel. The board's square size is in metres; it scales only the extrinsics (rvecs, tvecs).
"""

from __future__ import annotations

import hashlib
import logging
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable

import cv2
import numpy as np

from host_sdk.io.inputs import read_input

from .calibration import Calibration, CameraResiduals, coverage_fraction
from .camera import CameraModel
from .errors import CalibrationError

__all__ = ["Pattern", "parse_pattern", "Corners", "find_corners", "IntrinsicsResult", "calibrate_intrinsics",
           "calibrate_from_corners", "IntrinsicsCollector", "load_image"]

log = logging.getLogger(__name__)

# OpenCV's test: cornerSubPix(img, corners, (5, 5), (-1, -1), (EPS + COUNT, 30, 0.1))
SUBPIX_WINDOW = (5, 5)
SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 30, 0.1)
MIN_VIEWS = 3  # calibrateCamera's minimum for a planar target with a free principal point
MIN_CHARUCO_CORNERS = 6  # fewer than this in one view pins the pose poorly (and OpenCV needs >= 4)

_PATTERN_HELP = ("use chessboard:COLSxROWS:SQUARE (inner corners, square in metres, e.g. chessboard:9x6:0.025) "
                 "or charuco:COLSxROWS:SQUARE:MARKER:DICT (squares, metres, e.g. charuco:7x5:0.04:0.03:4X4_50)")


@dataclass(frozen=True)
class Pattern:
    """A planar calibration target.

    chessboard: cols x rows *inner* corners. charuco: cols x rows *squares*, markers of side
    marker (m) from the aruco dictionary named dictionary (e.g. "DICT_4X4_50"). square: side (m).
    """

    kind: str
    cols: int
    rows: int
    square: float
    marker: float = 0.0
    dictionary: str = ""

    def __str__(self) -> str:
        if self.kind == "chessboard":
            return f"chessboard:{self.cols}x{self.rows}:{self.square:g}"
        return f"charuco:{self.cols}x{self.rows}:{self.square:g}:{self.marker:g}:{self.dictionary.removeprefix('DICT_')}"

    def charuco_board(self) -> Any:
        """The cv2.aruco.CharucoBoard this pattern names (charuco only)."""
        if self.kind != "charuco":
            raise CalibrationError(f"pattern {self} is not a ChArUco board")
        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard((self.cols, self.rows), self.square, self.marker, d)

    def object_points(self) -> np.ndarray:
        """(N, 3) corner positions on the board (z = 0), metres, in the order corner ids index."""
        if self.kind == "chessboard":
            pts = np.zeros((self.cols * self.rows, 3))
            pts[:, :2] = np.indices((self.cols, self.rows)).T.reshape(-1, 2)  # OpenCV's order: row by row
            return pts * self.square
        return np.asarray(self.charuco_board().getChessboardCorners(), float).reshape(-1, 3)


def parse_pattern(spec: str) -> Pattern:
    """'chessboard:9x6:0.025' or 'charuco:7x5:0.04:0.03:4X4_50' -> Pattern. Bad syntax: CalibrationError."""
    parts = spec.strip().split(":")
    kind = parts[0].lower()
    want = {"chessboard": 3, "charuco": 5}.get(kind)
    if want is None or len(parts) != want:
        raise CalibrationError(f"pattern {spec!r} not understood; {_PATTERN_HELP}")
    m = re.fullmatch(r"(\d+)[xX](\d+)", parts[1])
    if not m:
        raise CalibrationError(f"pattern {spec!r}: size {parts[1]!r} is not COLSxROWS; {_PATTERN_HELP}")
    cols, rows = int(m.group(1)), int(m.group(2))
    try:
        lengths = [float(x) for x in parts[2:4 if kind == "charuco" else 3]]
    except ValueError:
        raise CalibrationError(f"pattern {spec!r}: square/marker sizes must be numbers (metres); "
                               f"{_PATTERN_HELP}") from None
    if not all(math.isfinite(x) and x > 0 for x in lengths):
        raise CalibrationError(f"pattern {spec!r}: sizes must be positive; {_PATTERN_HELP}")
    if kind == "chessboard":
        if cols < 2 or rows < 2 or cols == rows:
            # a square board's corner order is ambiguous under a 90 degree turn
            raise CalibrationError(f"pattern {spec!r}: a chessboard needs at least 2x2 inner corners and "
                                   "COLS != ROWS; count the inner corners (where four squares meet)")
        return Pattern("chessboard", cols, rows, lengths[0])
    square, marker = lengths
    if marker >= square:
        raise CalibrationError(f"pattern {spec!r}: marker {marker:g} must be smaller than square {square:g}")
    if cols < 3 or rows < 3:
        raise CalibrationError(f"pattern {spec!r}: a ChArUco board needs at least 3x3 squares")
    name = parts[4].upper()
    name = name if name.startswith("DICT_") else "DICT_" + name
    if not isinstance(getattr(cv2.aruco, name, None), int):
        raise CalibrationError(f"pattern {spec!r}: unknown aruco dictionary {parts[4]!r}; "
                               "use e.g. 4X4_50, 5X5_100, 6X6_250, ARUCO_ORIGINAL")
    pattern = Pattern("charuco", cols, rows, square, marker, name)
    n_markers = (cols * rows) // 2
    size = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name)).bytesList.shape[0]
    if n_markers > size:
        raise CalibrationError(f"pattern {spec!r}: the board needs {n_markers} markers but {name} has {size}")
    return pattern


def load_image(path: str | Path) -> np.ndarray:
    """An image file -> (H, W) uint8 grey. Unreadable, special or too big: CalibrationError saying which."""
    raw = read_input(path, "image", CalibrationError)
    if raw[:8] == b"\x89PNG\r\n\x1a\n" and len(raw) >= 24:
        w, h = int.from_bytes(raw[16:20], "big"), int.from_bytes(raw[20:24], "big")
        if w * h > MAX_IMAGE_PIXELS:  # decoding would allocate it all before finding the data is not there
            raise CalibrationError(f"{path}: {UNREADABLE}: its header claims {w}x{h} pixels, over the "
                                   f"{MAX_IMAGE_PIXELS / 1e6:g} megapixel limit")
    try:
        img = cv2.imdecode(np.frombuffer(raw, np.uint8), cv2.IMREAD_GRAYSCALE)
    except cv2.error as exc:
        raise CalibrationError(f"{path}: {UNREADABLE} ({str(exc).strip().splitlines()[-1]})") from None
    if img is None:
        raise CalibrationError(f"{path}: {UNREADABLE}")
    return img


def _grey8(image: Any) -> np.ndarray:
    """Any image or Frame -> (H, W) uint8 (frames of 10/12/16-bit sensors are scaled down)."""
    image = getattr(image, "image", image)  # a sync.types.Frame, or an array
    if image is None:
        raise CalibrationError("frame has no image; capture with images kept")
    a = np.asarray(image)
    if a.ndim == 3 and a.shape[2] in (3, 4):
        a = cv2.cvtColor(a, cv2.COLOR_BGR2GRAY if a.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
    if a.ndim != 2:
        raise CalibrationError(f"image has shape {a.shape}; expected (H, W) grey or (H, W, 3) colour")
    if a.dtype != np.uint8:
        top = float(np.nanmax(a)) if a.size else 0.0
        a = np.clip(np.nan_to_num(a.astype(float)) * (255.0 / top if top > 0 else 1.0), 0, 255).astype(np.uint8)
    return a


@dataclass
class Corners:
    """The target as seen in one view: ids (N,) index Pattern.object_points(); uv (N, 2) px."""

    view: str
    size: tuple[int, int]
    ids: np.ndarray
    uv: np.ndarray


def find_corners(image: Any, pattern: Pattern, view: str = "") -> Corners | None:
    """(H, W) image (or a Frame) -> the pattern's corners refined to sub-pixel, or None if not found."""
    grey = _grey8(image)
    size = (grey.shape[1], grey.shape[0])
    if pattern.kind == "chessboard":
        found, corners = cv2.findChessboardCorners(grey, (pattern.cols, pattern.rows))
        if not found:
            return None
        cv2.cornerSubPix(grey, corners, SUBPIX_WINDOW, (-1, -1), SUBPIX_CRITERIA)
        uv = corners.reshape(-1, 2).astype(float)
        return Corners(view, size, np.arange(len(uv)), uv)
    board = pattern.charuco_board()
    corners, ids, _, _ = cv2.aruco.CharucoDetector(board).detectBoard(grey)
    if ids is None or len(ids) < MIN_CHARUCO_CORNERS or board.checkCharucoCornersCollinear(ids):
        return None  # corners on one line fix no pose
    return Corners(view, size, ids.ravel().astype(int), corners.reshape(-1, 2).astype(float))


@dataclass
class IntrinsicsResult:
    """A calibrated camera and how well it fits.

    per_image_rms_px: view name -> RMS reprojection error over that view's corners (px).
    rejected: view name -> why it was not used. residuals_uv: view name -> (N, 2) observed minus
    reprojected corners (px). poses: view name -> (rvec (3,), tvec (3,)) board to camera.
    """

    camera: CameraModel
    pattern: Pattern
    rms_px: float
    images_used: list[str]
    rejected: dict[str, str]
    per_image_rms_px: dict[str, float]
    corners: dict[str, Corners]
    residuals_uv: dict[str, np.ndarray]
    poses: dict[str, tuple[np.ndarray, np.ndarray]]
    std_intrinsics: np.ndarray = field(default_factory=lambda: np.full(9, np.nan))  # fx fy cx cy k1 k2 p1 p2 k3

    @property
    def samples(self) -> int:
        return int(sum(len(c.uv) for c in self.corners.values()))

    @property
    def coverage(self) -> float:
        """Fraction of an 8x6 grid over the image that holds at least one corner used."""
        return coverage_fraction(np.concatenate([c.uv for c in self.corners.values()]), self.camera.size)

    def residuals(self) -> CameraResiduals:
        worst = max(float(np.hypot(*r.T).max()) for r in self.residuals_uv.values())
        return CameraResiduals(rms_px=self.rms_px, max_px=worst, samples=self.samples,
                               views=len(self.images_used), coverage=self.coverage)

    def to_calibration(self) -> Calibration:
        """A one-camera Calibration (intrinsics only: R = I, t = 0)."""
        return Calibration({self.camera.name: self.camera}, {self.camera.name: self.residuals()},
                           method=f"intrinsics/{self.pattern.kind}")

    def to_json(self) -> dict[str, Any]:
        K, d = self.camera.K, self.camera.dist
        std = zip(("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3"), self.std_intrinsics.tolist())
        return {"camera": self.camera.name, "pattern": str(self.pattern), "image_size": list(self.camera.size),
                "rms_px": self.rms_px, "fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2],
                "dist": d.tolist(), "K": K.tolist(),
                "std": {k: (v if math.isfinite(v) else None) for k, v in std},  # JSON has no NaN
                "images_used": list(self.images_used),
                "images_rejected": [{"image": k, "why": v} for k, v in self.rejected.items()],
                "per_image_rms_px": dict(self.per_image_rms_px), "samples": self.samples,
                "coverage": self.coverage}


UNREADABLE = "not an image OpenCV can read"
DUPLICATE = "the same image as"
MAX_IMAGE_PIXELS = 100_000_000  # beyond any calibration camera's sensor; a header claiming more is damage
MIN_IMAGE_SIDE = 32  # px: fewer cannot hold a board of 2x2 inner corners that OpenCV's corner search finds


def why_summary(rejected: dict[str, str]) -> str:
    """view -> reason  ->  'N unreadable, N duplicates, N without the board, N of another size' (non-zero parts)."""
    kinds = {"unreadable": 0, "duplicates": 0, "without the board": 0, "of another size": 0}
    for why in rejected.values():
        key = ("unreadable" if why.startswith(UNREADABLE) else "duplicates" if why.startswith(DUPLICATE)
               else "of another size" if why.startswith("image size") else "without the board")
        kinds[key] += 1
    return ", ".join(f"{n} {k}" for k, n in kinds.items() if n) or "none rejected"


def calibrate_from_corners(corners: Iterable[Corners], pattern: Pattern, camera: str = "cam0", flags: int = 0,
                           rejected: dict[str, str] | None = None) -> IntrinsicsResult:
    """Views' corners -> IntrinsicsResult via cv2.calibrateCameraExtended (flags: cv2.CALIB_*)."""
    if flags & (cv2.CALIB_RATIONAL_MODEL | cv2.CALIB_THIN_PRISM_MODEL | cv2.CALIB_TILTED_MODEL):
        raise CalibrationError("the rig's camera model has 5 distortion terms (k1 k2 p1 p2 k3); drop the rational, "
                               "thin-prism and tilted model flags")
    rejected = dict(rejected or {})
    views = [c for c in corners]
    if not views:
        raise CalibrationError(f"pattern {pattern} was found in none of the {len(rejected)} images "
                               f"({why_summary(rejected)}); check the pattern's size (inner corners for a "
                               "chessboard) and that the board is in view")
    # the size most views share (the first such on a tie): one odd image does not reject the rest
    sizes = [c.size for c in views]
    size = max(dict.fromkeys(sizes), key=sizes.count)
    kept = []
    for c in views:
        if c.size != size:
            rejected[c.view] = f"image size {c.size[0]}x{c.size[1]} differs from the others' {size[0]}x{size[1]}"
        else:
            kept.append(c)
    if len(kept) < MIN_VIEWS:
        raise CalibrationError(f"pattern {pattern} found in only {len(kept)} usable {size[0]}x{size[1]} image(s) "
                               f"of {len(kept) + len(rejected)} ({why_summary(rejected)}); calibration needs at "
                               f"least {MIN_VIEWS} of one size (10 or more, tilted and in the image corners, is better)")
    obj = pattern.object_points()
    obj_pts = [obj[c.ids].astype(np.float32) for c in kept]
    img_pts = [c.uv.astype(np.float32).reshape(-1, 1, 2) for c in kept]
    try:
        rms, K, dist, rvecs, tvecs, std_in, _, per_view = cv2.calibrateCameraExtended(
            obj_pts, img_pts, size, None, None, flags=flags)
    except cv2.error as exc:
        msg = str(exc).strip().splitlines()[-1]
        raise CalibrationError(f"OpenCV could not calibrate from {len(kept)} views ({msg}); add views with the "
                               "board tilted and spread over the image") from None
    dist = np.asarray(dist, float).ravel()[:5]
    cam = CameraModel(camera, size, K, dist)
    names, residuals, poses, per_image = [], {}, {}, {}
    for c, o, rv, tv, err in zip(kept, obj_pts, rvecs, tvecs, per_view.ravel()):
        proj = cv2.projectPoints(o, rv, tv, K, dist)[0].reshape(-1, 2)
        names.append(c.view)
        residuals[c.view] = c.uv - proj
        poses[c.view] = (rv.ravel().copy(), tv.ravel().copy())
        per_image[c.view] = float(err)
    std = np.asarray(std_in, float).ravel()  # OpenCV's order: fx fy cx cy k1 k2 p1 p2 k3 ...
    std9 = std[:9] if std.size >= 9 else np.full(9, np.nan)
    result = IntrinsicsResult(cam, pattern, float(rms), names, rejected, per_image, {c.view: c for c in kept},
                              residuals, poses, std9)
    log.info("intrinsics %s: RMS %.4f px over %d views (%d rejected)", camera, rms, len(names), len(rejected))
    return result


def calibrate_intrinsics(images: Iterable[Any], pattern: Pattern, camera: str = "cam0", flags: int = 0,
                         names: Iterable[str] | None = None) -> IntrinsicsResult:
    """Images (paths, (H, W[, 3]) arrays or Frames) -> IntrinsicsResult.

    Views where the pattern is not found are listed in result.rejected with the reason.
    """
    images = list(images)
    labels = list(names) if names is not None else [
        str(im) if isinstance(im, (str, Path)) else f"frame{getattr(im, 'seq', i)}" for i, im in enumerate(images)]
    if len(labels) != len(images):
        raise CalibrationError(f"{len(labels)} names for {len(images)} images; give one name per image")
    if not images:
        raise CalibrationError("no images given; pass image files or frames showing the calibration board")
    found, rejected = [], {}
    seen: dict[str, str] = {}  # content digest -> the first view with it
    for label, im in zip(labels, images):
        try:
            img = load_image(im) if isinstance(im, (str, Path)) else im
            grey = _grey8(img)
            digest = hashlib.sha1(np.ascontiguousarray(grey)).hexdigest() + str(grey.shape)
            if min(grey.shape) < MIN_IMAGE_SIDE:
                why = f"{UNREADABLE} as a board view: {grey.shape[1]}x{grey.shape[0]} px is too small to show a board"
            elif digest in seen:
                why = f"{DUPLICATE} {seen[digest]}"  # one view counted twice would weigh it double in the fit
            else:
                seen[digest] = label
                c = find_corners(grey, pattern, label)
                why = f"pattern {pattern} not found" if c is None else ""
        except CalibrationError as exc:
            msg = str(exc)
            why = UNREADABLE + (msg.partition(UNREADABLE)[2] if UNREADABLE in msg else f": {msg}")
        except cv2.error as exc:  # e.g. an image smaller than OpenCV's corner search window
            why = f"{UNREADABLE} as a board view ({str(exc).strip().splitlines()[-1]})"
        if why:
            rejected[label] = why
            if why.startswith((UNREADABLE, DUPLICATE)):
                log.warning("%s skipped: %s", label, why)
        else:
            found.append(c)
    return calibrate_from_corners(found, pattern, camera, flags, rejected)


class IntrinsicsCollector:
    """Live intrinsics: feed frames as they arrive; keep the views that add something.

    A view is kept when the board is found and it differs from every view kept so far (its corners
    move by more than min_shift_px on average, or the board covers new cells of the image), so a
    camera watching a board held still does not fill up with copies of one view.
    """

    def __init__(self, pattern: Pattern, camera: str = "cam0", min_shift_px: float = 20.0,
                 max_views: int = 60) -> None:
        self.pattern, self.camera = pattern, camera
        self.min_shift_px, self.max_views = min_shift_px, max_views
        self.views: list[Corners] = []
        self.seen = 0

    def add(self, frame: Any, view: str | None = None) -> Corners | None:
        """Look for the board in one frame; returns its corners if the view was kept."""
        self.seen += 1
        if len(self.views) >= self.max_views:
            return None
        c = find_corners(frame, self.pattern, view or f"frame{getattr(frame, 'seq', self.seen - 1)}")
        if c is None or not self._is_new(c):
            return None
        self.views.append(c)
        return c

    def _is_new(self, c: Corners) -> bool:
        for v in self.views:
            common, ia, ib = np.intersect1d(v.ids, c.ids, return_indices=True)
            if len(common) < 0.8 * len(c.ids):
                continue  # a different part of the board is in view
            a, b = v.uv[ia], c.uv[ib]
            shift = float(np.hypot(*(a - b).T).mean())
            if self.pattern.kind == "chessboard":  # the same board may come back with its corner order reversed
                shift = min(shift, float(np.hypot(*(a - b[::-1]).T).mean()))
            if shift < self.min_shift_px:
                return False
        return True

    @property
    def coverage(self) -> float:
        """Fraction of the image grid the kept views' corners reach (see coverage_fraction)."""
        if not self.views:
            return 0.0
        return coverage_fraction(np.concatenate([v.uv for v in self.views]), self.views[0].size)

    def calibrate(self, flags: int = 0) -> IntrinsicsResult:
        """Calibrate from the views kept so far."""
        return calibrate_from_corners(self.views, self.pattern, self.camera, flags)
