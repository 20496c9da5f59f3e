# MicroPython freeze manifest of the trigger board image (build.sh).
# The stock Raspberry Pi Pico image (its _boot.py, rp2.py, asyncio and drivers) plus the
# firmware: the portable modules as the package firmware_proto, the board files as top-level
# modules, main.py frozen so that it runs at boot with no file on the board. Which files:
# firmware_proto.image.FROZEN_SOURCES, the list the image tests check against the tree.
import os
import sys

include("$(PORT_DIR)/boards/manifest.py")

ROOT = os.path.abspath("../..")  # makemanifest runs this file from its own folder
sys.path.insert(0, ROOT)
from firmware_proto.image import FROZEN_SOURCES  # noqa: E402

package("firmware_proto", base_path=ROOT,
        files=[p.split("/", 1)[1] for p in FROZEN_SOURCES if p.count("/") == 1])
for path in FROZEN_SOURCES:
    if path.startswith("firmware_proto/firmware/"):
        module(os.path.basename(path))
