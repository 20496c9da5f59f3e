# MicroPython freeze manifest of the trigger board image (build.sh).
# The stock Raspberry Pi Pico image (its _boot.py, rp2.py, asyncio and drivers) plus the
# firmware: the portable protocol and core as the package firmware_proto, the board files as
# top-level modules, main.py frozen so that it runs at boot with no file on the board.
include("$(PORT_DIR)/boards/manifest.py")

package(
    "firmware_proto",
    files=("__init__.py", "protocol.py", "core.py", "pio_timing.py", "timecode.py"),
    base_path="../..",
)
for name in ("main.py", "pio.py", "leds.py", "transport.py"):
    module(name)
