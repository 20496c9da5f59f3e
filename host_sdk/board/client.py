"""The trigger board client: requests, replies and the strobe event stream.

    with TriggerBoard.open("sim://") as board:
        board.configure(rate_hz=1000, count=5000)
        board.start()
        for strobe in board.strobes(timeout=1.0):
            ...

One reader thread per board decodes everything that arrives; replies are matched
to requests by request id, strobe events go into a bounded buffer (or to a
callback). Nothing already received is lost when the link fails: the buffer
drains first, then the failure is raised.
"""

from __future__ import annotations

import collections
import itertools
import logging
import threading
import time
from dataclasses import dataclass
from typing import Callable, Iterable, Iterator, NamedTuple

from firmware_proto import protocol as P
from firmware_proto.core import WATCHDOG_US, WrapExtender
from sync.types import Strobe

from .errors import (BoardBusy, BoardConfigError, BoardDisconnected, BoardError, BoardNack, BoardTimeout,
                     BoardVersionError, StrobeOverflow)
from .limits import check_strobe_timing
from .transports import Transport, open_transport

log = logging.getLogger(__name__)

# The board stops a run on its own when it hears nothing from its host for core.WATCHDOG_US
# (PROTOCOL.md section 7); while a run this client started goes on, it sends a PING whenever
# nothing else went to the board for a quarter of that, so a slow consumer never trips it.
KEEPALIVE_S = WATCHDOG_US / 4e6


@dataclass(frozen=True)
class BoardInfo:
    protocol: tuple[int, int]
    firmware: tuple[int, int, int]
    board_id: str
    channels: int
    clock_hz: int


@dataclass(frozen=True)
class BoardStatus:
    state: str
    configured: bool
    strobes: int
    events_sent: int
    events_lost: int
    overruns: int
    bad_frames: int
    rx_frames: int
    uptime_us: int


class Pong(NamedTuple):
    """One ping exchange: host monotonic ns around it, board µs inside it."""

    host_send_ns: int
    host_recv_ns: int
    board_rx_us: int
    board_tx_us: int

    @property
    def rtt_us(self) -> float:
        """Round trip less the board's own turnaround."""
        return (self.host_recv_ns - self.host_send_ns) / 1e3 - (self.board_tx_us - self.board_rx_us)

    @property
    def offset_us(self) -> float:
        """board − host clock in µs, assuming a symmetric path."""
        host_mid_us = (self.host_send_ns + self.host_recv_ns) / 2e3
        return (self.board_rx_us + self.board_tx_us) / 2 - host_mid_us


@dataclass
class LinkStats:
    """Counters for what the host saw on the link."""

    strobes_received: int = 0
    strobes_missing: int = 0  # sequence gaps: lost on the board or on the link
    strobes_dropped: int = 0  # dropped by the host because its buffer was full
    bad_frames: int = 0
    unexpected: int = 0


class _Gap:
    """Marks where the host buffer overflowed, so the loss surfaces in order."""

    def __init__(self, dropped: int):
        self.dropped = dropped


_END_OF_RUN = object()  # the run ended (STOP acknowledged or count reached)


class _Waiter:
    __slots__ = ("event", "msg", "t_sent_ns", "t_recv_ns")

    def __init__(self):
        self.event = threading.Event()
        self.msg = None
        self.t_sent_ns = 0
        self.t_recv_ns = 0


class TriggerBoard:
    """A connected trigger board."""

    def __init__(self, transport: Transport, *, timeout: float = 1.0, retries: int = 2,
                 event_buffer: int = 1 << 16, check_version: bool = True):
        self.transport = transport
        self.timeout = timeout
        self.retries = retries
        self.stats = LinkStats()
        self._capacity = event_buffer
        self._decoder = P.Decoder()
        self._req_ids = itertools.cycle(range(1, 0x10000))
        self._waiters: dict[int, _Waiter] = {}
        self._lock = threading.Lock()
        self._cond = threading.Condition(self._lock)
        self._buf: collections.deque = collections.deque()
        self._n_buffered = 0
        self._pending_gap = 0
        self._callback: Callable[[Strobe], None] | None = None
        self._listeners: tuple[Callable[[Strobe], None], ...] = ()  # replaced whole: read without the lock
        self._seq = WrapExtender(32)
        self._next_seq: int | None = None
        self._run_count: int | None = None
        self._error: BoardError | None = None
        self._closing = False
        self._started = False  # this client started a run it has not stopped: close() stops it
        self._write_lock = threading.Lock()  # one frame at a time: the keep-alive writes too
        self._last_tx = time.monotonic()
        self._keepalive_reqs: set[int] = set()  # PINGs sent to feed the watchdog; their PONGs are dropped
        self._keepalive: threading.Thread | None = None
        self._keepalive_wake = threading.Event()
        self.config: dict | None = None
        self.info: BoardInfo | None = None
        self._reader = threading.Thread(target=self._read_loop, name=f"board-reader {transport.description}", daemon=True)
        self._reader.start()
        try:
            self.info = self.hello()
            if check_version and self.info.protocol[0] != P.PROTOCOL_MAJOR:
                raise BoardVersionError(
                    f"board speaks protocol {self.info.protocol[0]}.{self.info.protocol[1]}, this SDK speaks "
                    f"{P.PROTOCOL_MAJOR}.{P.PROTOCOL_MINOR}; flash matching firmware (firmware_proto/firmware/README.md) "
                    "or install a matching mocap-rig")
        except BaseException:
            self.close()
            raise

    @classmethod
    def open(cls, url: str, *, timeout: float = 1.0, retries: int = 2, event_buffer: int = 1 << 16,
             check_version: bool = True, **transport_kw) -> "TriggerBoard":
        """Open a board by URL (serial:///dev/ttyACM0, a device path, usb://VID:PID[/SERIAL], sim://)."""
        transport = open_transport(url, **transport_kw)
        try:
            return cls(transport, timeout=timeout, retries=retries, event_buffer=event_buffer, check_version=check_version)
        except BaseException:
            transport.close()
            raise

    def __enter__(self) -> "TriggerBoard":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ---------------------------------------------------------------- requests

    def hello(self) -> BoardInfo:
        m = self._request("HELLO", major=P.PROTOCOL_MAJOR, minor=P.PROTOCOL_MINOR)
        return BoardInfo((m.major, m.minor), (m.fw_major, m.fw_minor, m.fw_patch),
                         m.board_id.decode(errors="replace"), m.channels, m.clock_hz)

    def configure(self, *, rate_hz: float | None = None, period_s: float | None = None,
                  pulse_s: float | None = None, channels: Iterable[int] | None = None,
                  delays_s: Iterable[float] | None = None, count: int | None = None,
                  timecode: bool = False) -> dict:
        """Set the strobe timing. Give rate_hz or period_s; count=None strobes until stop().

        channels None: every channel (all but the two highest with timecode on an 8-channel board).
        """
        if (rate_hz is None) == (period_s is None):
            raise BoardConfigError("give exactly one of rate_hz or period_s")
        rate = rate_hz if rate_hz is not None else (1.0 / period_s if period_s else 0.0)
        # the pulse is left to the board's own check, whose NACK says why; rate and count must fit the wire
        check_strobe_timing(rate, count, rate_name="rate_hz" if rate_hz is not None else "1 / period_s")
        period_ns = round(1e9 / rate_hz) if rate_hz is not None else round(period_s * 1e9)
        pulse_ns = round(pulse_s * 1e9) if pulse_s is not None else min(100_000, period_ns // 2)
        n_ch = self.info.channels if self.info else P.MAX_CHANNELS
        if channels is None:
            # Every line; with the LED timecode panel, every line but the two whose PIO state
            # machines the panel runs on (firmware README, "Timecode"): the board NACKs more.
            chans = range(min(n_ch, P.MAX_CHANNELS - 2) if timecode else n_ch)
        else:
            chans = list(channels)
        mask = 0
        for c in chans:
            if not 0 <= c < n_ch:
                raise BoardConfigError(f"channel {c} is not among the board's {n_ch} channels (0..{n_ch - 1})")
            mask |= 1 << c
        delays = [round(d * 1e9) for d in (delays_s or ())]
        fields = dict(period_ns=period_ns, pulse_ns=pulse_ns, channel_mask=mask,
                      mode=P.MODE_COUNT if count else P.MODE_CONTINUOUS, count=count or 0,
                      timecode=1 if timecode else 0, delays_ns=delays)
        try:
            self._request("CONFIGURE", **fields)
        except BoardNack as exc:
            if exc.code == P.ERR_BAD_STATE and not self._started:
                raise BoardBusy(exc, self.transport.description) from None
            raise
        self.config = fields
        return fields

    def start(self, at_board_us: int | None = None) -> None:
        """Start strobing now, or at a board time (µs)."""
        # The run's sequence state is reset by the reader thread when START's ACK arrives:
        # strobes of the last run that precede the ACK still count to the last run.
        self._started = True  # set first: a START whose ACK is lost may still have taken effect
        self._start_keepalive()
        try:
            self._request("START", retry=False, at_us=at_board_us or 0)
        except BoardTimeout:
            # The ACK may have been lost while the START took effect: ask before retrying.
            if self.status().state == "IDLE":
                self._request("START", at_us=at_board_us or 0)

    def stop(self) -> None:
        """Stop strobing. Every strobe of the run has arrived when this returns."""
        self._request("STOP")
        self._started = False
        self._keepalive_wake.set()
        with self._lock:
            self._push(_END_OF_RUN)

    def status(self) -> BoardStatus:
        m = self._request("GET_STATUS")
        state = P.STATE_NAMES[m.state] if m.state < len(P.STATE_NAMES) else f"state {m.state}"
        return BoardStatus(state, bool(m.configured), m.strobes, m.events_sent, m.events_lost, m.overruns,
                           m.bad_frames, m.rx_frames, m.uptime_us)

    def ping(self) -> Pong:
        t0 = time.monotonic_ns()
        waiter = self._exchange("PING", host_time=t0)
        m = waiter.msg
        return Pong(waiter.t_sent_ns, waiter.t_recv_ns, m.board_rx_us, m.board_tx_us)

    def reset(self) -> None:
        self._request("RESET")
        self.config = None

    # ---------------------------------------------------------------- strobes

    def on_strobe(self, callback: Callable[[Strobe], None] | None) -> None:
        """Deliver strobes to callback (on the reader thread) instead of the buffer.

        One consumer: the capture loop takes it. To watch the strobes beside it (a camera
        backend that triggers on them, a monitor), use add_strobe_listener.
        """
        self._callback = callback

    def add_strobe_listener(self, listener: Callable[[Strobe], None]) -> Callable[[], None]:
        """Call listener(strobe) for every strobe, on the board's reader thread, beside the consumer.

        Any number of listeners; each must return quickly (it holds up the reader). A listener
        that raises is logged and kept. Returns a function that removes it (as does
        remove_strobe_listener).
        """
        if not callable(listener):
            raise TypeError(f"add_strobe_listener needs a callable, got {type(listener).__name__}")
        with self._lock:
            self._listeners = (*self._listeners, listener)
        return lambda: self.remove_strobe_listener(listener)

    def remove_strobe_listener(self, listener: Callable[[Strobe], None]) -> None:
        """Stop calling listener; one never added (or already removed) is no error."""
        with self._lock:
            self._listeners = tuple(x for x in self._listeners if x is not listener)

    def read_strobes(self, max_n: int | None = None, timeout: float = 0.0) -> list[Strobe]:
        """Strobes received so far (up to max_n), waiting up to timeout for the first.

        Raises StrobeOverflow where the buffer overflowed, and the link's error once
        everything received before it has been read.
        """
        deadline = time.monotonic() + timeout
        out: list[Strobe] = []
        with self._cond:
            while True:
                if not self._buf:
                    self._mark_gap()
                while self._buf and (max_n is None or len(out) < max_n):
                    item = self._buf[0]
                    if isinstance(item, Strobe):
                        out.append(self._buf.popleft())
                        self._n_buffered -= 1
                    elif out:
                        return out
                    elif isinstance(item, _Gap):
                        self._buf.popleft()
                        raise StrobeOverflow(item.dropped, self._capacity)
                    else:  # end of run: nothing to hand out in a list
                        self._buf.popleft()
                if out or timeout <= 0:
                    if not out and self._error is not None:
                        raise self._error
                    return out
                if self._error is not None:
                    raise self._error
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return out
                self._cond.wait(remaining)

    def strobes(self, timeout: float = 1.0) -> Iterator[Strobe]:
        """Iterate strobes until the run ends (count reached or stop()).

        Raises BoardTimeout if none arrives for timeout seconds, StrobeOverflow
        where the host buffer overflowed, BoardDisconnected after the last strobe
        received before the link failed.
        """
        while True:
            with self._cond:
                deadline = time.monotonic() + timeout
                if not self._buf:
                    self._mark_gap()
                while not self._buf:
                    if self._error is not None:
                        raise self._error
                    remaining = deadline - time.monotonic()
                    if remaining <= 0:
                        raise BoardTimeout(f"no strobe from {self.transport.description} for {timeout:.3g} s; is it started?")
                    self._cond.wait(remaining)
                item = self._buf.popleft()
                if isinstance(item, Strobe):
                    self._n_buffered -= 1
            if item is _END_OF_RUN:
                return
            if isinstance(item, _Gap):
                raise StrobeOverflow(item.dropped, self._capacity)
            yield item

    # ---------------------------------------------------------------- plumbing

    def _write(self, frame: bytes) -> None:
        with self._write_lock:
            self.transport.write(frame)
            self._last_tx = time.monotonic()

    def _start_keepalive(self) -> None:
        if self._keepalive is None or not self._keepalive.is_alive():
            self._keepalive_wake.clear()
            self._keepalive = threading.Thread(target=self._keep_alive, daemon=True,
                                               name=f"board-keepalive {self.transport.description}")
            self._keepalive.start()

    def _keep_alive(self) -> None:
        """While this client's run goes on, a PING whenever the board has heard nothing for KEEPALIVE_S.

        Sent without waiting for its PONG: a slow or stalled board must not hold up the next one.
        """
        while self._started and not self._closing and self._error is None:
            idle = time.monotonic() - self._last_tx
            if idle < KEEPALIVE_S:
                if self._keepalive_wake.wait(KEEPALIVE_S - idle):
                    self._keepalive_wake.clear()  # stop() or close(): the loop's test decides
                continue
            with self._lock:
                req = next(self._req_ids)
                self._keepalive_reqs.add(req)
            try:
                self._write(P.encode(P.Message(P.PING, req, host_time=time.monotonic_ns())))
            except BoardDisconnected as exc:
                self._fail(exc)
                return

    def _exchange(self, name: str, retry: bool = True, **fields) -> _Waiter:
        spec = P.SPEC_BY_NAME[name]
        attempts = 1 + (self.retries if retry else 0)
        for attempt in range(attempts):
            waiter = _Waiter()
            with self._lock:
                if self._error is not None:
                    raise self._error
                req = next(self._req_ids)
                self._waiters[req] = waiter
                self._keepalive_reqs.discard(req)  # an id cycled round since a keep-alive PING took it
            frame = P.encode(P.Message(spec.opcode, req, **fields))
            try:
                # Stamped after encoding, just before the bytes leave: a ping's two legs
                # then hold the same kind of work, which keeps the offset estimate unbiased.
                waiter.t_sent_ns = time.monotonic_ns()
                self._write(frame)
            except BoardDisconnected as exc:
                self._fail(exc)
                raise
            got = waiter.event.wait(self.timeout)
            with self._lock:
                self._waiters.pop(req, None)
                if self._error is not None and waiter.msg is None:
                    raise self._error
            if got and waiter.msg is not None:
                m = waiter.msg
                if m.opcode == P.NACK:
                    raise BoardNack(name, m.code, P.error_name(m.code), m.reason.decode(errors="replace"))
                return waiter
            log.warning("%s: no answer to %s within %.3g s (attempt %d of %d)",
                        self.transport.description, name, self.timeout, attempt + 1, attempts)
        raise BoardTimeout(f"{self.transport.description} did not answer {name} in {attempts} tries of "
                           f"{self.timeout:.3g} s; check the link, or power-cycle the board")

    def _request(self, name: str, retry: bool = True, **fields) -> P.Message:
        return self._exchange(name, retry=retry, **fields).msg

    def _read_loop(self) -> None:
        while not self._closing:
            try:
                data = self.transport.read(0.05)
            except BoardDisconnected as exc:
                if not self._closing:
                    self._fail(exc)
                return
            except Exception as exc:  # a transport bug must still end the stream visibly
                if not self._closing:
                    self._fail(BoardDisconnected(f"{self.transport.description}: link failed: {exc!r}"))
                return
            if not data:
                continue
            t_recv = time.monotonic_ns()
            bad_before = self._decoder.bad_frames
            msgs = self._decoder.feed(data)
            if self._decoder.bad_frames != bad_before:
                self.stats.bad_frames = self._decoder.bad_frames
                log.warning("%s: dropped a bad frame (%s)", self.transport.description, self._decoder.last_error)
            for m in msgs:
                self._dispatch(m, t_recv)

    def _dispatch(self, m: P.Message, t_recv_ns: int) -> None:
        if m.opcode == P.STROBES:
            self._on_strobes(m)
            return
        if m.req:
            with self._lock:
                waiter = self._waiters.get(m.req)
                if waiter is None and m.opcode == P.PONG and m.req in self._keepalive_reqs:
                    self._keepalive_reqs.discard(m.req)
                    return
            if waiter is not None:
                if m.opcode == P.ACK and m.op == P.START:
                    self._new_run()
                waiter.msg = m
                waiter.t_recv_ns = t_recv_ns
                waiter.event.set()
                return
        if m.opcode == P.INFO:
            log.warning("%s announced itself (board %s): it has rebooted; configure it again",
                        self.transport.description, m.board_id.decode(errors="replace"))
        else:
            self.stats.unexpected += 1
            log.debug("unexpected %r", m)

    def _new_run(self) -> None:
        with self._lock:
            self._seq = WrapExtender(32)
            self._next_seq = 0
            cfg = self.config
            self._run_count = cfg["count"] if cfg and cfg["mode"] == P.MODE_COUNT else None
            # An end-of-run left from the previous run must not end this one.
            self._buf = collections.deque(x for x in self._buf if x is not _END_OF_RUN)

    def _on_strobes(self, m: P.Message) -> None:
        strobes = []
        with self._lock:
            for seq32, t in P.strobe_list(m):
                seq = self._seq.extend(seq32)
                if self._next_seq is not None and seq != self._next_seq:
                    if seq > self._next_seq:
                        self.stats.strobes_missing += seq - self._next_seq
                        log.warning("%s: strobes %d..%d missing", self.transport.description, self._next_seq, seq - 1)
                    else:
                        log.warning("%s: strobe %d repeated or out of order", self.transport.description, seq)
                self._next_seq = seq + 1
                self.stats.strobes_received += 1
                strobes.append(Strobe(seq, t))
            callback = self._callback
            listeners = self._listeners
            if callback is None:
                for s in strobes:
                    self._push(s)
                if self._run_count is not None and self._next_seq is not None and self._next_seq >= self._run_count:
                    self._push(_END_OF_RUN)
                    self._run_count = None
        for fn in listeners:  # before the consumer: a camera triggered by a strobe exposes first
            for s in strobes:
                try:
                    fn(s)
                except Exception:
                    log.exception("strobe listener %r failed on %s", fn, s)
        if callback is not None:
            for s in strobes:
                try:
                    callback(s)
                except Exception:
                    log.exception("strobe callback failed on %s", s)

    def _push(self, item) -> None:
        """Append to the buffer (lock held); strobes beyond capacity are counted, not kept."""
        if isinstance(item, Strobe):
            if self._n_buffered >= self._capacity:
                self._pending_gap += 1
                self.stats.strobes_dropped += 1
                return
            self._n_buffered += 1
        self._mark_gap()
        self._buf.append(item)
        self._cond.notify_all()

    def _mark_gap(self) -> None:
        """Put the overflow so far into the buffer at this point (lock held)."""
        if self._pending_gap:
            self._buf.append(_Gap(self._pending_gap))
            self._pending_gap = 0

    def _fail(self, exc: BoardError) -> None:
        with self._lock:
            if self._error is None:
                self._error = exc
                log.error("%s", exc)
            self._mark_gap()
            for w in self._waiters.values():
                w.event.set()
            self._cond.notify_all()

    def close(self) -> None:
        """Stop the reader and release the link. Strobes already buffered stay readable."""
        if self._closing:
            return
        if self._started and self._error is None:
            # Every way out (an exception, Ctrl-C, SIGTERM) passes here: never leave the board strobing.
            try:
                self._request("STOP", retry=False)
                self._started = False
            except BoardError as exc:
                log.warning("%s: could not stop the board on closing (%s); it stops on its own watchdog",
                            self.transport.description, exc)
        self._closing = True
        self._keepalive_wake.set()
        if self._keepalive is not None and threading.current_thread() is not self._keepalive:
            self._keepalive.join(timeout=2.0)
        self.transport.close()
        if self._reader.is_alive() and threading.current_thread() is not self._reader:
            self._reader.join(timeout=2.0)
        with self._lock:
            if self._error is None:
                self._error = BoardDisconnected(f"{self.transport.description} was closed")
            self._cond.notify_all()
