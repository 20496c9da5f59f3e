"""The trigger board's hardware-free core state machine.

The same class runs in the RP2040 firmware and in the mock board. It knows no
hardware: bytes come in through ``receive``, the hardware reports each strobe
edge through ``strobe``, time passes through ``tick``; the core answers with
bytes (``take_output``) and with commands for the hardware (``take_commands``).

Commands are tuples:

    ("start", config, at_us)   start strobing with config (dict) at board time at_us (0 = now)
    ("stop",)                  stop strobing now (STOP, or the watchdog)
    ("stop", "count")          a count run made its last edge: stop once that pulse has ended
    ("reset",)                 the host asked for a reset; stop, clear outputs

Runs unchanged on CPython and MicroPython: no dataclasses, typing or numpy.
"""

from firmware_proto import protocol as P

FW_VERSION = (0, 1, 0)

# Shortest period the firmware accepts (50 kHz) and shortest pulse: the PIO can
# go faster, but the strobe event stream and the cameras cannot.
MIN_PERIOD_NS = 20000
MIN_PULSE_NS = 1000
# The watchdog: a run with no well-formed message from the host for this long is stopped, as
# by a STOP (PROTOCOL.md section 7). The host keeps it alive with a PING or any request.
WATCHDOG_US = 2000000


class WrapExtender:
    """Extends a wrapping counter (e.g. ``time.ticks_us()``, 2**30) to 64 bits.

    Must be fed at least once per half wrap period, which the firmware's main
    loop does many times over.  The one unwrapping rule of the project: the host
    unwraps device stamps and counters with it too (``sync.clock.unwrap`` is its
    array form).  signed: a late sample from before the first wrap goes to the
    epoch before the first reading (a negative value); unsigned, it stays in the
    first epoch, as a 64-bit board time must.
    """

    def __init__(self, bits, signed=False):
        self.modulus = 1 << bits
        self.half = self.modulus >> 1
        self.signed = signed
        self.high = 0
        self.last = None

    def extend(self, raw):
        raw = raw % self.modulus
        if self.last is not None and raw < self.last and self.last - raw > self.half:
            self.high += self.modulus
        elif self.last is not None and raw > self.last and raw - self.last > self.half:
            # A late sample from before the last wrap: place it in the old epoch,
            # unless no wrap has been seen and that epoch would be negative.
            if self.high >= self.modulus or self.signed:
                return self.high - self.modulus + raw
            return raw
        self.last = raw
        return self.high + raw


class BoardCore:
    """Protocol handling, strobe bookkeeping and event batching for one board."""

    def __init__(self, board_id=b"mocap-rig", channels=P.MAX_CHANNELS, clock_hz=125000000,
                 max_events=2048, max_output=4096, batch_latency_us=1000, clock=None, validate=None,
                 watchdog_us=WATCHDOG_US, halt=None):
        self.board_id = board_id if isinstance(board_id, bytes) else board_id.encode()
        self.channels = channels
        self.clock_hz = clock_hz
        self.max_events = max_events
        self.max_output = max_output  # bytes queued for the host before events back up
        self.batch_latency_us = batch_latency_us
        self.clock = clock  # optional 64-bit µs clock, for exact PONG transmit times
        # optional validate(config) -> None or a reason: what this hardware cannot run
        # (e.g. PIO cycle limits) is refused at CONFIGURE rather than failing at START.
        self.validate = validate
        self.watchdog_us = watchdog_us  # 0: no watchdog
        # optional halt(): stop the strobe lines now and report, through strobe(), every edge
        # they made up to then. Called when the core ends a run (STOP, the watchdog) before
        # it flushes the run's events, so that none made before the stop is left out.
        self.halt = halt
        self.watchdog_stops = 0  # runs the watchdog ended, since boot
        self.last_rx_us = 0  # board time of the host's last well-formed message
        self._decoder = P.Decoder()
        self._boot_us = None
        self._now_us = 0
        self._out = bytearray()
        self._commands = []
        self._reset_state()

    def _reset_state(self):
        """Forget configuration, run and counters; queued replies and commands stay."""
        self.config = None
        self.state = P.STATE_IDLE
        self.seq = 0  # next strobe's sequence number in this run
        self.pending = []  # (seq, t_us) strobes not yet sent
        self.events_sent = 0
        self.events_lost = 0
        self.overruns = 0
        self.bad_frames = 0
        self.rx_frames = 0

    # ------------------------------------------------------------ inputs

    def receive(self, data, now_us):
        """Bytes from the host that arrived at board time now_us."""
        self._advance(now_us)
        for item in self._decoder.feed_items(data):
            if isinstance(item, P.Message):
                self.rx_frames += 1
                self.last_rx_us = now_us
                self._handle(item, now_us)
            else:
                self._on_bad_frame(item)

    def strobe(self, t_us):
        """The hardware fired a strobe at board time t_us (64-bit µs)."""
        if self.state == P.STATE_IDLE:
            return  # an edge that raced a STOP
        cfg = self.config
        if cfg["mode"] == P.MODE_COUNT and self.seq >= cfg["count"]:
            return
        self.state = P.STATE_RUNNING
        if len(self.pending) >= self.max_events:
            self.events_lost += 1
        else:
            self.pending.append((self.seq, t_us))
        self._next_seq()

    def overrun(self):
        """The hardware fired an edge it could not timestamp (e.g. a full PIO FIFO).

        The edge still exposed the cameras, so it takes its sequence number: the
        host sees a gap rather than every later strobe shifted by one.
        """
        if self.state == P.STATE_IDLE:
            return
        self.overruns += 1
        self._next_seq()

    def _next_seq(self):
        """An edge fired: take its sequence number; a count run ends at its last."""
        self.seq = (self.seq + 1) & 0xFFFFFFFF
        cfg = self.config
        if cfg["mode"] == P.MODE_COUNT and self.seq >= cfg["count"]:
            self._commands.append(("stop", "count"))
            self.state = P.STATE_IDLE
            self._flush_events()

    def tick(self, now_us):
        """Time passes: the watchdog; send strobe batches that are full or old enough."""
        self._advance(now_us)
        if (self.state != P.STATE_IDLE and self.watchdog_us
                and now_us - self.last_rx_us >= self.watchdog_us):
            self.watchdog_stops += 1
            self._end_run()
        if self.pending:
            full = len(self.pending) >= P.MAX_STROBE_BATCH
            old = now_us - self.pending[0][1] >= self.batch_latency_us
            if full or old or self.state == P.STATE_IDLE:
                self._flush_events()

    # ------------------------------------------------------------ outputs

    def take_output(self):
        """Bytes for the host, in order; the caller must send all of them."""
        if not self._out:
            return b""  # the common case in the main loop: no garbage for the GC
        out = bytes(self._out)
        self._out = bytearray()
        return out

    def take_commands(self):
        cmds = self._commands
        self._commands = []
        return cmds

    def announce(self):
        """Queue an unsolicited INFO (req 0), e.g. after boot."""
        self._send(self._info(0))

    # ------------------------------------------------------------ internals

    def _advance(self, now_us):
        if self._boot_us is None:
            self._boot_us = now_us
        self._now_us = now_us

    def _send(self, frame):
        self._out.extend(frame)

    def _ack(self, msg):
        self._send(P.make("ACK", msg.req, op=msg.opcode))

    def _nack(self, opcode, req, code, reason):
        self._send(P.make("NACK", req, op=opcode, code=code, reason=reason.encode()[:200]))

    def _on_bad_frame(self, exc):
        self.bad_frames += 1
        if exc.req is not None:
            self._nack(exc.opcode, exc.req, P.ERR_BAD_PAYLOAD if exc.opcode in P.SPECS else P.ERR_UNKNOWN_OPCODE, str(exc))

    def _info(self, req):
        return P.make("INFO", req, major=P.PROTOCOL_MAJOR, minor=P.PROTOCOL_MINOR,
                      fw_major=FW_VERSION[0], fw_minor=FW_VERSION[1], fw_patch=FW_VERSION[2],
                      channels=self.channels, clock_hz=self.clock_hz, board_id=self.board_id)

    def _flush_events(self, force=False):
        """Pending strobes -> STROBES frames, as far as the output budget allows (all if force)."""
        pending = self.pending
        i = 0
        n = len(pending)
        while i < n and (force or len(self._out) < self.max_output):
            seq0, t0 = pending[i]
            deltas = []
            j = i + 1
            prev_seq, prev_t = seq0, t0
            while j < n and len(deltas) < P.MAX_STROBE_BATCH - 1:
                s, t = pending[j]
                d = t - prev_t
                if s != ((prev_seq + 1) & 0xFFFFFFFF) or d < 0 or d > 0xFFFFFFFF:
                    break
                deltas.append(d)
                prev_seq, prev_t = s, t
                j += 1
            self._send(P.make("STROBES", 0, seq=seq0, t_us=t0, deltas_us=deltas))
            self.events_sent += j - i
            i = j
        self.pending = pending[i:]

    def _handle(self, msg, now_us):
        op = msg.opcode
        if op == P.HELLO:
            self._send(self._info(msg.req))
        elif op == P.CONFIGURE:
            self._configure(msg)
        elif op == P.START:
            self._start(msg, now_us)
        elif op == P.STOP:
            if self.state != P.STATE_IDLE:
                self._end_run()
            self._flush_events(True)  # every event of the run precedes the ACK
            self._ack(msg)
        elif op == P.PING:
            tx = self.clock() if self.clock is not None else now_us
            self._send(P.make("PONG", msg.req, host_time=msg.host_time, board_rx_us=now_us, board_tx_us=tx))
        elif op == P.GET_STATUS:
            self._send(P.make("STATUS", msg.req, **self.status_fields()))
        elif op == P.RESET:
            self._reset_state()
            self._commands.append(("reset",))
            self._ack(msg)
        else:
            self._nack(op, msg.req, P.ERR_UNKNOWN_OPCODE, "%s is not a host request" % msg.name)

    def _end_run(self):
        """Stop the run now (STOP, the watchdog); its edges made so far are still its own."""
        if self.halt is not None:
            self.halt()
        self._commands.append(("stop",))
        self.state = P.STATE_IDLE

    def status_fields(self):
        uptime = self._now_us - self._boot_us if self._boot_us is not None else 0
        return {
            "state": self.state, "configured": 1 if self.config else 0,
            "strobes": self.seq, "events_sent": self.events_sent & 0xFFFFFFFF,
            "events_lost": self.events_lost & 0xFFFFFFFF, "overruns": self.overruns & 0xFFFFFFFF,
            "bad_frames": self.bad_frames & 0xFFFFFFFF, "rx_frames": self.rx_frames & 0xFFFFFFFF,
            "uptime_us": uptime,
        }

    def _configure(self, msg):
        if self.state != P.STATE_IDLE:
            self._nack(msg.opcode, msg.req, P.ERR_BAD_STATE, "cannot configure while strobing; send STOP first")
            return
        f = msg.fields
        why = validate_config(f, self.channels)
        if why:
            self._nack(msg.opcode, msg.req, P.ERR_BAD_VALUE, why)
            return
        delays = list(f["delays_ns"]) + [0] * (self.channels - len(f["delays_ns"]))
        config = {
            "period_ns": f["period_ns"], "pulse_ns": f["pulse_ns"], "channel_mask": f["channel_mask"],
            "mode": f["mode"], "count": f["count"], "timecode": f["timecode"], "delays_ns": delays,
        }
        why = self.validate(config) if self.validate is not None else None
        if why:
            self._nack(msg.opcode, msg.req, P.ERR_BAD_VALUE, why)
            return
        self.config = config
        self._ack(msg)

    def _start(self, msg, now_us):
        if self.config is None:
            self._nack(msg.opcode, msg.req, P.ERR_NOT_CONFIGURED, "send CONFIGURE before START")
            return
        if self.state != P.STATE_IDLE:
            self._nack(msg.opcode, msg.req, P.ERR_BAD_STATE, "already strobing; send STOP first")
            return
        at = msg.at_us
        if at and at <= now_us:
            self._nack(msg.opcode, msg.req, P.ERR_BAD_VALUE,
                       "start time %d us is %d us in the past" % (at, now_us - at))
            return
        self._flush_events(True)  # the last run's events precede this ACK
        self.seq = 0
        self.state = P.STATE_ARMED
        self._commands.append(("start", dict(self.config), at))
        self._ack(msg)


def validate_config(f, channels):
    """CONFIGURE fields -> None if sound, else the reason."""
    period, pulse = f["period_ns"], f["pulse_ns"]
    if period < MIN_PERIOD_NS:
        return "period %d ns is below the %d ns minimum" % (period, MIN_PERIOD_NS)
    if pulse < MIN_PULSE_NS or pulse >= period:
        return "pulse %d ns must be at least %d ns and shorter than the period %d ns" % (pulse, MIN_PULSE_NS, period)
    if f["channel_mask"] == 0 or f["channel_mask"] >> channels:
        return "channel mask 0x%02x must name channels among the board's %d" % (f["channel_mask"], channels)
    if f["mode"] not in (P.MODE_CONTINUOUS, P.MODE_COUNT):
        return "mode %d is neither continuous (0) nor count (1)" % f["mode"]
    if f["mode"] == P.MODE_COUNT and f["count"] == 0:
        return "count mode needs a count of at least 1"
    if len(f["delays_ns"]) > channels:
        return "%d channel delays for a %d-channel board" % (len(f["delays_ns"]), channels)
    for d in f["delays_ns"]:
        if d + pulse >= period:
            return "delay %d ns plus pulse %d ns does not fit in the period %d ns" % (d, pulse, period)
    return None
