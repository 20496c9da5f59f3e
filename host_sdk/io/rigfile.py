"""Rig files: the versioned TOML a user keeps to say which board and cameras make the rig.

    version = 1
    name = "studio-a"
    calibration = "calibration.toml"     # optional; relative to this file

    [board]
    url = "serial:///dev/ttyACM0"        # serial://PATH, usb://VID:PID[/SERIAL] or sim://
    rate_hz = 240.0                      # strobe rate

    [[cameras]]
    name = "cam0"
    url = "oak://18443010A1B2C3D400"     # oak://MXID, uvc://INDEX or sim://NAME
    resolution = [1280, 800]             # width, height in pixels
    exposure_us = 500.0

Written with tomli_w, read with tomllib. Every loading error names the file, the key and
what to do.
"""

from __future__ import annotations

import math
import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import urlsplit

import tomli_w

from firmware_proto.errors import MocapRigError
from host_sdk.plugins import BOARDS, CAMERAS, Registry

from .atomic import atomic_write_text
from .fields import Fields
from .inputs import check_nesting, read_input

VERSION = 1


class RigFileError(MocapRigError, ValueError):
    """A rig file that cannot be read or used; the message names the file and key."""


@dataclass
class CameraEntry:
    name: str
    url: str
    resolution: tuple[int, int] | None = None  # (width, height) px
    exposure_us: float | None = None

    def to_dict(self) -> dict:
        d = {"name": self.name, "url": self.url}
        if self.resolution is not None:
            d["resolution"] = list(self.resolution)
        if self.exposure_us is not None:
            d["exposure_us"] = float(self.exposure_us)
        return d


@dataclass
class RigFile:
    board_url: str
    cameras: list[CameraEntry]
    rate_hz: float = 240.0
    name: str = ""
    calibration: str | None = None  # as written in the file
    path: Path | None = field(default=None, compare=False)  # where it was loaded from

    @property
    def calibration_path(self) -> Path | None:
        """The calibration file, resolved against the rig file's folder."""
        if self.calibration is None:
            return None
        p = Path(self.calibration).expanduser()
        return p if p.is_absolute() or self.path is None else self.path.parent / p

    def to_dict(self) -> dict:
        d: dict = {"version": VERSION}
        if self.name:
            d["name"] = self.name
        if self.calibration is not None:
            d["calibration"] = self.calibration
        d["board"] = {"url": self.board_url, "rate_hz": float(self.rate_hz)}
        d["cameras"] = [c.to_dict() for c in self.cameras]
        return d

    def save(self, path: str | os.PathLike) -> None:
        """Written atomically: a crash mid-save leaves the old file or the new one, never half of one."""
        atomic_write_text(path, tomli_w.dumps(self.to_dict()))

    @classmethod
    def load(cls, path: str | os.PathLike) -> "RigFile":
        path = Path(path)
        if not path.exists() and not path.is_symlink():
            raise RigFileError(f"rig file {path} does not exist; give the path of a rig TOML file, or --rig sim")
        raw = read_input(path, "rig", RigFileError)
        check_nesting(raw, f"rig file {path}", RigFileError, toml=True)
        try:
            data = tomllib.loads(raw.decode("utf-8"))
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise RigFileError(f"rig file {path} is not valid TOML: {exc}") from None
        rig = cls.from_dict(data, str(path))
        rig.path = path
        return rig

    @classmethod
    def from_dict(cls, data: dict, where: str = "rig") -> "RigFile":
        """Check and convert a parsed rig file; errors name `where` and the key."""
        f = Fields(where, RigFileError)
        version = f.integer(data, "version", "", hint=f"add `version = {VERSION}` at the top")
        if version != VERSION:
            raise f.fail("version", f"is {version!r}; this mocap-rig reads version {VERSION} rig files "
                                    "(install a newer mocap-rig, or rewrite the file as version 1)")
        board = f.table(data, "board", "", hint='add a [board] table with url = "serial:///dev/ttyACM0"')
        url = f.string(board, "url", "board.", hint='e.g. url = "serial:///dev/ttyACM0"')
        _check_url(url, BOARDS, "board.url", f.fail, allow_path=True)
        rate = f.number(board, "rate_hz", "board.", 240.0)
        if not (math.isfinite(rate) and rate > 0):
            raise f.fail("board.rate_hz", f"must be a positive number of Hz, got {board['rate_hz']!r}")
        cams_raw = f.tables(data, "cameras", "", hint="add one [[cameras]] table per camera with name and url")
        cams = []
        for i, c in enumerate(cams_raw):
            key = f"cameras[{i}]."
            name = f.string(c, "name", key, hint='e.g. name = "cam0"', empty=False)
            curl = f.string(c, "url", key, hint='e.g. url = "oak://MXID"')
            _check_url(curl, CAMERAS, f"{key}url", f.fail)
            res = f.size(c, "resolution", key, None)
            exp = f.number(c, "exposure_us", key, None) if c.get("exposure_us") is not None else None
            if exp is not None and not 0 < exp <= 1e6:
                raise f.fail(f"{key}exposure_us", f"must be a number of µs in (0, 1e6], got {c['exposure_us']!r}")
            cams.append(CameraEntry(name, curl, res, exp))
        names = [c.name for c in cams]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise f.fail("cameras", f"camera name {dup[0]!r} appears more than once; names must be unique")
        calib = f.string(data, "calibration", "", None) if data.get("calibration") is not None else None
        name = f.string(data, "name", "", "")
        return cls(url, cams, rate, name, calib)


def _check_url(url: str, schemes: Registry, key: str, fail, allow_path: bool = False) -> None:
    """Any installed scheme (host_sdk.plugins) is accepted; allow_path: a board, which takes a bare device path too."""
    if allow_path and url.startswith("/"):
        return  # a bare device path, as the board client takes it
    parts = urlsplit(url)
    if not parts.scheme or not url.startswith(parts.scheme + "://") or parts.scheme not in schemes:
        raise fail(key, f"{url!r} is not a URL of an installed {schemes.what}; use "
                        + ", ".join(f"{s}://..." for s in schemes.names()))
    example = _EXAMPLES.get(parts.scheme)
    if example is not None and not (parts.netloc or parts.path.strip("/")):
        raise fail(key, f"{url!r} names no device; e.g. {parts.scheme}://{example}")


# Schemes whose URL must name a device (a plugin's own factory checks its URLs itself).
_EXAMPLES = {"serial": "/dev/ttyACM0", "usb": "1209:4d52", "oak": "18443010A1B2C3D400", "uvc": "0"}
