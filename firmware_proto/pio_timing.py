"""Cycle arithmetic for the RP2040 PIO strobe program (firmware/pio.py).

Pure integer arithmetic, so it runs unchanged on CPython and on MicroPython
(whose rp2 floats are single precision: no floats here at all). Every count is
in whole system clock cycles: the state machines run with the integer clock
divider 1, never a fractional divider, whose jitter would smear the edges.

One state machine drives one strobe line. Words it is loaded with, in
order (by the CPU before it runs, see Strober.prepare): D (delay count), L (low
count), N (strobes - 1, count mode), H (high count). The program, with the
cycles each part takes::

    (loaded: X = D, ISR = L, Y = N, OSR = H)
    wait 1 pin 0              SYNC pin: all state machines leave on one cycle
  delay:
    jmp x-- delay             D + 1        (only once, before the first edge)
  period:                     --- high phase: H + 6 cycles
    set pins, 1               1            the rising edge
    mov x, isr                1
    push noblock              1            the edge's word: DMA timestamps it
    mov isr, x                1            (push cleared ISR: L back)
    mov x, osr                1
  high:
    jmp x-- high              H + 1
                              --- low phase: L + 5 cycles
    set pins, 0               1
    mov x, isr                1
  low:
    jmp x-- low               L + 1
    jmp pin again             1            taken in continuous mode (jmp pin = SYNC, high)
    jmp y-- period            1            count mode (jmp pin = own line, low): next period
    irq rel(0)                             N + 1 strobes done: tells the CPU
  done:
    jmp done
  again:
    nop                       1            continuous mode; wraps to period

So a period is H + L + 11 cycles whichever mode, and the edges of lines with
different delays keep the same phase for ever. The delay loop's fixed cycle
is common to every line, so line c's rising edge comes D_c cycles after the
line with D = 0. In count mode the jmp pin reads the line's own output, driven
low L + 3 cycles before it reads; L >= 3 tolerates up to 6 cycles from output
to input (the input synchroniser takes 2), hence the minimum low phase. The
push comes 2 cycles after the edge, and the timestamp DMA (firmware/pio.py)
copies the µs timer a few cycles after that.
"""

HIGH_OVERHEAD = 6  # cycles of the high phase outside its loop count H
LOW_OVERHEAD = 5  # cycles of the low phase outside its loop count L
PERIOD_OVERHEAD = HIGH_OVERHEAD + LOW_OVERHEAD
MIN_LOW_COUNT = 3  # see the module docstring: count mode reads the line back
MIN_HIGH_CYCLES = HIGH_OVERHEAD
MIN_LOW_CYCLES = LOW_OVERHEAD + MIN_LOW_COUNT
U32_MAX = 0xFFFFFFFF  # the x/y loop counters are 32-bit

_NS = 1000000000
_PS = 1000000000000


def _check_int(value, name, minimum):
    if not isinstance(value, int) or isinstance(value, bool) or value < minimum:
        raise ValueError("%s must be an integer >= %d, got %r" % (name, minimum, value))


def ns_to_cycles(ns, sys_hz):
    """Nearest whole number of sys clock cycles to ns nanoseconds (halves round up)."""
    return (2 * ns * sys_hz + _NS) // (2 * _NS)


def cycles_to_ps(cycles, sys_hz):
    """Duration of cycles sys clock cycles in picoseconds, to the nearest ps."""
    return (2 * cycles * _PS + sys_hz) // (2 * sys_hz)


class Timing:
    """One CONFIGURE worked out in cycles. Durations are in ps (exact to 1 ps).

    Fields: sys_hz; requested period_ns, pulse_ns, delays_ns; period_cycles,
    high_cycles, low_cycles; high_count (H), low_count (L) and delay_counts (D
    per line) as loaded into the state machines; achieved period_ps, pulse_ps,
    delays_ps and their errors vs. the request (achieved - requested, in ps).
    """

    def __init__(self, sys_hz, period_ns, pulse_ns, delays_ns):
        _check_int(sys_hz, "system clock (Hz)", 1)
        _check_int(period_ns, "period_ns", 1)
        _check_int(pulse_ns, "pulse_ns", 1)
        self.sys_hz = sys_hz
        self.period_ns = period_ns
        self.pulse_ns = pulse_ns
        self.delays_ns = list(delays_ns)
        clock = "%d Hz" % sys_hz

        period = ns_to_cycles(period_ns, sys_hz)
        high = ns_to_cycles(pulse_ns, sys_hz)
        low = period - high
        if period < MIN_HIGH_CYCLES + MIN_LOW_CYCLES:
            raise ValueError("period %d ns is %d cycles at %s; the PIO program needs at least %d"
                             % (period_ns, period, clock, MIN_HIGH_CYCLES + MIN_LOW_CYCLES))
        if high < MIN_HIGH_CYCLES:
            raise ValueError("pulse %d ns is %d cycles at %s; the PIO program needs at least %d"
                             % (pulse_ns, high, clock, MIN_HIGH_CYCLES))
        if low < MIN_LOW_CYCLES:
            raise ValueError("pulse %d ns leaves %d low cycles of the %d ns period at %s; "
                             "the PIO program needs at least %d: shorten the pulse"
                             % (pulse_ns, low, period_ns, clock, MIN_LOW_CYCLES))
        self.period_cycles = period
        self.high_cycles = high
        self.low_cycles = low
        self.high_count = high - HIGH_OVERHEAD
        self.low_count = low - LOW_OVERHEAD
        for count, what, ns in ((self.high_count, "pulse", pulse_ns),
                                (self.low_count, "low time of the period", period_ns)):
            if count > U32_MAX:
                raise ValueError("%s of %d ns needs a loop count of %d at %s, over the "
                                 "32-bit counter's %d" % (what, ns, count, clock, U32_MAX))

        self.delay_counts = []
        for i, d in enumerate(self.delays_ns):
            _check_int(d, "delays_ns[%d]" % i, 0)
            count = ns_to_cycles(d, sys_hz)
            if count > U32_MAX:
                raise ValueError("delay %d ns of line %d needs a loop count of %d at %s, over "
                                 "the 32-bit counter's %d" % (d, i, count, clock, U32_MAX))
            self.delay_counts.append(count)

        self.period_ps = cycles_to_ps(period, sys_hz)
        self.pulse_ps = cycles_to_ps(high, sys_hz)
        self.delays_ps = [cycles_to_ps(c, sys_hz) for c in self.delay_counts]
        self.period_error_ps = self.period_ps - period_ns * 1000
        self.pulse_error_ps = self.pulse_ps - pulse_ns * 1000
        self.delay_errors_ps = [a - d * 1000 for a, d in zip(self.delays_ps, self.delays_ns)]

    def achieved_ns(self):
        """(period, pulse) actually produced, rounded to whole ns."""
        return ((self.period_ps + 500) // 1000, (self.pulse_ps + 500) // 1000)

    def fifo_words(self, line, count=0):
        """The four words line's state machine pulls: D, L, N, H.

        count 0 is continuous mode (N = 0 there makes a SYNC-low stop end at a
        period boundary); otherwise exactly count strobes, 1 .. 2**32.
        """
        if count:
            _check_int(count, "count", 1)
            if count > U32_MAX + 1:
                raise ValueError("count %d exceeds the 32-bit strobe counter (max %d)"
                                 % (count, U32_MAX + 1))
            n = count - 1
        else:
            n = 0
        return [self.delay_counts[line], self.low_count, n, self.high_count]

    def reference_line(self, channel_mask):
        """The enabled line with the smallest delay (lowest index on ties).

        Its edges are the ones timestamped; strobe times are reported for the
        delay-0 instant, i.e. the timestamp minus this line's delay.
        """
        best = None
        for i in range(len(self.delay_counts)):
            if channel_mask >> i & 1 and (best is None or self.delay_counts[i] < self.delay_counts[best]):
                best = i
        if best is None:
            raise ValueError("channel mask 0x%02x names none of the %d lines"
                             % (channel_mask, len(self.delay_counts)))
        return best

    def delay_us(self, line):
        """Line's achieved delay, to the nearest µs (for timestamp correction)."""
        return (self.delays_ps[line] + 500000) // 1000000

    def as_dict(self):
        keys = ("sys_hz", "period_ns", "pulse_ns", "delays_ns", "period_cycles", "high_cycles",
                "low_cycles", "high_count", "low_count", "delay_counts", "period_ps", "pulse_ps",
                "delays_ps", "period_error_ps", "pulse_error_ps", "delay_errors_ps")
        out = {}
        for k in keys:
            out[k] = getattr(self, k)
        return out


def plan(sys_hz, period_ns, pulse_ns, delays_ns=()):
    """Request in ns -> Timing in whole cycles; ValueError if the PIO cannot do it."""
    return Timing(sys_hz, period_ns, pulse_ns, delays_ns)


def missed_edges(last_us, t_us, period_ps):
    """How many edges fired between two timestamped edges without a timestamp.

    Edges come exactly every period (the PIO and the µs timer share the
    crystal), so a gap of about k periods between timestamps means k - 1
    edges whose interrupt was lost. Rounding to the nearest period tolerates
    interrupt latency jitter up to half a period.
    """
    gap_ps = (t_us - last_us) * 1000000
    periods = (2 * gap_ps + period_ps) // (2 * period_ps)
    return periods - 1 if periods > 1 else 0
