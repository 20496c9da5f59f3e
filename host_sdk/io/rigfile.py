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
        try:
            data = tomllib.loads(path.read_text())
        except FileNotFoundError:
            raise RigFileError(f"rig file {path} does not exist; give the path of a rig TOML file, or --rig sim") \
                from None
        except OSError as exc:
            raise RigFileError(f"rig file {path}: cannot read it ({exc.strerror})") from None
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise RigFileError(f"rig file {path} is not valid TOML: {exc}") from None
        rig = cls.from_dict(data, str(path))
        rig.path = path
        return rig

    @classmethod
    def from_dict(cls, data: dict, where: str = "rig") -> "RigFile":
        """Check and convert a parsed rig file; errors name `where` and the key."""
        def fail(key: str, what: str) -> RigFileError:
            return RigFileError(f"{where}: {key}: {what}")

        if "version" not in data:
            raise fail("version", f"missing; add `version = {VERSION}` at the top")
        if data["version"] != VERSION:
            raise fail("version", f"is {data['version']!r}; this mocap-rig reads version {VERSION} rig files "
                                  "(install a newer mocap-rig, or rewrite the file as version 1)")
        board = data.get("board")
        if not isinstance(board, dict):
            raise fail("board", "missing; add a [board] table with url = \"serial:///dev/ttyACM0\"")
        url = _need(board, "url", str, "board.url", fail, 'e.g. url = "serial:///dev/ttyACM0"')
        _check_url(url, BOARDS, "board.url", fail, allow_path=True)
        rate = board.get("rate_hz", 240.0)
        if isinstance(rate, bool) or not isinstance(rate, (int, float)) or not (math.isfinite(rate) and rate > 0):
            raise fail("board.rate_hz", f"must be a positive number of Hz, got {rate!r}")
        cams_raw = data.get("cameras")
        if not isinstance(cams_raw, list) or not cams_raw:
            raise fail("cameras", "missing; add one [[cameras]] table per camera with name and url")
        cams = []
        for i, c in enumerate(cams_raw):
            key = f"cameras[{i}]"
            if not isinstance(c, dict):
                raise fail(key, "must be a table with name and url")
            name = _need(c, "name", str, f"{key}.name", fail, 'e.g. name = "cam0"')
            if not name:
                raise fail(f"{key}.name", "is empty; give every camera a name")
            curl = _need(c, "url", str, f"{key}.url", fail, 'e.g. url = "oak://MXID"')
            _check_url(curl, CAMERAS, f"{key}.url", fail)
            res = c.get("resolution")
            if res is not None:
                if not (isinstance(res, list) and len(res) == 2 and all(isinstance(v, int) and v > 0 for v in res)):
                    raise fail(f"{key}.resolution", f"must be [width, height] in pixels, got {res!r}")
                res = (res[0], res[1])
            exp = c.get("exposure_us")
            if exp is not None and (isinstance(exp, bool) or not isinstance(exp, (int, float)) or not 0 < exp <= 1e6):
                raise fail(f"{key}.exposure_us", f"must be a number of µs in (0, 1e6], got {exp!r}")
            cams.append(CameraEntry(name, curl, res, None if exp is None else float(exp)))
        names = [c.name for c in cams]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise fail("cameras", f"camera name {dup[0]!r} appears more than once; names must be unique")
        calib = data.get("calibration")
        if calib is not None and not isinstance(calib, str):
            raise fail("calibration", f"must be a file path string, got {calib!r}")
        name = data.get("name", "")
        if not isinstance(name, str):
            raise fail("name", f"must be a string, got {name!r}")
        return cls(url, cams, float(rate), name, calib)


def _need(table: dict, key: str, typ: type, full_key: str, fail, hint: str):
    if key not in table:
        raise fail(full_key, f"missing; {hint}")
    v = table[key]
    if not isinstance(v, typ):
        raise fail(full_key, f"must be a {typ.__name__}, got {v!r}")
    return v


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
