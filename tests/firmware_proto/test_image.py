"""The committed board image: what it froze is the firmware in the tree, and its UF2 is sound."""

import ast
import hashlib

import pytest

from firmware_proto import image as I


@pytest.fixture(scope="module")
def uf2():
    return I.IMAGE_UF2.read_bytes()


@pytest.fixture(scope="module")
def record():
    return I.load_record()


def test_record_names_the_committed_image(uf2, record):
    assert record["version"] == 1 and record["board"] == "RPI_PICO"
    assert record["image"] == I.IMAGE_UF2.name
    assert record["sha256"] == hashlib.sha256(uf2).hexdigest(), \
        "the UF2 is not the one IMAGE.json describes: rebuild with firmware_proto/firmware/build.sh"
    for name in ("micropython", "pico-sdk", "tinyusb", "mbedtls", "micropython-lib", "firmware"):
        assert len(record["commits"][name].split("-")[0]) == 40, name


def test_frozen_sources_are_the_tree_s(uf2, record):
    """The image carries the SHA-256 of each source it froze (module mocap_rig_image, written
    by build.sh into the image itself): each must be the file now in the tree."""
    flash = I.flash_bytes(I.read_uf2(uf2))
    tree = I.source_hashes(I.ROOT)
    assert set(record["sources"]) == set(I.FROZEN_SOURCES)
    stale = [name for name, sha in tree.items() if sha.encode() not in flash]
    assert not stale, (f"{stale} changed since the image was built: rebuild it with "
                       "firmware_proto/firmware/build.sh and commit the UF2")
    assert record["sources"] == tree
    # And the image is what MicroPython's rp2 port boots from: boot stage 2 at the start of
    # flash (its CRC checked by the boot ROM), MicroPython's banner, the firmware's modules.
    assert len(flash) > 256 and b"MicroPython v1.27.0" in flash
    for module in (b"pio_timing.py", b"transport.py", b"mocap_rig_image.py"):
        assert module in flash


def _imported_modules(path):
    """Top-level and firmware_proto module names a source file imports."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
            if node.module == "firmware_proto":
                names.update("firmware_proto." + a.name for a in node.names)
    return names


def test_everything_the_firmware_imports_from_the_tree_is_frozen():
    """A module of ours that a frozen file imports but the image lacks fails at boot."""
    frozen = set(I.FROZEN_SOURCES)
    firmware_dir = I.ROOT / "firmware_proto" / "firmware"
    missing = set()
    for name in I.FROZEN_SOURCES:
        for mod in _imported_modules(I.ROOT / name):
            if mod.startswith("firmware_proto."):
                path = "firmware_proto/%s.py" % mod.split(".", 1)[1].replace(".", "/")
            elif (firmware_dir / (mod + ".py")).exists():
                path = "firmware_proto/firmware/%s.py" % mod
            else:
                continue  # MicroPython's own (machine, rp2, ...)
            if path not in frozen:
                missing.add((name, path))
    assert not missing, f"imported but not frozen (add to firmware_proto.image.FROZEN_SOURCES): {sorted(missing)}"


def test_uf2_round_trips_and_places_each_block():
    binary = bytes(range(256)) * 3 + b"tail"
    blocks = I.read_uf2(I.write_uf2(binary))
    assert sorted(blocks) == [I.FLASH_BASE + 256 * i for i in range(4)]
    assert I.flash_bytes(blocks) == binary


def test_bad_uf2_files_say_what_is_wrong(uf2):
    with pytest.raises(I.ImageError, match="truncated"):
        I.read_uf2(uf2[:-100])
    broken = bytearray(uf2)
    broken[512 * 3] ^= 0xFF
    with pytest.raises(I.ImageError, match="block at byte 1536 has a bad header"):
        I.read_uf2(bytes(broken))
    other_chip = I.write_uf2(b"x" * 300, family=0xE48BFF59)
    with pytest.raises(I.ImageError, match="family 0xe48bff59"):
        I.read_uf2(other_chip)

