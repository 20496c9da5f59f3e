"""The trigger board's built image: UF2 files and the record of what an image was built from.

Host side only (build.sh, the image tests, the emulator harness); runs on CPython.

A UF2 file is a run of 512-byte blocks, each carrying up to 476 bytes to write at a flash
address (Microsoft's UF2 format, as picotool writes it for an RP2040: 256-byte payloads,
family ID RP2040). `write_uf2` turns the flat binary of a build into one; `read_uf2` gives back
what the blocks put in flash.
"""

import argparse
import hashlib
import json
import pathlib
import struct
import sys

UF2_MAGIC_START0 = 0x0A324655
UF2_MAGIC_START1 = 0x9E5D5157
UF2_MAGIC_END = 0x0AB16F30
UF2_FLAG_FAMILY_ID = 0x00002000
RP2040_FAMILY_ID = 0xE48BFF56
FLASH_BASE = 0x10000000  # XIP flash as the RP2040 maps it
BLOCK = 512
PAYLOAD = 256
_HEADER = struct.Struct("<8I")

# The firmware files the image freezes (manifest.py reads this list), as paths from the
# repository root: the package firmware_proto's modules the board imports, and the board files
# as top-level modules.
FROZEN_SOURCES = (
    "firmware_proto/__init__.py",
    "firmware_proto/errors.py",
    "firmware_proto/protocol.py",
    "firmware_proto/core.py",
    "firmware_proto/pio_timing.py",
    "firmware_proto/timecode.py",
    "firmware_proto/firmware/main.py",
    "firmware_proto/firmware/pio.py",
    "firmware_proto/firmware/leds.py",
    "firmware_proto/firmware/transport.py",
)

ROOT = pathlib.Path(__file__).resolve().parent.parent
IMAGE_DIR = ROOT / "firmware_proto" / "firmware" / "image"
IMAGE_UF2 = IMAGE_DIR / "mocap-rig-pico.uf2"
IMAGE_RECORD = IMAGE_DIR / "IMAGE.json"


class ImageError(ValueError):
    """A UF2 file or image record that is not what it should be."""


def write_uf2(binary, base=FLASH_BASE, family=RP2040_FAMILY_ID):
    """bytes of a flat binary at flash address base -> bytes of its UF2 file."""
    chunks = [binary[i:i + PAYLOAD] for i in range(0, len(binary), PAYLOAD)]
    out = bytearray()
    for n, chunk in enumerate(chunks):
        data = chunk.ljust(476, b"\0")
        out += _HEADER.pack(UF2_MAGIC_START0, UF2_MAGIC_START1, UF2_FLAG_FAMILY_ID,
                            base + n * PAYLOAD, len(chunk), n, len(chunks), family)
        out += data + struct.pack("<I", UF2_MAGIC_END)
    return bytes(out)


def read_uf2(data, family=RP2040_FAMILY_ID):
    """bytes of a UF2 file -> {flash address: payload bytes}, one entry per block.

    Raises ImageError for a truncated file, a bad magic number or another chip's family.
    """
    if not data or len(data) % BLOCK:
        raise ImageError("UF2 file is %d bytes, not a whole number of %d-byte blocks: "
                         "the file is truncated or not a UF2 image" % (len(data), BLOCK))
    blocks = {}
    for off in range(0, len(data), BLOCK):
        m0, m1, flags, addr, size, _n, _total, fam = _HEADER.unpack_from(data, off)
        (end,) = struct.unpack_from("<I", data, off + BLOCK - 4)
        if (m0, m1, end) != (UF2_MAGIC_START0, UF2_MAGIC_START1, UF2_MAGIC_END) or size > 476:
            raise ImageError("UF2 block at byte %d has a bad header: not a UF2 image" % off)
        if flags & UF2_FLAG_FAMILY_ID and fam != family:
            raise ImageError("UF2 block at byte %d is for chip family 0x%08x, not the RP2040's "
                             "0x%08x" % (off, fam, family))
        blocks[addr] = data[off + 32:off + 32 + size]
    return blocks


def flash_bytes(blocks, base=FLASH_BASE):
    """{address: payload} -> the flash contents from base to the last byte written (gaps 0xff)."""
    top = max(a + len(p) for a, p in blocks.items())
    flash = bytearray(b"\xff" * (top - base))
    for addr, payload in blocks.items():
        flash[addr - base:addr - base + len(payload)] = payload
    return bytes(flash)


def source_hashes(root):
    """{frozen source path: SHA-256 hex} of the firmware files under the repository root."""
    root = pathlib.Path(root)
    return {name: hashlib.sha256((root / name).read_bytes()).hexdigest() for name in FROZEN_SOURCES}


def load_record(path=IMAGE_RECORD):
    """The image record (IMAGE.json) as a dict."""
    try:
        return json.loads(pathlib.Path(path).read_text())
    except (OSError, ValueError) as exc:
        raise ImageError("cannot read the image record %s (%s): rebuild with "
                         "firmware_proto/firmware/build.sh" % (path, exc)) from None


def _write(args):
    binary = pathlib.Path(args.bin).read_bytes()
    uf2 = write_uf2(binary)
    pathlib.Path(args.uf2).write_bytes(uf2)
    record = {
        "version": 1,
        "image": pathlib.Path(args.uf2).name,
        "sha256": hashlib.sha256(uf2).hexdigest(),
        "bytes": len(uf2),
        "board": "RPI_PICO",
        "commits": dict(c.split("=", 1) for c in args.commit),
        "sources": source_hashes(ROOT),
    }
    pathlib.Path(args.record).write_text(json.dumps(record, indent=2) + "\n")


def sources_module(hashes):
    """The frozen module mocap_rig_image: the SHA-256 of each source the image froze."""
    lines = ['"""Which firmware sources this image froze: SHA-256 of each (written by build.sh)."""',
             "", "SOURCES = {"]
    lines += ["    %r: %r," % item for item in sorted(hashes.items())]
    return "\n".join(lines + ["}", ""])


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m firmware_proto.image")
    sub = parser.add_subparsers(dest="cmd", required=True)
    w = sub.add_parser("write", help="write the UF2 and its record from a build (build.sh)")
    w.add_argument("--bin", required=True)
    w.add_argument("--uf2", required=True)
    w.add_argument("--record", required=True)
    w.add_argument("--commit", action="append", default=[], metavar="NAME=SHA")
    m = sub.add_parser("sources-module", help="write the frozen module mocap_rig_image (build.sh)")
    m.add_argument("out")
    args = parser.parse_args(argv)
    if args.cmd == "write":
        _write(args)
    else:
        pathlib.Path(args.out).write_text(sources_module(source_hashes(ROOT)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
