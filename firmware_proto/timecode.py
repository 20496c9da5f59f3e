"""The LED timecode panel: its layout and what each LED shows at every instant.

A row of 19 LEDs in view of every camera. From each strobe edge to the next the panel shows
the strobe's sequence number, and a phase counter that steps through 256 states per period,
so a camera's exposure window can be located inside the period from the brightness of the
LEDs it integrated. The host renders (hw_mocks.leds) and decodes (sync.timecode) with these
same functions; the firmware (firmware/leds.py) drives the real LEDs to match.

Panel order (left to right as the cameras see it, LED index = position):

    0        REF_OFF   never lit: black level (ambient light, the cameras' own IR reflected)
    1        REF_ON    lit for the whole run: full scale (light per µs of exposure)
    2 .. 9   PHASE j   bit j of gray(phase step index), j = 0 .. 7
    10 .. 17 CODE c    bit c of gray(seq mod 256), c = 0 .. 7
    18       PARITY    parity of the code bits (equals seq & 1: a Gray code step flips one bit)

Phase: a period T is cut into PHASE_STEPS = 256 steps of ``phase_step_ps`` (a whole number
of board clock cycles) from the strobe edge; step i covers [i * step, (i + 1) * step) and the
last step, 255, runs on to the next edge (it absorbs the rounding and the firmware's margin).
During step i the phase LEDs show gray(i), so every step boundary inside an exposure splits
the light of one LED between two known patterns. Gray rather than natural binary because
binary is complement-symmetric about every step boundary that is a multiple of 2**k (steps
c - 1 - i and c + i differ in all low bits): an exposure centred there lights every LED for
exactly half its length, whatever the length, so the length cannot be read. Gray code is
mirror-symmetric there instead (both halves light the same LEDs), which keeps it readable.

Code and parity: constant from strobe k's edge to strobe k+1's edge. Gray code, so an exposure
straddling an edge leaves exactly one code LED (and the parity LED) part-lit; the decoder
rejects such a frame instead of reading a wrong number.

Why a counter rather than a one-hot bar of K LEDs: locating both ends of the
exposure needs a known light-per-µs scale, which only a whole step inside the exposure gives;
a one-hot bar needs K > 2T/E_min LEDs for that (84 at 240 Hz for a 100 µs exposure), the
counter needs log2 of it. With 8 bits any exposure of two steps or more holds a whole step:
a step is 16.3 µs at 240 Hz, 7.8 µs at 500 Hz, 130 µs at 30 Hz (so at 30 Hz exposures under
260 µs are located to their midpoint only).

Times are integer ns (boundaries in ps where they are not whole ns): portable integer
arithmetic only, so CPython and MicroPython give identical results. No typing, dataclasses,
numpy or floats.
"""

CODE_BITS = 8
CODE_MOD = 1 << CODE_BITS
PHASE_BITS = 8
PHASE_STEPS = 1 << PHASE_BITS

REF_OFF = 0
REF_ON = 1
PHASE0 = 2
CODE0 = PHASE0 + PHASE_BITS
PARITY = CODE0 + CODE_BITS
N_LEDS = PARITY + 1

KIND_REF_OFF = "ref_off"
KIND_REF_ON = "ref_on"
KIND_PHASE = "phase"
KIND_CODE = "code"
KIND_PARITY = "parity"

DEFAULT_SYS_HZ = 125000000
# Cycles of one phase step spent outside its delay loop (firmware/leds.py: out, mov, jmp).
PHASE_LOOP_CYCLES = 4
# Smallest delay-loop count: the step's last instruction reads back (jmp pin) the flag pin
# its first one set, through the 2-cycle input synchroniser.
PHASE_MIN_DELAY = 2
# Cycles kept free before the next edge after the last step's loop, so the state machine is
# waiting for the edge when it comes (the 2-cycle input synchroniser and the wait, with room).
PHASE_MARGIN_CYCLES = 16

# Phase DMA word (firmware/leds.py): the step's LED pattern, and a "more steps" flag that is
# set on every step but the last (it drives a spare pin the state machine reads back).
PHASE_WORD_MORE = 1 << PHASE_BITS

# Shift register word (two 74HCT595, 16 outputs): output Qn shows bit n of code_word().
SHIFT_BITS = 16
SHIFT_CODE0 = 0  # Q0 .. Q7: code bits 0 .. 7
SHIFT_PARITY = CODE_BITS  # Q8
SHIFT_REF_ON = CODE_BITS + 1  # Q9; Q10 .. Q15 unused, always 0

# The board's one ns <-> cycle arithmetic (also imported from here by the tests).
from firmware_proto.pio_timing import cycles_to_ps, ns_to_cycles  # noqa: E402


def led_kind(led):
    """LED index -> (kind, bit): bit is the phase or code bit, -1 for the others."""
    if led == REF_OFF:
        return (KIND_REF_OFF, -1)
    if led == REF_ON:
        return (KIND_REF_ON, -1)
    if PHASE0 <= led < CODE0:
        return (KIND_PHASE, led - PHASE0)
    if CODE0 <= led < PARITY:
        return (KIND_CODE, led - CODE0)
    if led == PARITY:
        return (KIND_PARITY, -1)
    raise ValueError("LED index %r is not in 0 .. %d" % (led, N_LEDS - 1))


def led_name(led):
    kind, bit = led_kind(led)
    return kind if bit < 0 else "%s%d" % (kind, bit)


# ---------------------------------------------------------------- Gray code


def gray_encode(n):
    """Non-negative integer -> its reflected binary Gray code."""
    if n < 0:
        raise ValueError("Gray code of a negative number %d" % n)
    return n ^ (n >> 1)


def gray_decode(g):
    """Gray code -> the integer it encodes (inverse of gray_encode)."""
    if g < 0:
        raise ValueError("negative Gray code %d" % g)
    n = g
    g >>= 1
    while g:
        n ^= g
        g >>= 1
    return n


def code_bits(seq):
    """The code LEDs' value for strobe seq: gray(seq mod 256)."""
    return gray_encode(seq % CODE_MOD)


def parity_bit(seq):
    """The parity LED for strobe seq: odd parity of the code bits, which is seq & 1."""
    g = code_bits(seq)
    p = 0
    while g:
        p ^= g & 1
        g >>= 1
    return p


def code_word(seq):
    """The 16-bit shift register word latched at strobe seq's edge (ref on, parity, code)."""
    return (code_bits(seq) << SHIFT_CODE0) | (parity_bit(seq) << SHIFT_PARITY) | (1 << SHIFT_REF_ON)


# ---------------------------------------------------------------- phase steps


def phase_step_cycles(period_ns, sys_hz=DEFAULT_SYS_HZ):
    """Board clock cycles of one phase step (steps 0 .. 254) for a strobe period.

    ValueError when the period is too short for 256 steps of the PIO loop.
    """
    if not isinstance(period_ns, int) or period_ns <= 0:
        raise ValueError("period_ns must be a positive integer, got %r" % (period_ns,))
    if not isinstance(sys_hz, int) or sys_hz <= 0:
        raise ValueError("sys_hz must be a positive integer, got %r" % (sys_hz,))
    period = ns_to_cycles(period_ns, sys_hz)
    step = (period - PHASE_MARGIN_CYCLES) // PHASE_STEPS
    least = PHASE_LOOP_CYCLES + PHASE_MIN_DELAY
    if step < least:
        raise ValueError("period %d ns is %d cycles at %d Hz; the timecode panel needs at least %d"
                         % (period_ns, period, sys_hz, PHASE_STEPS * least + PHASE_MARGIN_CYCLES))
    return step


def phase_delay_count(period_ns, sys_hz=DEFAULT_SYS_HZ):
    """The delay-loop count the firmware loads so that one step takes phase_step_cycles."""
    return phase_step_cycles(period_ns, sys_hz) - PHASE_LOOP_CYCLES


def phase_step_ps(period_ns, sys_hz=DEFAULT_SYS_HZ):
    """Length of one phase step in ps, to the nearest ps (exact at 125 MHz: 8000 ps a cycle)."""
    return cycles_to_ps(phase_step_cycles(period_ns, sys_hz), sys_hz)


def _boundary_ns(i, step_ps, period_ns):
    """Start of phase step i in ns (i = 256: the period's end)."""
    if i >= PHASE_STEPS:
        return period_ns
    return (i * step_ps + 500) // 1000


def phase_boundaries_ns(period_ns, sys_hz=DEFAULT_SYS_HZ):
    """The 257 step boundaries in ns from the edge: step i is [b[i], b[i + 1]); b[256] = period."""
    step = phase_step_ps(period_ns, sys_hz)
    return [_boundary_ns(i, step, period_ns) for i in range(PHASE_STEPS + 1)]


def phase_step_at(t_in_period_ns, period_ns, sys_hz=DEFAULT_SYS_HZ):
    """The phase step shown at t ns after the edge, 0 <= t < period_ns."""
    _check_t(t_in_period_ns, period_ns)
    step = phase_step_ps(period_ns, sys_hz)
    # t * 1000 // step is within one of the answer (boundaries are rounded to whole ns).
    i = min((t_in_period_ns * 1000) // step, PHASE_STEPS - 1)
    while i > 0 and _boundary_ns(i, step, period_ns) > t_in_period_ns:
        i -= 1
    while i < PHASE_STEPS - 1 and _boundary_ns(i + 1, step, period_ns) <= t_in_period_ns:
        i += 1
    return i


def _check_t(t, period_ns):
    if not isinstance(t, int) or not 0 <= t < period_ns:
        raise ValueError("time %r ns is not an integer in [0, period %d ns)" % (t, period_ns))


# ---------------------------------------------------------------- what the LEDs show


def phase_pattern(step):
    """The phase LEDs during step 0 .. 255: gray(step), bit j for phase LED j."""
    if not 0 <= step < PHASE_STEPS:
        raise ValueError("phase step %r is not in 0 .. %d" % (step, PHASE_STEPS - 1))
    return gray_encode(step)


def phase_word(step):
    """The word the phase state machine takes for a step: pattern, and the more-steps flag."""
    return phase_pattern(step) | (PHASE_WORD_MORE if step < PHASE_STEPS - 1 else 0)


def phase_end_ns(period_ns, sys_hz=DEFAULT_SYS_HZ):
    """When, after the edge, the phase state machine waits for the next edge: the reference
    strobe pulse must have ended by then (pulse_ns below this), or a period is lost."""
    return (PHASE_STEPS * phase_step_ps(period_ns, sys_hz) + 500) // 1000


def led_states(seq, t_in_period_ns, period_ns, sys_hz=DEFAULT_SYS_HZ):
    """The panel at t ns after strobe seq's edge (0 <= t < period): list of N_LEDS 0/1."""
    phase = phase_pattern(phase_step_at(t_in_period_ns, period_ns, sys_hz))
    code = code_bits(seq)
    out = [0, 1]
    for j in range(PHASE_BITS):
        out.append((phase >> j) & 1)
    for c in range(CODE_BITS):
        out.append((code >> c) & 1)
    out.append(parity_bit(seq))
    return out


def on_intervals(led, seq, period_ns, sys_hz=DEFAULT_SYS_HZ):
    """Where LED led is lit in strobe seq's period: sorted disjoint [(start_ns, end_ns), ...]
    within [0, period_ns), adjacent lit steps merged. Exactly the times led_states shows 1."""
    kind, bit = led_kind(led)
    if kind == KIND_REF_OFF:
        return []
    if kind == KIND_REF_ON:
        return [(0, period_ns)]
    if kind == KIND_CODE:
        return [(0, period_ns)] if (code_bits(seq) >> bit) & 1 else []
    if kind == KIND_PARITY:
        return [(0, period_ns)] if parity_bit(seq) else []
    # Runs of consecutive steps with the bit set (Gray bit j: 2**(j+1) steps long, mostly).
    b = phase_boundaries_ns(period_ns, sys_hz)
    out = []
    start = -1
    for i in range(PHASE_STEPS + 1):
        lit = i < PHASE_STEPS and (phase_pattern(i) >> bit) & 1
        if lit and start < 0:
            start = i
        elif not lit and start >= 0:
            out.append((b[start], b[i]))
            start = -1
    return out


def panel_table(period_ns, sys_hz=DEFAULT_SYS_HZ):
    """A summary of the layout for a period, for documentation and tests (dict of ints)."""
    return {
        "n_leds": N_LEDS, "code_bits": CODE_BITS, "phase_bits": PHASE_BITS,
        "phase_step_cycles": phase_step_cycles(period_ns, sys_hz),
        "phase_step_ps": phase_step_ps(period_ns, sys_hz),
        "last_step_ns": period_ns - phase_boundaries_ns(period_ns, sys_hz)[PHASE_STEPS - 1],
    }
