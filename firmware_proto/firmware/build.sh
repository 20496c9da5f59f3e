#!/usr/bin/env bash
# Builds the trigger board image: MicroPython's rp2 port for the Raspberry Pi Pico with this
# firmware frozen in (manifest.py), from the pinned source commits below, into
# image/mocap-rig-pico.uf2, and writes image/IMAGE.json (the commits, the firmware tree it was
# built from, the SHA-256 of each frozen source and of the image). See README.md, "The image".
#
# Needs: git, python3, make, the host's cc (for mpy-cross), cmake >= 3.13 and
# gcc-arm-none-eabi with libnewlib-arm-none-eabi (Debian: apt-get install -y gcc-arm-none-eabi
# libnewlib-arm-none-eabi cmake).
#
# Sources come from GitHub by default; point any of MICROPYTHON_GIT, PICO_SDK_GIT, TINYUSB_GIT,
# MBEDTLS_GIT, MICROPYTHON_LIB_GIT at another clone (a path or URL) holding the same commits.
# BUILD_DIR (default /tmp/mocap-rig-image) holds the sources and the build tree.
set -euo pipefail

HERE="$(cd "$(dirname "$0")" && pwd)"
ROOT="$(cd "$HERE/../.." && pwd)"
BUILD_DIR="${BUILD_DIR:-/tmp/mocap-rig-image}"
OUT_DIR="${OUT_DIR:-$HERE/image}"
BOARD=RPI_PICO

# MicroPython v1.27.0 and the submodule commits that release pins.
MICROPYTHON_COMMIT=78ff170de9e32c79db6e64d3e33d2bd60002bdcd
PICO_SDK_COMMIT=9a4113fbbae65ee82d8cd6537963bc3d3b14bcca
TINYUSB_COMMIT=aa0fc2e08f1c2dd6f026a431e8989357fbb4c5bf
MBEDTLS_COMMIT=107ea89daaefb9867ea9121002fbbdf926780e98
MICROPYTHON_LIB_COMMIT=6ae440a8a144233e6e703f6759b7e7a0afaa37a4

MICROPYTHON_GIT="${MICROPYTHON_GIT:-https://github.com/micropython/micropython.git}"
PICO_SDK_GIT="${PICO_SDK_GIT:-https://github.com/raspberrypi/pico-sdk.git}"
TINYUSB_GIT="${TINYUSB_GIT:-https://github.com/hathach/tinyusb.git}"
MBEDTLS_GIT="${MBEDTLS_GIT:-https://github.com/Mbed-TLS/mbedtls.git}"
MICROPYTHON_LIB_GIT="${MICROPYTHON_LIB_GIT:-https://github.com/micropython/micropython-lib.git}"

# checkout URL COMMIT DIR: DIR holds URL's tree at COMMIT (cloned once, then reused).
checkout() {
    local url="$1" commit="$2" dir="$3"
    if [ ! -d "$dir/.git" ]; then
        rm -rf "$dir"
        git clone --quiet --no-checkout "$url" "$dir"
    fi
    # A file absent from a partial clone is reported and left out (the build fails if it needs
    # it) and marked so that git, and so MicroPython's version string, does not count it a change.
    git -C "$dir" -c advice.detachedHead=false checkout --quiet --force "$commit" 2>/dev/null || true
    if [ "$(git -C "$dir" rev-parse HEAD)" != "$commit" ]; then
        echo "build.sh: $url has no commit $commit; point the *_GIT variable at a clone that has it" >&2
        exit 1
    fi
    local missing
    missing="$(git -C "$dir" ls-files --deleted)"
    if [ -n "$missing" ]; then
        echo "build.sh: $url at $commit lacks (left out): $(echo "$missing" | tr '\n' ' ')" >&2
        echo "$missing" | git -C "$dir" update-index --skip-worktree --stdin
    fi
}

command -v arm-none-eabi-gcc >/dev/null || {
    echo "build.sh: arm-none-eabi-gcc not found: apt-get install -y gcc-arm-none-eabi libnewlib-arm-none-eabi cmake" >&2
    exit 1
}

MPY="$BUILD_DIR/micropython"
mkdir -p "$BUILD_DIR"
checkout "$MICROPYTHON_GIT" "$MICROPYTHON_COMMIT" "$MPY"
checkout "$PICO_SDK_GIT" "$PICO_SDK_COMMIT" "$MPY/lib/pico-sdk"
checkout "$TINYUSB_GIT" "$TINYUSB_COMMIT" "$MPY/lib/tinyusb"
checkout "$MBEDTLS_GIT" "$MBEDTLS_COMMIT" "$MPY/lib/mbedtls"
checkout "$MICROPYTHON_LIB_GIT" "$MICROPYTHON_LIB_COMMIT" "$MPY/lib/micropython-lib"

# The image carries the SHA-256 of every frozen firmware source (module mocap_rig_image), so
# a test can tell from the UF2 alone whether it was built from the files in the tree.
GEN="$BUILD_DIR/gen"
mkdir -p "$GEN"
(cd "$ROOT" && python3 -m firmware_proto.image sources-module "$GEN/mocap_rig_image.py")
cat > "$GEN/manifest.py" <<EOF
include("$HERE/manifest.py")
module("mocap_rig_image.py", base_path="$GEN")
EOF

# The build date in MicroPython's banner: the release's commit date, so a rebuild is the same.
SOURCE_DATE_EPOCH="$(git -C "$MPY" log -1 --format=%ct "$MICROPYTHON_COMMIT")"
export SOURCE_DATE_EPOCH

make -C "$MPY/mpy-cross" -j"$(nproc)" >/dev/null
cmake -S "$MPY/ports/rp2" -B "$BUILD_DIR/build-$BOARD" -DMICROPY_BOARD="$BOARD" \
    -DMICROPY_FROZEN_MANIFEST="$GEN/manifest.py" -DPICO_NO_PICOTOOL=1 -DCMAKE_BUILD_TYPE=MinSizeRel >/dev/null
cmake --build "$BUILD_DIR/build-$BOARD" -j"$(nproc)"

# PICO_NO_PICOTOOL: picotool (which would write the UF2) is not packaged; the UF2 is written
# from the flat binary by firmware_proto.image, in the format picotool writes for an RP2040.
mkdir -p "$OUT_DIR"
cd "$ROOT"
python3 -m firmware_proto.image write \
    --bin "$BUILD_DIR/build-$BOARD/firmware.bin" --uf2 "$OUT_DIR/mocap-rig-pico.uf2" \
    --record "$OUT_DIR/IMAGE.json" \
    --commit micropython="$MICROPYTHON_COMMIT" --commit pico-sdk="$PICO_SDK_COMMIT" \
    --commit tinyusb="$TINYUSB_COMMIT" --commit mbedtls="$MBEDTLS_COMMIT" \
    --commit micropython-lib="$MICROPYTHON_LIB_COMMIT" \
    --commit firmware="$(git -C "$ROOT" rev-parse HEAD)$(git -C "$ROOT" diff --quiet HEAD -- "firmware_proto/*.py" || echo -dirty)"
echo "build.sh: wrote $OUT_DIR/mocap-rig-pico.uf2"
