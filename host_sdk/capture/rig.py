"""Open a whole rig from `--rig`: a rig file (real hardware), or the built-in simulated rig.

    with open_rig("studio.toml") as rig:          # or "sim", "sim:cameras=8,rate=240"
        cap = Capture(rig.board, rig.cameras, rate_hz=rig.rate_hz, ...)

A rig file's board is opened with TriggerBoard.open(url) and its cameras with
open_camera(url), named as the file names them. ``sim[:...]`` starts hw_mocks' SimRig,
reached lazily by name as the sim:// camera URL does, so the SDK does not import hw_mocks
otherwise.
"""

from __future__ import annotations

import dataclasses
import importlib
import logging
import math
import os
from typing import Any

from host_sdk.board import TriggerBoard
from host_sdk.cameras.base import Camera, CameraError, open_camera
from host_sdk.io.rigfile import RigFile

log = logging.getLogger(__name__)


def is_sim_spec(spec: str) -> bool:
    return spec == "sim" or spec.startswith("sim:")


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
    """An open rig: board, cameras, strobe rate and the description a take stores."""

    def __init__(self, board: TriggerBoard, cameras: list, rate_hz: float, description: dict, sim: Any = None,
                 exposure_us: float | None = None):
        self.board = board
        self.cameras = cameras
        self.rate_hz = rate_hz
        self.description = description
        self.sim = sim
        self.exposure_us = exposure_us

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
        if self.sim is not None:
            self.sim.close()

    def __enter__(self) -> "OpenRig":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def open_rig(spec: str | os.PathLike, *, rate_hz: float | None = None, cameras: int | None = None,
             faults: list[str] = (), seed: int | None = None, render=None) -> OpenRig:
    """`--rig` -> an open rig. cameras, faults, seed and render apply to the simulated rig only."""
    spec_s = os.fspath(spec)
    if rate_hz is not None and not (math.isfinite(rate_hz) and rate_hz > 0):
        raise ValueError(f"--rate must be a positive, finite rate in Hz, got {rate_hz}")
    if cameras is not None and cameras < 1:
        raise ValueError(f"--cameras must be at least 1, got {cameras}")
    if is_sim_spec(spec_s):
        return _open_sim(spec_s, rate_hz=rate_hz, cameras=cameras, faults=list(faults), seed=seed, render=render)
    extra = [n for n, v in (("--cameras", cameras), ("--fault", list(faults) or None), ("--seed", seed)) if v is not None]
    if extra:
        raise ValueError(f"{' and '.join(extra)} apply to the simulated rig (--rig sim) only; the rig file "
                         f"{spec_s} names its own cameras")
    rf = RigFile.load(spec_s)
    return open_rig_file(rf, rate_hz=rate_hz)


def open_rig_file(rf: RigFile, *, rate_hz: float | None = None) -> OpenRig:
    board = TriggerBoard.open(rf.board_url)
    cams: list = []
    try:
        for entry in rf.cameras:
            cam = open_camera(entry.url)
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


def _open_sim(spec: str, *, rate_hz, cameras, faults, seed, render) -> OpenRig:
    rigs = importlib.import_module("hw_mocks.rig")
    kw = {k: v for k, v in (("cameras", cameras), ("rate", rate_hz), ("seed", seed), ("render", render))
          if v is not None}  # the spec's own values stand unless an option overrides them
    sim = rigs.SimRig.from_spec(spec, faults=faults, **kw)
    try:
        board = TriggerBoard.open(sim.board_url)
        cams = [open_camera(f"sim://{n}", rig=sim) for n in sim.camera_names]
    except BaseException:
        sim.close()
        raise
    desc = {
        "version": 1, "name": "sim", "sim": spec, "faults": faults, "seed": sim.seed,
        "board": {"url": sim.board_url, "rate_hz": sim.rate},
        "cameras": [{"name": c.info.name, "url": c.info.url, "resolution": [c.info.width, c.info.height],
                     "exposure_us": s.exposure_us} for c, s in zip(cams, sim.sims)],
    }
    return OpenRig(board, cams, sim.rate, desc, sim=sim)
