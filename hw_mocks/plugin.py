"""The simulated hardware as mocap-rig plugins, registered through entry points (pyproject.toml):

    mocap_rig.boards    sim  -> open_board("?ppm=20&seed=1&link=pty|usb")   a mock board started for the link
                               open_board("?board=emulated")              the firmware image on an emulated RP2040
    mocap_rig.cameras   sim  -> open_camera("sim://cam0")                   a camera of the running SimRig
    mocap_rig.rigs      sim  -> open_rig("sim:cameras=8,rate=240", ...)     a whole simulated rig
    mocap_rig.commands  sim  -> hw_mocks.cli.add_parser                     `mocap-rig sim board|intrinsics`

The SDK finds these exactly as it finds a third-party backend's, and never imports hw_mocks.
"""

from __future__ import annotations

import dataclasses
from typing import Any
from urllib.parse import parse_qs, urlsplit

from firmware_proto import protocol as P
from host_sdk.board import TriggerBoard
from host_sdk.board.errors import BadURL, BoardDisconnected
from host_sdk.board.transports import SerialTransport, Transport, USBTransport
from host_sdk.cameras.base import Camera, CameraError, open_camera
from host_sdk.capture.rig import OpenRig

from .board import MockTriggerBoard
from .emulated_board import EmulatedBoard, EmulatorError
from .rig import SimRig, current_rig

_BOARD_OPTIONS = (("ppm", float), ("jitter_us", float), ("seed", int), ("board_id", str), ("channels", int))


class SimTransport:
    """A mock board (or the emulated one) started for this link; closing the link stops the board."""

    board: MockTriggerBoard | EmulatedBoard

    def __init__(self, query: str = ""):
        opts = {k: v[-1] for k, v in parse_qs(query, strict_parsing=False).items()}
        kind = opts.pop("board", "mock")
        if kind == "emulated":
            self._open_emulated(opts)
            return
        if kind != "mock":
            raise BadURL(f"sim:// board must be mock or emulated, not {kind!r}")
        link = opts.pop("link", "pty")
        kwargs: dict[str, Any] = {}
        for key, cast in _BOARD_OPTIONS:
            if key in opts:
                try:
                    kwargs[key] = cast(opts.pop(key))
                except ValueError as exc:
                    raise BadURL(f"sim:// option {key}: {exc}") from exc
        if opts:
            raise BadURL(f"unknown sim:// options {sorted(opts)}; known: {', '.join(k for k, _ in _BOARD_OPTIONS)}, link")
        if link not in ("pty", "usb"):
            raise BadURL(f"sim:// link must be pty or usb, not {link!r}")
        try:
            self.board = MockTriggerBoard(**kwargs)
        except ValueError as exc:  # an option out of range
            raise BadURL(f"sim://?{query}: {exc}") from exc
        try:
            if link == "pty":
                self._inner: Transport = SerialTransport(self.board.open_pty())
            else:
                self._inner = USBTransport(P.USB_VID, P.USB_PID, backend=self.board.usb_backend())
        except BaseException:
            self.board.close()
            raise
        self.description = f"sim://?link={link} ({self._inner.description})"

    def _open_emulated(self, opts: dict[str, str]) -> None:
        if opts:
            raise BadURL(f"sim://?board=emulated takes no other options, not {sorted(opts)}")
        try:
            self.board = EmulatedBoard()
        except EmulatorError as exc:
            raise BoardDisconnected(f"cannot start the emulated board: {exc}") from exc
        try:
            self._inner = SerialTransport(self.board.wait_serving())
        except EmulatorError as exc:
            self.board.close()
            raise BoardDisconnected(f"emulated board: {exc}") from exc
        except BaseException:
            self.board.close()
            raise
        self.description = f"sim://?board=emulated ({self._inner.description})"

    def read(self, timeout: float) -> bytes:
        return self._inner.read(timeout)

    def write(self, data: bytes) -> None:
        self._inner.write(data)

    def close(self) -> None:
        self._inner.close()
        self.board.close()


def open_board(rest: str, **kw) -> Transport:
    """sim://[?options] -> a link to a mock board started for it (rest: the URL after sim://)."""
    return SimTransport(rest.lstrip("?"))


def open_sim_camera(url: str, rig: SimRig | None = None, **kw) -> Camera:
    """sim://NAME -> the mock camera NAME of rig (default: the simulated rig running in this process)."""
    parts = urlsplit(url)
    name = parts.netloc or parts.path.lstrip("/")
    if not name:
        raise CameraError(f"{url!r} names no camera; use sim://NAME, e.g. sim://cam0")
    rig = rig or current_rig()
    if rig is None:
        raise CameraError(f"{url}: no simulated rig is running in this process, and a rig file cannot start one; "
                          "open the simulated rig whole instead, board and cameras together: "
                          "host_sdk.capture.rig.open_rig(\"sim:cameras=N,rate=HZ\") (on the command line, --rig sim). "
                          "Its cameras film no calibration board: their intrinsics come from "
                          "`mocap-rig sim intrinsics --rig SPEC --out FILE`")
    return rig.camera(name)


def open_rig(spec: str, *, rate_hz: float | None = None, cameras: int | None = None, faults: list[str] = (),
             seed: int | None = None, panel: bool = False) -> OpenRig:
    """``sim[:cameras=N,rate=HZ,seed=S,scene=...]`` -> a running simulated rig, opened as an OpenRig.

    Options given override the spec's own values. panel: the cameras film the LED timecode
    panel (sync-test; record with images), as a real rig's cameras see it on the wall.
    """
    from .leds import PanelRenderer

    kw = {k: v for k, v in (("cameras", cameras), ("rate", rate_hz), ("seed", seed)) if v is not None}
    sim = SimRig.from_spec(spec, faults=list(faults), render=PanelRenderer() if panel else None, **kw)
    try:
        board = TriggerBoard.open(sim.board_url)
        cams = [open_camera(f"sim://{n}", rig=sim) for n in sim.camera_names]
    except BaseException:
        sim.close()
        raise
    desc = {
        "version": 1, "name": "sim", "sim": spec, "faults": list(faults), "seed": sim.seed,
        "board": {"url": sim.board_url, "rate_hz": sim.rate},
        "cameras": [{"name": c.info.name, "url": c.info.url, "resolution": [c.info.width, c.info.height],
                     "exposure_us": s.exposure_us} for c, s in zip(cams, sim.sims)],
    }
    # A scene's renderer, or the LED panel's, may fall behind real time on a small machine
    # (hw_mocks.scene_render, hw_mocks.leds): the cameras say so, and a Capture of them waits for
    # their frames.
    lags = sim.scene is not None or panel
    if lags:
        for c in cams:
            c.info = dataclasses.replace(c.info, lags_real_time=True)
    return OpenRig(board, cams, sim.rate, desc, backend=sim, lags_real_time=lags)
