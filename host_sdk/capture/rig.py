"""Open a whole rig from `--rig`: a rig file (real hardware), or a rig spec a plugin opens.

    with open_rig("studio.toml") as rig:          # or "sim", "sim:cameras=8,rate=240"
        cap = Capture(rig.board, rig.cameras, rate_hz=rig.rate_hz, ...)

A rig file's board is opened with TriggerBoard.open(url) and its cameras with
open_camera(url), named as the file names them; a camera with an ``attach_board(board)``
method is handed the board (to listen to its strobes: TriggerBoard.add_strobe_listener). A spec ``NAME[:options]`` whose NAME is a
``mocap_rig.rigs`` entry point (host_sdk.plugins) goes to that plugin: ``sim`` is the
simulated rig's, found the way a third-party rig would be.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
from typing import Any

from host_sdk.board import TriggerBoard
from host_sdk.cameras.base import Camera, CameraError, open_camera
from host_sdk.errors import UsageError
from host_sdk.io.rigfile import RigFile
from host_sdk.plugins import RIGS

log = logging.getLogger(__name__)


def rig_plugin(spec: str):
    """The opener of the rig plugin a spec names (``NAME`` or ``NAME:options``); None for a rig file."""
    head = spec.partition(":")[0]
    if not head or any(c in head for c in "/\\."):
        return None  # a path (a rig file that is not there says so when loaded)
    return RIGS.get(head)


class _Renamed:
    """A camera under the name its rig file gives it (frames and info carry that name)."""

    def __init__(self, camera: Camera, name: str):
        self._cam = camera
        self.info = dataclasses.replace(camera.info, name=name)

    def configure(self, **kw) -> None:
        self._cam.configure(**kw)

    def start(self) -> None:
        self._cam.start()

    def stop(self) -> None:
        self._cam.stop()

    def read(self, timeout: float):
        f = self._cam.read(timeout)
        return None if f is None else f._replace(camera=self.info.name)

    def close(self) -> None:
        self._cam.close()


class OpenRig:
    """An open rig: board, cameras, strobe rate and the description a take stores.

    backend: what a rig plugin started to run the rig (the simulated rig, say), closed after
    the devices; None for a rig file. lags_real_time: the cameras may deliver frames later
    than real hardware would (a simulated scene rendered on a small machine), so a capture
    should wait for them rather than call them missing.
    """

    def __init__(self, board: TriggerBoard, cameras: list, rate_hz: float, description: dict, backend: Any = None,
                 exposure_us: float | None = None, lags_real_time: bool = False):
        self.board = board
        self.cameras = cameras
        self.rate_hz = rate_hz
        self.description = description
        self.backend = backend
        self.exposure_us = exposure_us
        self.lags_real_time = lags_real_time

    @property
    def camera_names(self) -> list[str]:
        return [c.info.name for c in self.cameras]

    def close(self) -> None:
        for c in self.cameras:
            try:
                c.close()
            except CameraError as exc:
                log.warning("closing %s: %s", c.info.name, exc)
        self.board.close()
        if self.backend is not None:
            self.backend.close()

    def __enter__(self) -> "OpenRig":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def open_rig(spec: str | os.PathLike, *, rate_hz: float | None = None, cameras: int | None = None,
             faults: list[str] = (), seed: int | None = None, panel: bool = False) -> OpenRig:
    """`--rig` -> an open rig.

    cameras, faults and seed are for a rig plugin (the simulated rig); a rig file names its
    own cameras. panel: the cameras must see the LED timecode panel (sync-test), which a
    simulated rig then renders and a real rig has on its wall.
    """
    spec_s = os.fspath(spec)
    if rate_hz is not None and not (math.isfinite(rate_hz) and rate_hz > 0):
        raise UsageError(f"--rate must be a positive, finite rate in Hz, got {rate_hz}")
    if cameras is not None and cameras < 1:
        raise UsageError(f"--cameras must be at least 1, got {cameras}")
    opener = rig_plugin(spec_s)
    if opener is not None:
        return opener(spec_s, rate_hz=rate_hz, cameras=cameras, faults=list(faults), seed=seed, panel=panel)
    extra = [n for n, v in (("--cameras", cameras), ("--fault", list(faults) or None), ("--seed", seed)) if v is not None]
    if extra:
        raise UsageError(f"{' and '.join(extra)} apply to the simulated rig (--rig sim) and other rig plugins only; the rig file "
                         f"{spec_s} names its own cameras")
    rf = RigFile.load(spec_s)
    return open_rig_file(rf, rate_hz=rate_hz)


def open_rig_file(rf: RigFile, *, rate_hz: float | None = None) -> OpenRig:
    board = TriggerBoard.open(rf.board_url)
    cams: list = []
    try:
        for entry in rf.cameras:
            cam = open_camera(entry.url)
            attach = getattr(cam, "attach_board", None)
            if callable(attach):  # a backend the board triggers in software (host_sdk.cameras.buffered)
                attach(board)
            cams.append(_Renamed(cam, entry.name) if cam.info.name != entry.name else cam)
            if entry.exposure_us is not None:
                cam.configure(exposure_us=entry.exposure_us, external_trigger=True)
            if entry.resolution is not None and (cam.info.width, cam.info.height) != tuple(entry.resolution):
                log.warning("camera %s delivers %dx%d, the rig file says %dx%d", entry.name, cam.info.width,
                            cam.info.height, *entry.resolution)
    except BaseException:
        for c in cams:
            c.close()
        board.close()
        raise
    desc = rf.to_dict()
    if rf.path is not None:
        desc["path"] = str(rf.path)
    return OpenRig(board, cams, rf.rate_hz if rate_hz is None else rate_hz, desc)
