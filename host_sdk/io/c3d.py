"""C3D marker files through ezc3d: ``Markers3D`` in and out, analog channels passed through.

Inside: metres. In the file: POINT:UNITS (we write ``mm``), 32-bit floats (POINT:SCALE
negative), frame numbers as the header has them. ``Markers3D.first_frame`` counts from 0 as
ezc3d does; the header's 1-based first frame is one more (py-c3d shows that one).

The fourth word of each point (C3D spec, "3D data - floating-point format"): a float holding
a signed 16-bit integer; negative means the sample is invalid (a gap), else its high byte is
the mask of cameras 1–7 that saw the point and its low byte the residual divided by
|POINT:SCALE|. A residual byte of 0 means "not a measurement" (interpolated, filtered,
filled). ezc3d 1.7 reads and writes those two bytes swapped (pyomeca/ezc3d#386), so this
module writes points and everything else through ezc3d and then codes the fourth word itself
in the file's data section, as the spec, Qualisys, Vicon and py-c3d have it.

Mapping to ``Markers3D``: NaN xyz <-> invalid; ``filled`` <-> residual byte 0 and no camera;
``residual`` <-> the residual byte (quantised to |POINT:SCALE|, NaN when the byte is 0);
``cameras`` bits 0–6 <-> the mask. A measured sample with neither residual nor cameras has
no word of its own in C3D and reads back as filled. Cameras beyond the seventh cannot be
stored (a warning says how many samples lost them).
"""

from __future__ import annotations

import logging
import math
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import MocapRigError
from ..markers import Markers3D
from .atomic import atomic_write_bytes
from .inputs import read_input
from .units import UnitsError, parse_units

__all__ = ["AnalogChannels", "C3dError", "read_c3d", "write_c3d"]

log = logging.getLogger(__name__)

_INTEL, _DEC = 84, 85  # the parameter section's processor byte (86 is MIPS)
_CAMERA_BITS = 7
_PASSED_GROUPS = ("FORCE_PLATFORM", "EVENT")  # kept with the analogs they describe


class C3dError(MocapRigError, ValueError):
    """A C3D file that cannot be read or written; the message names the file and the problem."""


@dataclass
class AnalogChannels:
    """Analog channels sampled in step with the markers.

    labels: A names. values: (S, A) float64 in each channel's units (scale and offset applied),
    S = frames x samples per frame. rate_hz: samples per second. units: A unit names.
    """

    labels: list[str]
    values: np.ndarray
    rate_hz: float
    units: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.values = np.asarray(self.values, dtype=np.float64)
        if self.values.ndim != 2 or self.values.shape[1] != len(self.labels):
            raise C3dError(f"analog values must be (samples, {len(self.labels)} channels), got {self.values.shape}")
        if not self.units:
            self.units = ["V"] * len(self.labels)


def read_c3d(path: str | Path) -> Markers3D:
    """A C3D file -> Markers3D (metres); analog channels in ``meta["analog"]`` when present.

    Raises C3dError naming the file for what is not a C3D, is cut short or is inconsistent.
    """
    import ezc3d  # imported here: its C++ library loads only for the commands that need it

    path = Path(path)
    raw = read_input(path, "C3D", C3dError)
    if len(raw) < 512 or raw[1] != 0x50:
        raise C3dError(f"{path}: not a C3D file (its second byte is {raw[1:2].hex() or 'missing'}, "
                       "a C3D has 50); is this the right file?")
    param_at = (raw[0] - 1) * 512
    if raw[0] < 2 or len(raw) < param_at + 4:
        raise C3dError(f"{path}: the header points to parameter block {raw[0]}, beyond the file's end; "
                       "the file is truncated or damaged")
    processor = raw[param_at + 3]
    if processor not in (_INTEL, _DEC):
        raise C3dError(f"{path}: processor byte {processor} is not Intel (84) or DEC (85); "
                       "the file is damaged, or a big-endian (MIPS) C3D, which ezc3d cannot read")
    # ezc3d trusts the parameter records' sizes; a damaged one can crash it outright.
    declared = _check_parameter_section(raw, param_at, path)
    _check_analog_parameters(declared, path)
    try:
        c = ezc3d.c3d(str(path))
    except Exception as e:  # ezc3d raises RuntimeError / OSError with its own words
        why = str(e).split(" If you want")[0].splitlines()[0].rstrip(". ") if str(e) else type(e).__name__
        raise C3dError(f"{path}: damaged or truncated C3D, its sections cannot be parsed ({why})") from None

    params = c["parameters"]
    point = params["POINT"]
    labels = [s.strip() for s in _param(point, "LABELS", [])]
    rate = float(_param(point, "RATE", [0.0])[0])
    xyz_file = np.asarray(c["data"]["points"], dtype=np.float64)[:3].transpose(2, 1, 0)  # (F, M, 3)
    n_frames = _declared_frames(declared, raw, processor)
    M = xyz_file.shape[1]
    if len(labels) < M:
        raise C3dError(f"{path}: {M} points but {len(labels)} labels in POINT:LABELS; the parameter section is damaged")
    labels = _unique(labels[:M])
    if not (math.isfinite(rate) and rate > 0):
        raise C3dError(f"{path}: POINT:RATE is {rate}; a C3D needs a positive frame rate")
    scale = float(_param(point, "SCALE", [-1.0])[0])
    if not (math.isfinite(scale) and scale != 0):
        raise C3dError(f"{path}: POINT:SCALE is {scale}; the parameter section is damaged")

    analog = _read_analog(path, c)
    per_frame = 0
    if analog is not None:
        ratio = analog.rate_hz / rate
        if not (ratio >= 1 and abs(ratio - round(ratio)) < 1e-6):
            raise C3dError(f"{path}: ANALOG:RATE {analog.rate_hz} Hz is not a whole multiple of POINT:RATE {rate} Hz")
        per_frame = analog.values.shape[1] * round(ratio)
        if analog.values.shape[0] != n_frames * round(ratio):
            raise C3dError(f"{path}: {n_frames} frames declared, analog data for {analog.values.shape[0]} "
                           f"of {n_frames * round(ratio)} samples; the file is truncated")
    data_start = int(_param(point, "DATA_START", [int.from_bytes(raw[16:18], "little")])[0])
    if not (raw[0] < data_start and (data_start - 1) * 512 <= len(raw)):
        raise C3dError(f"{path}: POINT:DATA_START is block {data_start}, outside the file "
                       f"({len(raw) // 512 + 1} blocks after the parameters at block {raw[0]}); the file is damaged")
    word = 4 if scale < 0 else 2
    need = (data_start - 1) * 512 + n_frames * word * (4 * M + per_frame)
    if xyz_file.shape[0] != n_frames or len(raw) < need:
        raise C3dError(f"{path}: {n_frames} frames of {M} points declared, data for "
                       f"{min(xyz_file.shape[0], n_frames)} ({len(raw)} of {need} bytes); the file is truncated")

    unit_name = (_param(point, "UNITS", [""]) or [""])[0].strip()
    if not unit_name:
        log.warning("%s: no POINT:UNITS; taking millimetres, the C3D convention", path)
        unit_name = "mm"
    try:
        metres = parse_units(unit_name)
    except UnitsError:
        raise C3dError(f"{path}: POINT:UNITS {unit_name!r} is not a length unit this reader knows "
                       "(m, cm, mm, in)") from None

    residual = np.full((n_frames, M), np.nan)
    cameras = np.zeros((n_frames, M), dtype=np.uint64)
    filled = np.zeros((n_frames, M), dtype=bool)
    if processor == _INTEL and M:
        words = _fourth_words(raw, data_start, n_frames, M, per_frame, word)
        invalid = words < 0
        mask = (words >> 8) & 0x7F
        res = words & 0xFF
        xyz_file[invalid] = np.nan
        cameras[~invalid] = mask[~invalid].astype(np.uint64)
        measured = ~invalid & (res > 0)
        residual[measured] = res[measured] * abs(scale) * metres
        filled = ~invalid & (res == 0) & (mask == 0)
    elif M:
        log.warning("%s: processor type %d (not Intel): gaps as ezc3d reads them, no residuals or camera masks",
                    path, processor)
    bad = ~np.isfinite(xyz_file).all(axis=2) & np.isfinite(xyz_file).any(axis=2)
    if bad.any():
        log.warning("%s: %d samples hold non-finite coordinates; read as gaps", path, int(bad.sum()))
    xyz_file[~np.isfinite(xyz_file).all(axis=2)] = np.nan
    xyz = xyz_file * metres
    gap = ~np.isfinite(xyz).all(axis=2)
    residual[gap], cameras[gap], filled = np.nan, 0, filled & ~gap
    meta: dict = {"source": str(path)}
    if analog is not None:
        meta["analog"] = analog
    groups = {g: {k: v["value"] for k, v in params[g].items() if k != "__METADATA__"}
              for g in _PASSED_GROUPS if g in params}
    if groups:
        meta["c3d_groups"] = groups
    first = int(c["header"]["points"]["first_frame"])
    log.debug("read %s: %d markers, %d frames at %g Hz from frame %d", path, M, n_frames, rate, first)
    return Markers3D(labels, xyz, rate, first, residual, cameras, filled, None, meta)


def write_c3d(path: str | Path, markers: Markers3D, analog: AnalogChannels | None = None) -> None:
    """Markers3D -> a C3D file in millimetres, floats, written atomically.

    analog: channels to store beside the markers; default ``markers.meta.get("analog")``. Its
    samples must be a whole multiple of the frames. Raises C3dError when they are not.
    """
    import ezc3d

    path = Path(path)
    if analog is None:
        analog = markers.meta.get("analog")
    F, M = markers.n_frames, markers.n_markers
    mm = markers.xyz * 1000.0
    finite = np.isfinite(mm).all(axis=2)
    biggest = float(np.max(np.abs(mm[finite]))) if finite.any() else 1.0
    res_mm = np.where(finite & ~markers.filled, markers.residual * 1000.0, np.nan)
    worst = float(np.nanmax(res_mm)) if np.isfinite(res_mm).any() else 0.0
    # POINT:SCALE: the spec's largest coordinate / 32000, raised if need be so that every
    # residual fits the 8-bit residual byte.
    scale = max(biggest / 32000.0, worst / 255.0, 1e-6)

    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = np.array([markers.rate_hz])
    c["parameters"]["POINT"]["LABELS"]["value"] = list(markers.labels)
    c["parameters"]["POINT"]["DESCRIPTIONS"]["value"] = [""] * M
    c["parameters"]["POINT"]["SCALE"]["value"] = np.array([-scale])
    c["header"]["points"]["first_frame"] = int(markers.first_frame)
    c.add_parameter("POINT", "UNITS", ["mm"])
    c.add_parameter("MANUFACTURER", "COMPANY", ["mocap-rig"])
    c.add_parameter("MANUFACTURER", "SOFTWARE", ["host_sdk.io.c3d"])
    # Invalid samples go in as NaN (ezc3d writes them as gaps); the fourth word is coded below.
    c["data"]["points"] = np.where(finite[..., None], mm, np.nan).transpose(2, 1, 0)
    per_frame = 0
    if analog is not None:
        S, A = analog.values.shape
        ratio = analog.rate_hz / markers.rate_hz
        if not (F and ratio >= 1 and abs(ratio - round(ratio)) < 1e-6 and S == F * round(ratio)):
            raise C3dError(f"{path}: {S} analog samples at {analog.rate_hz:g} Hz do not span the {F} marker frames "
                           f"at {markers.rate_hz:g} Hz (a whole number of samples per frame); crop the analog "
                           "channels with the markers, or leave them out")
        per_frame = round(ratio) * A
        c["parameters"]["ANALOG"]["RATE"]["value"] = np.array([analog.rate_hz])
        c["parameters"]["ANALOG"]["LABELS"]["value"] = list(analog.labels)
        c["parameters"]["ANALOG"]["DESCRIPTIONS"]["value"] = list(analog.labels)
        c.add_parameter("ANALOG", "UNITS", list(analog.units))
        c.add_parameter("ANALOG", "SCALE", np.ones(A))
        c.add_parameter("ANALOG", "OFFSET", np.zeros(A))
        c["data"]["analogs"] = analog.values.T[None]
        for group, values in markers.meta.get("c3d_groups", {}).items():
            for name, value in values.items():
                _add_parameter(c, group, name, value)

    words = _encode_fourth_words(markers, finite, res_mm, scale, path)
    # ezc3d writes to a path; the patched bytes then replace the target atomically.
    with tempfile.TemporaryDirectory(prefix="mocap-rig-c3d-") as tmp:
        scratch = os.path.join(tmp, "out.c3d")
        c.write(scratch)
        buf = bytearray(Path(scratch).read_bytes())
    # ezc3d leaves the header's copy of POINT:SCALE (words 7-8) at -1; readers check both agree.
    buf[12:16] = np.float32(-scale).astype("<f4").tobytes()
    data_start = int.from_bytes(buf[16:18], "little")
    offsets = _fourth_word_offsets(data_start, F, M, per_frame, 4).ravel()
    view = np.frombuffer(buf, dtype=np.uint8)  # writable: it shares buf's memory
    if offsets.size and offsets[-1] + 4 > view.size:
        raise C3dError(f"{path}: ezc3d wrote a data section shorter than {F} frames of {M} points")
    view[(offsets[:, None] + np.arange(4)).ravel()] = np.frombuffer(words.astype("<f4").tobytes(), np.uint8)
    atomic_write_bytes(path, bytes(buf))
    log.debug("wrote %s: %d markers, %d frames", path, M, F)


def _encode_fourth_words(markers: Markers3D, finite: np.ndarray, res_mm: np.ndarray, scale: float,
                         path: Path) -> np.ndarray:
    """(F, M) float32 fourth words per the spec: -1 for a gap, else mask << 8 | residual byte."""
    high = markers.cameras >> np.uint64(_CAMERA_BITS)
    lost = int(np.count_nonzero(finite & (high != 0)))
    if lost:
        log.warning("%s: %d samples were seen by cameras beyond the seventh; C3D stores cameras 1-7 only", path, lost)
    mask = (markers.cameras & np.uint64(0x7F)).astype(np.int64)
    mask[markers.filled] = 0
    res = np.zeros(finite.shape, dtype=np.int64)
    measured = np.isfinite(res_mm)
    # A measured residual never rounds to 0, which would call it filled.
    res[measured] = np.clip(np.rint(res_mm[measured] / scale), 1, 255).astype(np.int64)
    words = (mask << 8) | res
    return np.where(finite, words, -1).astype(np.float32)


def _add_parameter(c, group: str, name: str, value) -> None:
    """A parameter with its type kept: ezc3d's add_parameter turns integer arrays into floats."""
    from ezc3d import ezc3d as swig

    arr = np.asarray(value)
    if arr.dtype.kind in "iub" and arr.size:
        param = swig.Parameter(name)
        # Column-major, as ezc3d keeps a parameter's matrix.
        param.set(swig.VecInt([int(x) for x in arr.ravel(order="F")]), list(arr.shape))
        c["parameters"].add_parameter(group, param)
    else:
        c.add_parameter(group, name, value)


def _fourth_word_offsets(data_start: int, F: int, M: int, analog_per_frame: int, word: int) -> np.ndarray:
    """(F, M) byte offsets of each point's fourth word in the data section."""
    frame = word * (4 * M + analog_per_frame)
    base = (data_start - 1) * 512
    return base + np.arange(F)[:, None] * frame + np.arange(M)[None, :] * 4 * word + 3 * word


def _fourth_words(raw: bytes, data_start: int, F: int, M: int, analog_per_frame: int, word: int) -> np.ndarray:
    """(F, M) int64 fourth words, read from an Intel file's data section (float or integer)."""
    offsets = _fourth_word_offsets(data_start, F, M, analog_per_frame, word)
    buf = np.frombuffer(raw, dtype=np.uint8)
    chunks = buf[offsets.ravel()[:, None] + np.arange(word)]
    if word == 4:
        values = chunks.copy().view("<f4").reshape(F, M).astype(np.float64)
        # Out of a signed 16-bit word's range (a damaged file): call the sample invalid.
        values = np.where(np.isfinite(values) & (np.abs(values) < 32768), values, -1.0)
        return np.rint(values).astype(np.int64)
    return chunks.copy().view("<i2").reshape(F, M).astype(np.int64)


def _check_parameter_section(raw: bytes, start: int, path: Path) -> dict[tuple[str, str], tuple[int, bytes]]:
    """Walks the parameter records (C3D spec, "the parameter section") and refuses any whose
    sizes run past its record, its section or the file, or whose type is unknown.

    -> {(GROUP, NAME): (type, data bytes)} of every parameter, as the file has them.
    """
    end = min(len(raw), start + 512 * max(raw[start + 2], 1))
    at = start + 4
    groups: dict[int, str] = {}
    params: dict[tuple[int, str], tuple[int, bytes]] = {}

    def fail(what: str) -> C3dError:
        return C3dError(f"{path}: damaged parameter section at byte {at}: {what}; "
                        "the file is corrupt or truncated")

    while at + 2 <= end:
        name_len, ident = abs(int.from_bytes(raw[at:at + 1], "little", signed=True)), \
            int.from_bytes(raw[at + 1:at + 2], "little", signed=True)
        if name_len == 0 or ident == 0:
            break
        name = raw[at + 2:at + 2 + name_len].decode("latin-1").upper()
        p = at + 2 + name_len
        if p + 2 > end:
            raise fail("a name runs past the section")
        step = int.from_bytes(raw[p:p + 2], "little", signed=True)
        nxt = p + step if step > 0 else end
        if nxt > end or (step < 0):
            raise fail(f"the next record's offset {step} points outside the section")
        q = p + 2
        if ident > 0:
            if q + 2 > nxt:
                raise fail("a parameter record is too short for its type")
            kind, ndims = int.from_bytes(raw[q:q + 1], "little", signed=True), raw[q + 1]
            if kind not in (-1, 1, 2, 4) or ndims > 7:
                raise fail(f"parameter type {kind} with {ndims} dimensions")
            dims = raw[q + 2:q + 2 + ndims]
            size = abs(kind) * int(np.prod(list(dims), dtype=np.int64)) if ndims else abs(kind)
            params[(ident, name)] = (kind, raw[q + 2 + ndims:q + 2 + ndims + size])
            q += 2 + ndims + size
        else:
            groups[-ident] = name
        if q + 1 > nxt or q + 1 + raw[q] > nxt:
            raise fail("a record's contents run past the next record")
        if step <= 0:
            break
        at = nxt
    orphans = sorted({g for g, _ in params} - set(groups))
    if orphans:
        raise C3dError(f"{path}: damaged parameter section: parameters of group {orphans[0]}, "
                       "which is not defined; the file is corrupt")
    return {(groups[g], n): v for (g, n), v in params.items()}


def _check_analog_parameters(declared: dict, path: Path) -> None:
    """ezc3d indexes ANALOG:SCALE and ANALOG:OFFSET by channel without looking: both must cover ANALOG:USED."""
    kind, data = declared.get(("ANALOG", "USED"), (0, b""))
    used = int.from_bytes(data[:2], "little", signed=True) if kind == 2 and len(data) >= 2 else 0
    for name in ("SCALE", "OFFSET"):
        kind, data = declared.get(("ANALOG", name), (0, b""))
        have = len(data) // abs(kind) if kind else 0
        if used > 0 and have < used:
            raise C3dError(f"{path}: damaged parameter section: ANALOG:{name} has {have} values for "
                           f"{used} analog channels; the file is corrupt")


def _read_analog(path: Path, c) -> AnalogChannels | None:
    values = np.asarray(c["data"]["analogs"], dtype=np.float64)
    if values.size == 0 or values.shape[1] == 0:
        return None
    analog = c["parameters"]["ANALOG"]
    labels = [s.strip() for s in _param(analog, "LABELS", [])][:values.shape[1]]
    units = [s.strip() for s in _param(analog, "UNITS", [])][:values.shape[1]]
    rate = float(_param(analog, "RATE", [0.0])[0])
    if len(labels) != values.shape[1]:
        raise C3dError(f"{path}: {values.shape[1]} analog channels but {len(labels)} labels in ANALOG:LABELS")
    return AnalogChannels(_unique(labels), values[0].T, rate, units if len(units) == len(labels) else [])


def _declared_frames(declared: dict, raw: bytes, processor: int) -> int:
    """The frames the file promises, from its own bytes: ezc3d rewrites POINT:FRAMES to what it found."""
    kind, data = declared.get(("POINT", "LONG_FRAMES"), (0, b""))
    if kind == 4 and len(data) >= 4 and processor == _INTEL:
        return int(np.frombuffer(data[:4], "<f4")[0])
    kind, data = declared.get(("POINT", "FRAMES"), (0, b""))
    if kind == 2 and len(data) >= 2:
        return int.from_bytes(data[:2], "little")  # unsigned: files of 32768-65535 frames store it so
    first, last = int.from_bytes(raw[6:8], "little"), int.from_bytes(raw[8:10], "little")
    return last - first + 1


def _param(group: dict, name: str, default):
    entry = group.get(name) if hasattr(group, "get") else None
    if entry is None:
        return default
    value = entry["value"]
    return default if value is None else value


def _unique(labels: list[str]) -> list[str]:
    """Empty or repeated labels made unique (``*N`` for unnamed, ``name~2`` for a repeat)."""
    out: list[str] = []
    for i, s in enumerate(labels):
        s = s or f"*{i}"
        base, k = s, 2
        while s in out:
            s, k = f"{base}~{k}", k + 1
        out.append(s)
    return out
