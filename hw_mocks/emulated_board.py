"""The real trigger board image on an emulated RP2040, behind a real pseudo-terminal.

`EmulatedBoard` runs hw_mocks/emulator/board.mjs (rp2040js under Node) on the committed
MicroPython image with the firmware frozen in (firmware_proto/firmware/image/), and bridges
the emulated USB CDC port to a pty that pyserial opens like /dev/ttyACM0. Unlike the mock
board (board.py), nothing here plays the firmware: the bytes on the pty are the image's own.
Every level change of the strobe lines, SYNC, the panel lines and the LED is recorded with the
emulator's cycle count (`edges()`), so pin timing can be checked against what the firmware
reported.

    with EmulatedBoard() as emu:
        with TriggerBoard.open(emu.open_pty()) as board: ...
        edges = emu.edges()

Needs Node >= 18 and `npm ci` run once in hw_mocks/emulator (.ci/run does it).
"""

from __future__ import annotations

import json
import logging
import os
import pathlib
import select
import shutil
import subprocess
import tempfile
import termios
import threading
from dataclasses import dataclass

import numpy as np

from firmware_proto import image as fw_image
from firmware_proto import protocol as P

from .board import PtyLink

log = logging.getLogger(__name__)

HARNESS_DIR = pathlib.Path(__file__).resolve().parent / "emulator"
BOARD_JS = HARNESS_DIR / "board.mjs"
BOOTROM = HARNESS_DIR / "bootrom-b1.bin"
SYS_HZ = 125_000_000  # board.mjs's system clock, the one MicroPython's rp2 port sets
STROBE_BASE_PIN = 2  # firmware/pio.py: CH0 = GP2 ... CH7 = GP9
SYNC_PIN = 10
LED_PIN = 25
READ_CHUNK = 4096
CONSOLE_TAIL = 2048  # bytes of the board's output kept for error messages
# Wall-clock seconds to wait for the firmware to come up: about 1.3 s of board time (MicroPython's
# boot and the firmware's 1 s Ctrl-C grace), which the emulator takes several times longer to run.
BOOT_TIMEOUT_S = 120.0


class EmulatorError(RuntimeError):
    """The emulated board could not be started or stopped running."""


@dataclass(frozen=True)
class Edges:
    """Pin level changes recorded by the emulator, in the order they happened.

    cycle (E,) int64 system clock cycles since reset, gpio (E,) int, level (E,) int: 1 high,
    0 low, -1 no longer driven.
    """

    cycle: np.ndarray
    gpio: np.ndarray
    level: np.ndarray

    def rising(self, gpio: int) -> np.ndarray:
        """(R,) cycles of gpio's rising edges (a low-to-high change)."""
        return self._changes(gpio, 1)

    def falling(self, gpio: int) -> np.ndarray:
        """(F,) cycles of gpio's falling edges (a high-to-low change)."""
        return self._changes(gpio, 0)

    def _changes(self, gpio: int, to: int) -> np.ndarray:
        mine = self.gpio == gpio
        cyc, lev = self.cycle[mine], self.level[mine]
        prev = np.concatenate(([-2], lev[:-1]))
        return cyc[(lev == to) & (prev == 1 - to)]


def harness_problem() -> str | None:
    """None when the emulator can run here, else what is missing and how to get it."""
    if shutil.which("node") is None:
        return "node is not installed: the emulated board needs Node >= 18 (apt-get install nodejs)"
    if not (HARNESS_DIR / "node_modules" / "rp2040js").is_dir():
        return f"rp2040js is not installed: run `npm ci` in {HARNESS_DIR}"
    if not fw_image.IMAGE_UF2.is_file():
        return f"no board image at {fw_image.IMAGE_UF2}: build it with firmware_proto/firmware/build.sh"
    return None


class EmulatedBoard:
    """One emulated RP2040 running the board image; `open_pty()` gives its serial port."""

    def __init__(self, image: str | os.PathLike | None = None, fast: bool = False,
                 record_edges: bool = True, trace_usb: bool = False) -> None:
        problem = harness_problem() if image is None else None
        if problem:
            raise EmulatorError(problem)
        self.image = pathlib.Path(image or fw_image.IMAGE_UF2)
        self._tmp = tempfile.TemporaryDirectory(prefix="mocap-rig-emu-")
        self.edges_path = pathlib.Path(self._tmp.name) / "edges.txt" if record_edges else None
        cmd = ["node", str(BOARD_JS), "--image", str(self.image), "--bootrom", str(BOOTROM)]
        if self.edges_path is not None:
            cmd += ["--edges", str(self.edges_path)]
        if fast:
            cmd.append("--fast")
        if trace_usb:
            cmd.append("--trace-usb")  # events "host-bytes": the cycle each OUT packet arrived
        self.events: list[dict] = []
        self.enumerated = threading.Event()  # the board's USB device is configured
        self.serving = threading.Event()  # the firmware announced itself (INFO, req 0)
        self._closed = False
        self._announce = P.Decoder()
        self._console = bytearray()  # the board's last bytes: a REPL banner or traceback, if it fell there
        self._discard = threading.Event()  # wait_serving asks the pump to drop what the host has not read
        self._discarded = threading.Event()
        self._pty = PtyLink()
        self._proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                      stderr=subprocess.PIPE, bufsize=0)
        self._status = threading.Thread(target=self._read_status, name="emulated-board-status", daemon=True)
        self._status.start()
        self._pump = threading.Thread(target=self._serve, name="emulated-board-pump", daemon=True)
        self._pump.start()

    def open_pty(self) -> str:
        """The slave path of the pty bridged to the board's USB CDC port (usable at once)."""
        return self._pty.path

    def wait_serving(self, timeout: float = BOOT_TIMEOUT_S) -> str:
        """Wait until the firmware has announced itself, then the pty's path.

        Raises EmulatorError when it does not within timeout (or the emulator exited).
        """
        if not self.serving.wait(timeout):
            raise EmulatorError(self._why_not("the firmware did not announce itself within %g s" % timeout))
        # A host that opens a CDC port after the board wrote to it does not see those bytes (the
        # kernel drops them while the port is closed); the pty would keep them. So they go.
        self._discard.set()
        if not self._discarded.wait(5):
            raise EmulatorError(self._why_not("the link to the emulator stalled"))
        return self._pty.path

    def console_tail(self) -> str:
        """The board's last output as text: where the firmware stopped, if it dropped to the REPL
        (MicroPython's banner, a traceback) rather than serving the protocol."""
        return bytes(self._console).decode("ascii", errors="replace")

    def _why_not(self, what: str) -> str:
        if self._proc.poll() is not None:
            return f"{what}: the emulator exited with status {self._proc.returncode} ({self.events[-3:]})"
        tail = self.console_tail()
        if "MicroPython" in tail or "Traceback" in tail or ">>>" in tail:
            return f"{what}: the firmware left for the REPL; its last output: {tail[-600:]!r}"
        return f"{what}; the emulator is still running ({len(self.events)} status lines)"

    def edges(self) -> Edges:
        """Every pin level change recorded so far (up to the emulator's last 1 ms batch); before close()."""
        if self.edges_path is None or not self.edges_path.exists():
            raise EmulatorError("this emulated board records no edges (record_edges=False)")
        text = self.edges_path.read_text()
        rows = [line.split() for line in text.splitlines() if line.count(" ") == 2]
        cyc = np.array([int(r[0]) for r in rows], dtype=np.int64)
        gpio = np.array([int(r[1]) for r in rows], dtype=np.int64)
        level = np.array([{"1": 1, "0": 0}.get(r[2], -1) for r in rows], dtype=np.int64)
        return Edges(cyc, gpio, level)

    def close(self) -> None:
        """Stop the emulator, release the pty and remove the recorded edges; idempotent."""
        if self._closed:
            return
        self._closed = True
        if self._proc.poll() is None:
            self._proc.terminate()
            try:
                self._proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait()
        self._pump.join(timeout=5)
        self._status.join(timeout=5)
        self._pty.close()
        for f in (self._proc.stdin, self._proc.stdout, self._proc.stderr):
            try:
                f.close()
            except OSError:
                pass
        self._tmp.cleanup()

    def __enter__(self) -> EmulatedBoard:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _read_status(self) -> None:
        for raw in self._proc.stderr:
            line = raw.decode(errors="replace").strip()
            try:
                event = json.loads(line)
            except ValueError:
                log.warning("emulator: %s", line)
                continue
            self.events.append(event)
            log.info("emulator: %s", event)
            if event.get("event") == "enumerated":
                self.enumerated.set()

    def _serve(self) -> None:
        """Copy bytes both ways between the pty and the emulator's stdin/stdout."""
        out_fd = self._proc.stdout.fileno()
        in_fd = self._proc.stdin.fileno()
        to_board = bytearray()
        try:
            while not self._closed:
                if self._discard.is_set() and not self._discarded.is_set():
                    self._pty.flush()
                    termios.tcflush(self._pty.slave, termios.TCIFLUSH)
                    self._discarded.set()
                rfds = [out_fd, self._pty.master]
                wfds = [in_fd] if to_board else []
                if self._pty.wants_write():
                    wfds.append(self._pty.master)
                r, w, _ = select.select(rfds, wfds, [], 0.1)
                if out_fd in r:
                    data = os.read(out_fd, READ_CHUNK)
                    if not data:
                        return  # the emulator exited
                    self._pty.send(data)
                    self._console = (self._console + data)[-CONSOLE_TAIL:]
                    if not self.serving.is_set():
                        self._look_for_announce(data)
                if self._pty.master in r:
                    to_board += self._pty.read_host()
                if in_fd in w and to_board:
                    n = os.write(in_fd, to_board)
                    del to_board[:n]
                if self._pty.master in w or self._pty.wants_write():
                    self._pty.flush()
        except OSError as exc:
            if not self._closed:
                log.warning("emulated board link failed: %s", exc)

    def _look_for_announce(self, data: bytes) -> None:
        for msg in self._announce.feed(data):
            if msg.name == "INFO" and msg.req == 0:
                self.serving.set()
