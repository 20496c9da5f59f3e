"""The mock trigger board: the firmware's own BoardCore on a simulated clock.

One serving thread per board plays the firmware's main loop and the strobe hardware: it
stamps host bytes with their board arrival time for ``core.receive``, fires due strobes into
``core.strobe``, ticks the core and hands ``core.take_output()`` to the host link. Links: a
real pseudo-terminal (``open_pty``; pyserial opens it like /dev/ttyACM0) and a pyusb backend
(``usb_backend``). Board output goes to the link that last heard from the host.
"""

from __future__ import annotations

import collections
import fcntl
import logging
import os
import random
import select
import threading
import time
import tty
from typing import Callable

from firmware_proto import core as fw_core
from firmware_proto import protocol as P
from hw_mocks.clock import DEFAULT_START_US, SimClock
from hw_mocks.faults import Faults
from hw_mocks.strobes import StrobeGen
from hw_mocks.usb_backend import MockUsbBackend, UsbLink

log = logging.getLogger(__name__)

TICK_S = 0.001  # longest gap between core.ticks while strobing or while events wait
IDLE_S = 0.02  # longest sleep when nothing is time-driven; input wakes the thread anyway
MIN_WAIT_S = 0.0001  # floor on a sleep, so a 50 kHz run batches strobes rather than spins
TX_LIMIT = 16 * 1024  # board->host bytes a link holds before output backs up into the core
READ_CHUNK = 4096
SPIN_S = 0.0003  # simulated link latency: spin this last stretch for µs-exact release


def _wait(rfds: list[int], wfds: list[int], timeout: float) -> None:
    """select() for its µs timeout; poll() when an fd is past select's FD_SETSIZE."""
    try:
        if max(rfds + wfds) < 1024:
            select.select(rfds, wfds, [], timeout)
            return
        p = select.poll()
        for fd in set(rfds + wfds):
            p.register(fd, (select.POLLIN if fd in rfds else 0) | (select.POLLOUT if fd in wfds else 0))
        p.poll(timeout * 1000)
    except OSError:
        pass  # a link's fd closed under us; the next round sees it gone


class PtyLink:
    """A pseudo-terminal: the host opens the slave path, the board owns the master."""

    kind = "pty"

    def __init__(self, symlink: str | None = None, tx_limit: int = TX_LIMIT) -> None:
        self.master, self.slave = os.openpty()
        # Raw at once: no echo, no CR/LF mapping, 0x00 and 0x03 are data, not signals.
        tty.setraw(self.slave)
        fl = fcntl.fcntl(self.master, fcntl.F_GETFL)
        fcntl.fcntl(self.master, fcntl.F_SETFL, fl | os.O_NONBLOCK)
        self.path = os.ttyname(self.slave)
        self.tx_limit = tx_limit
        self.alive = True
        self._tx = bytearray()
        self.symlink = None
        if symlink:
            self._make_symlink(symlink)

    def _make_symlink(self, link: str) -> None:
        if os.path.islink(link) and os.path.exists(link):
            # its pty is still open: another board serves this link; taking it would orphan that board's clients
            self.close()
            raise FileExistsError(f"cannot link the mock board at {link}: it already leads to {os.readlink(link)}, "
                                  "a pty still open (another board serves it); stop that board, or remove the link "
                                  "if nothing serves it")
        if os.path.islink(link):
            log.info("replacing stale symlink %s -> %s", link, os.readlink(link))
            os.unlink(link)
        elif os.path.exists(link):
            self.close()
            raise FileExistsError(f"cannot link the mock board at {link}: a file that is not a symlink is there")
        os.symlink(self.path, link)
        self.symlink = link

    def fileno(self) -> int | None:
        return self.master if self.alive else None

    def wants_write(self) -> bool:
        return self.alive and bool(self._tx)

    def read_host(self) -> bytes:
        chunks = []
        while self.alive and len(chunks) < 16:
            try:
                data = os.read(self.master, READ_CHUNK)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:  # EIO cannot happen while we hold the slave; be safe anyway
                log.warning("pty %s read failed: %s", self.path, exc)
                break
            if not data:
                break
            chunks.append(data)
        return b"".join(chunks)

    def tx_room(self) -> bool:
        return len(self._tx) < self.tx_limit

    def send(self, data: bytes) -> None:
        if self.alive:
            self._tx.extend(data)

    def flush(self) -> None:
        while self.alive and self._tx:
            try:
                n = os.write(self.master, self._tx)
            except (BlockingIOError, InterruptedError):
                return  # the host is not reading; select tells us when there is room
            except OSError as exc:
                log.warning("pty %s write failed: %s", self.path, exc)
                return
            del self._tx[:n]

    def disconnect(self) -> None:
        """Close both ends: a host reading the slave gets an error at once."""
        if self.alive:
            self.alive = False
            self._tx.clear()
            for fd in (self.master, self.slave):
                try:
                    os.close(fd)
                except OSError:
                    pass

    def close(self) -> None:
        self.disconnect()
        if self.symlink:
            try:
                # Only our own link: another board may have taken the name since.
                if os.path.islink(self.symlink) and os.readlink(self.symlink) == self.path:
                    os.unlink(self.symlink)
            except OSError as exc:
                log.warning("could not remove symlink %s: %s", self.symlink, exc)
            self.symlink = None


class MockTriggerBoard:
    """A trigger board with no hardware, running the firmware's BoardCore.

    ppm: board clock rate error against the host (board runs 1 + ppm·1e-6 times host time);
    jitter_us: bound of the strobe timestamp latency, drawn uniform in whole µs [0, jitter_us];
    seed: seeds jitter and faults (None: random); board_id, channels: what INFO reports;
    usb_serial: the USB serial number string; start_us: board clock at creation;
    link_jitter_us: extra USB latency, uniform in [0, link_jitter_us], on each chunk each way
    (order kept), on top of the pty's own.
    watchdog_us: the core's watchdog (firmware_proto.core.WATCHDOG_US, as on the board; 0 off).
    Inspect ``core`` (the live BoardCore) and ``clock`` (its SimClock); inject ``faults``.
    """

    def __init__(self, ppm: float = 0.0, jitter_us: float = 0.0, seed: int | None = None,
                 board_id: str = "sim-0001", channels: int = P.MAX_CHANNELS, usb_serial: str = "SIM0001",
                 *, start_us: int = DEFAULT_START_US, link_jitter_us: float = 0.0,
                 watchdog_us: int = fw_core.WATCHDOG_US) -> None:
        if jitter_us < 0:
            raise ValueError(f"jitter_us must be >= 0, got {jitter_us}")
        if not 1 <= channels <= P.MAX_CHANNELS:
            raise ValueError(f"channels must be 1..{P.MAX_CHANNELS}, got {channels}")
        self.board_id = board_id
        self.channels = channels
        self.usb_serial = usb_serial
        self.seed = seed
        self.clock = SimClock(ppm=ppm, start_us=start_us)
        if watchdog_us < 0:
            raise ValueError(f"watchdog_us must be >= 0, got {watchdog_us}")
        self.watchdog_us = watchdog_us
        self.core = self._new_core()
        # Separate streams, so that turning a fault on does not change the jitter sequence.
        self._strobes = StrobeGen(jitter_us, random.Random(None if seed is None else f"jitter-{seed}"))
        self.faults = Faults(self, random.Random(None if seed is None else f"faults-{seed}"))
        if link_jitter_us < 0:
            raise ValueError(f"link_jitter_us must be >= 0, got {link_jitter_us}")
        self.link_jitter_us = link_jitter_us
        self._link_rng = random.Random(None if seed is None else f"link-{seed}")
        self._rx_held: collections.deque = collections.deque()  # (release host ns, data, link)
        self._tx_held: collections.deque = collections.deque()  # (release host ns, data)
        self._listeners: list[Callable[[int, int], None]] = []
        self._lock = threading.RLock()  # held by the serving thread while it works the core
        self._links: list[PtyLink | UsbLink] = []
        self._active: PtyLink | UsbLink | None = None
        self._backend: MockUsbBackend | None = None
        self._wake_lock = threading.Lock()  # the wake pipe may be written from any thread
        self._wake_r, self._wake_w = os.pipe()
        for fd in (self._wake_r, self._wake_w):
            fcntl.fcntl(fd, fcntl.F_SETFL, fcntl.fcntl(fd, fcntl.F_GETFL) | os.O_NONBLOCK)
        self._thread: threading.Thread | None = None
        self._stop = False
        self._closed = False

    def _new_core(self) -> fw_core.BoardCore:
        return fw_core.BoardCore(board_id=self.board_id, channels=self.channels, clock=self.clock,
                                 watchdog_us=self.watchdog_us)

    # ------------------------------------------------------------ public interface

    def open_pty(self, link: str | None = None) -> str:
        """Serve on a new pseudo-terminal; returns its slave path (/dev/pts/N).

        link: also make this path a symlink to it (replacing an old symlink; removed on close).
        """
        with self._lock:
            self._check_open()
            if any(lk.kind == "pty" and lk.alive for lk in self._links):
                raise RuntimeError("this mock board already serves a pty; close it or disconnect first")
            pty = PtyLink(link)
            self._add_link(pty)
        log.info("mock board %s serving on %s%s", self.board_id, pty.path, f" (linked at {link})" if link else "")
        return pty.path

    def usb_backend(self) -> MockUsbBackend:
        """The pyusb backend whose single device is this board (a fresh one after a disconnect)."""
        with self._lock:
            self._check_open()
            if self._backend is None or not self._backend.link.alive:
                usb = UsbLink(self._wake, TX_LIMIT)
                self._backend = MockUsbBackend(usb, self.usb_serial)
                self._add_link(usb)
            return self._backend

    def add_strobe_listener(self, fn: Callable[[int, int], None]) -> None:
        """Call fn(k, edge_ns) in the serving thread at each strobe (k from 0 per run, edge in
        board ns); for mock cameras that expose on the TTL edge. Keep fn quick."""
        self._listeners.append(fn)

    def close(self) -> None:
        """Stop serving and release the pty, the USB device, the thread; idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._stop = True
        self._wake()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5)
            if self._thread.is_alive():
                log.error("mock board %s serving thread did not stop", self.board_id)
        with self._lock:
            for lk in self._links:
                lk.close()
            self._links = []
            self._active = None
        with self._wake_lock:
            os.close(self._wake_r)
            os.close(self._wake_w)
            self._wake_w = -1
        log.info("mock board %s closed", self.board_id)

    def __enter__(self) -> MockTriggerBoard:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        links = ", ".join(getattr(lk, "path", lk.kind) for lk in self._links if lk.alive) or "no link"
        return f"<MockTriggerBoard {self.board_id} {links}>"

    @property
    def pty_path(self) -> str | None:
        """The live pty's slave path, if any."""
        return next((lk.path for lk in self._links if lk.kind == "pty" and lk.alive), None)

    # ------------------------------------------------------------ fault hooks (hw_mocks.faults)

    def _disconnect(self) -> None:
        with self._lock:
            for lk in self._links:
                lk.disconnect()
            self._active = None
        self._wake()
        log.info("mock board %s unplugged", self.board_id)

    def _reboot(self, announce: bool) -> None:
        with self._lock:
            self._strobes.stop()
            self.core = self._new_core()
            self.core.tick(self.clock.now_us())
            if announce:
                self.core.announce()
        self._wake()
        log.info("mock board %s rebooted", self.board_id)

    # ------------------------------------------------------------ serving

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError(f"mock board {self.board_id} is closed")

    def _add_link(self, lk: PtyLink | UsbLink) -> None:
        self._links = [x for x in self._links if x.alive] + [lk]
        self._active = lk
        self.faults.reset_stream()
        if self._thread is None:
            self._thread = threading.Thread(target=self._serve, name=f"mock-board-{self.board_id}", daemon=True)
            self._thread.start()
        self._wake()

    def _wake(self) -> None:
        with self._wake_lock:
            if self._wake_w < 0:
                return  # closed: the fd number may belong to someone else by now
            try:
                os.write(self._wake_w, b"x")
            except BlockingIOError:
                pass  # a wake-up is already pending

    def _serve(self) -> None:
        try:
            while not self._stop:
                with self._lock:
                    timeout = self._timeout()
                    rfds = [self._wake_r] + [lk.fileno() for lk in self._links if lk.fileno() is not None]
                    wfds = [lk.fileno() for lk in self._links if lk.wants_write()]
                _wait(rfds, wfds, timeout)
                if self._stop:
                    break
                try:
                    os.read(self._wake_r, 4096)
                except (BlockingIOError, OSError):
                    pass
                with self._lock:
                    self._service()
        except Exception:
            log.exception("mock board %s serving thread failed", self.board_id)

    def _timeout(self) -> float:
        """Sleep until the next strobe report or the oldest event's batch deadline."""
        core, gen = self.core, self._strobes
        held = [q[0][0] for q in (self._rx_held, self._tx_held) if q]
        if held:
            # Wake early and spin the rest (_release_due): select() overshoots by ~100 µs,
            # which would add to the simulated latency and make it one-sided.
            wait = (min(held) - time.monotonic_ns()) / 1e9 - SPIN_S
            if not (gen.running or core.pending):
                return min(IDLE_S, max(wait, MIN_WAIT_S))
        if not (gen.running or core.pending):
            return IDLE_S
        due = []
        if gen.running:
            due.append(gen.next_us)
        if core.pending:
            due.append(core.pending[0][1] + core.batch_latency_us)
        return min(TICK_S, max(self.clock.host_wait_s(min(due)), MIN_WAIT_S))

    def _service(self) -> None:
        core, gen = self.core, self._strobes
        now = self.clock.now_us()
        # Strobes stamped before the host's bytes arrived precede them (STOP's ACK follows them).
        gen.fire_due(now, self._strobe, self._listeners)
        self._commands(now)
        for lk in self._links:
            data = lk.read_host() if lk.alive else b""
            if data:
                self._active = lk
                if self.link_jitter_us:
                    self._hold(self._rx_held, (data, lk))
                else:
                    now = self.clock.now_us()  # stamped when read, as the firmware does
                    core.receive(data, now)
                    self._commands(now)
                    self._pump()  # replies leave at once: a PONG's tx stamp is then its send time
        while self._release_due(self._rx_held):
            _, data, lk = self._rx_held.popleft()
            if lk.alive:
                now = self.clock.now_us()
                core.receive(data, now)
                self._commands(now)
                self._pump()
        gen.fire_due(now, self._strobe, self._listeners)  # a START at now fires at once
        self._commands(now)
        core.tick(now)
        self._commands(now)
        self._pump()

    def _strobe(self, t_us: int) -> None:
        core = self.core
        core.strobe(t_us)
        if len(core.pending) >= P.MAX_STROBE_BATCH:
            # Catching up after the host stalled this thread: the firmware's loop would have
            # shipped each full batch as it filled, so do that rather than overflow the queue.
            core.tick(t_us)
            self._pump()

    def _commands(self, now_us: int) -> None:
        for cmd in self.core.take_commands():
            if cmd[0] == "start":
                _, config, at_us = cmd
                self._strobes.start(config, (at_us or now_us) * 1000)
                log.debug("start %r at %d us", config, at_us or now_us)
            elif cmd[0] in ("stop", "reset"):
                self._strobes.stop()
            else:
                log.warning("mock board ignores unknown core command %r", cmd)

    @staticmethod
    def _release_due(queue: collections.deque) -> bool:
        """True when the head of a held queue is due, spinning for it if it is nearly due."""
        if not queue:
            return False
        release = queue[0][0]
        while release - time.monotonic_ns() > 0:
            if release - time.monotonic_ns() > SPIN_S * 1e9:
                return False
        return True

    def _hold(self, queue: collections.deque, item: tuple) -> None:
        """Queue item for release after a random link latency, never before the one ahead."""
        release = time.monotonic_ns() + round(self._link_rng.uniform(0, self.link_jitter_us) * 1000)
        if queue and queue[-1][0] > release:
            release = queue[-1][0]
        queue.append((release, *item))

    def _pump(self) -> None:
        lk = self._active
        if lk is not None and lk.alive and lk.tx_room():
            data = self.faults.filter(self.core.take_output())
            if data and self.link_jitter_us:
                self._hold(self._tx_held, (data,))
            elif data:
                lk.send(data)
            while self._release_due(self._tx_held):
                lk.send(self._tx_held.popleft()[1])
        for x in self._links:
            x.flush()
