"""PIO cycle arithmetic: hand-computed cases, error bounds, rejections; the cycle
budget checked against the program in firmware/pio.py (lifted from its source: it
imports rp2 and machine). main.py's edge bookkeeping is in test_firmware_main.py."""

import ast
import re
from fractions import Fraction
from pathlib import Path

import pytest
from hypothesis import given, strategies as st

from firmware_proto import pio_timing as T

F125 = 125_000_000  # RP2040 default: 8 ns per cycle


def test_program_overhead_constants():
    # The cycle budget documented in the module docstring.
    assert T.HIGH_OVERHEAD == 6 and T.LOW_OVERHEAD == 5 and T.PERIOD_OVERHEAD == 11
    assert T.MIN_HIGH_CYCLES == 6 and T.MIN_LOW_CYCLES == 8


def test_1khz_100us_at_125mhz():
    t = T.plan(F125, 1_000_000, 100_000)
    assert (t.period_cycles, t.high_cycles, t.low_cycles) == (125_000, 12_500, 112_500)
    # H + 6 high cycles, L + 5 low cycles.
    assert (t.high_count, t.low_count) == (12_494, 112_495)
    assert t.high_count + t.low_count + T.PERIOD_OVERHEAD == t.period_cycles
    assert (t.period_ps, t.pulse_ps) == (1_000_000_000, 100_000_000)
    assert (t.period_error_ps, t.pulse_error_ps) == (0, 0)
    assert t.achieved_ns() == (1_000_000, 100_000)


def test_240hz_rounds_to_nearest_cycle():
    # 4 166 667 ns * 0.125 cycles/ns = 520 833.375 -> 520 833 cycles = 4 166 664 ns.
    t = T.plan(F125, 4_166_667, 1_000_000)
    assert t.period_cycles == 520_833
    assert t.period_ps == 4_166_664_000 and t.period_error_ps == -3_000
    assert (t.high_count, t.low_count) == (124_994, 520_833 - 125_000 - 5)


def test_30hz_rounds_up():
    # 33 333 333 ns * 0.125 = 4 166 666.625 -> 4 166 667 cycles = 33 333 336 ns.
    t = T.plan(F125, 33_333_333, 2_000_000)
    assert t.period_cycles == 4_166_667
    assert t.period_ps == 33_333_336_000 and t.period_error_ps == 3_000
    assert t.achieved_ns() == (33_333_336, 2_000_000)


def test_half_cycle_rounds_up():
    # 1 000 004 ns = 125 000.5 cycles.
    assert T.plan(F125, 1_000_004, 100_000).period_cycles == 125_001
    assert T.ns_to_cycles(4, F125) == 1 and T.ns_to_cycles(3, F125) == 0


def test_non_integer_ns_per_cycle():
    # 133 MHz: 1 ms is exact, 240 Hz is not; 1 cycle = 7518.796... ps.
    t = T.plan(133_000_000, 4_166_667, 1_000_000)
    assert t.period_cycles == 554_167  # 554 166.711
    assert t.period_ps == 4_166_669_173  # 554167e12 / 133e6 = 4 166 669 172.9 ps
    assert t.pulse_ps == 1_000_000_000 and t.high_cycles == 133_000


def test_delays():
    t = T.plan(F125, 1_000_000, 100_000, [0, 8, 1000, 3, 4])
    assert t.delay_counts == [0, 1, 125, 0, 1]
    assert t.delays_ps == [0, 8_000, 1_000_000, 0, 8_000]
    assert t.delay_errors_ps == [0, 0, 0, -3_000, 4_000]
    assert t.delay_us(2) == 1 and t.delay_us(1) == 0


def test_fifo_words_order_and_count():
    t = T.plan(F125, 1_000_000, 100_000, [16, 0])
    # D, L, N, H: the order Strober.prepare loads them.
    assert t.fifo_words(0) == [2, 112_495, 0, 12_494]
    assert t.fifo_words(1, count=10) == [0, 112_495, 9, 12_494]
    assert t.fifo_words(1, count=1)[2] == 0
    assert t.fifo_words(1, count=2 ** 32)[2] == 0xFFFFFFFF
    with pytest.raises(ValueError, match="32-bit strobe counter"):
        t.fifo_words(1, count=2 ** 32 + 1)
    with pytest.raises(ValueError, match="count"):
        t.fifo_words(1, count=-1)


def test_reference_line():
    t = T.plan(F125, 1_000_000, 100_000, [500, 40, 40, 0])
    assert t.reference_line(0b0111) == 1  # smallest delay, lowest index on ties
    assert t.reference_line(0b1111) == 3
    assert t.reference_line(0b0001) == 0
    with pytest.raises(ValueError, match="names none"):
        t.reference_line(0b10000)


def test_minimum_sizes_accepted():
    # 6 high + 8 low cycles = 14 cycles = 112 ns at 125 MHz.
    t = T.plan(F125, 112, 48)
    assert (t.high_count, t.low_count) == (0, T.MIN_LOW_COUNT)


@pytest.mark.parametrize("period, pulse, match", [
    (104, 48, "period 104 ns is 13 cycles"),
    (1000, 40, "pulse 40 ns is 5 cycles"),
    (1000, 940, "leaves 7 low cycles"),
    (1000, 0, "pulse_ns must be an integer >= 1"),
    (0, 10, "period_ns must be an integer >= 1"),
    (1000.0, 100, "period_ns must be an integer"),
])
def test_rejections(period, pulse, match):
    with pytest.raises(ValueError, match=match):
        T.plan(F125, period, pulse)


def test_rejects_bad_clock_and_delays():
    with pytest.raises(ValueError, match="system clock"):
        T.plan(0, 1_000_000, 1000)
    with pytest.raises(ValueError, match=r"delays_ns\[1\]"):
        T.plan(F125, 1_000_000, 1000, [0, -5])


def test_rejects_32bit_overflow():
    # 40 s at 125 MHz is 5e9 cycles; the 32-bit counters stop at 4 294 967 295.
    with pytest.raises(ValueError, match="32-bit"):
        T.plan(F125, 40_000_000_000, 1000)
    with pytest.raises(ValueError, match="32-bit"):
        T.plan(F125, 80_000_000_000, 40_000_000_000)
    with pytest.raises(ValueError, match="delay .* 32-bit"):
        T.plan(F125, 1_000_000, 1000, [40_000_000_000])
    # The largest u32 period (4.29 s) fits even at a 420 MHz overclock.
    T.plan(420_000_000, 0xFFFFFFFF, 1000)


@given(sys_hz=st.integers(10_000_000, 420_000_000),
       period=st.integers(20_000, 0xFFFFFFFF),
       frac=st.floats(0.0001, 0.9999))
def test_achieved_within_half_a_cycle(sys_hz, period, frac):
    pulse = max(1000, int(period * frac))
    try:
        t = T.plan(sys_hz, period, pulse, [period - pulse - 1])
    except ValueError as exc:
        assert "low cycles" in str(exc)  # only a pulse crowding the period out
        return
    # Exact: |cycles / f - requested| <= half a cycle.
    cycle = Fraction(10 ** 9, sys_hz)
    assert abs(t.period_cycles * cycle - period) <= cycle / 2
    assert abs(t.high_cycles * cycle - pulse) <= cycle / 2
    assert abs(t.delay_counts[0] * cycle - (period - pulse - 1)) <= cycle / 2
    # The ps figures are the exact durations rounded to 1 ps.
    assert abs(t.period_ps - t.period_cycles * cycle * 1000) <= Fraction(1, 2)
    assert abs(t.period_error_ps) <= cycle * 1000 / 2 + 1
    assert t.high_count + t.low_count + T.PERIOD_OVERHEAD == t.period_cycles
    assert t.high_count >= 0 and t.low_count >= T.MIN_LOW_COUNT


def test_missed_edges():
    p = 1_000_000_000  # 1 ms in ps
    assert T.missed_edges(5_000, 6_000, p) == 0
    assert T.missed_edges(5_000, 6_490, p) == 0  # latency jitter under half a period
    assert T.missed_edges(5_000, 5_600, p) == 0
    assert T.missed_edges(5_000, 6_510, p) == 1
    assert T.missed_edges(5_000, 9_020, p) == 3
    assert T.missed_edges(5_000, 4_000, p) == 0  # out of order: nothing missed
    # 240 Hz at 125 MHz: 3 periods are 12 499.992 µs.
    p240 = T.plan(F125, 4_166_667, 1_000_000).period_ps
    assert T.missed_edges(0, 12_500, p240) == 2
    assert T.missed_edges(0, 10_416, p240) == 1 and T.missed_edges(0, 10_417, p240) == 2


# ---------------------------------------------------------------- the program itself
# firmware/pio.py imports rp2, so it is not imported here: the body of its
# strobe() program is lifted out of the source and run against a recorder, and
# the recorded program runs on a small cycle-level model of a PIO state machine
# (1 cycle per instruction, stalls on pull and wait, inputs seen through a
# synchroniser of `latency` cycles), its registers loaded first as
# Strober.prepare does (pio._LOAD, also lifted). This checks the cycle budget in
# pio_timing's docstring against the program as written.

PIO_SOURCE = Path(T.__file__).resolve().parent / "firmware" / "pio.py"
M32 = 0xFFFFFFFF


def recorded_program():
    tree = ast.parse(PIO_SOURCE.read_text())
    (fn,) = [n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name == "strobe"]
    fn.decorator_list = []
    prog = {"instrs": [], "labels": {}, "wrap_target": 0, "wrap": None}

    def add(*instr):
        prog["instrs"].append(instr)

    def jmp(cond, label=None):
        add("jmp", None, cond) if label is None else add("jmp", cond, label)

    ns = {
        "pull": lambda *a: add("pull", *a), "push": lambda *a: add("push", *a),
        "mov": lambda d, s: add("mov", d, s), "set": lambda d, v: add("set", d, v),
        "wait": lambda pol, src, i: add("wait", pol, src, i), "irq": lambda i: add("irq", i),
        "nop": lambda: add("nop"), "jmp": jmp,
        "label": lambda name: prog["labels"].__setitem__(name, len(prog["instrs"])),
        "wrap_target": lambda: prog.__setitem__("wrap_target", len(prog["instrs"])),
        "wrap": lambda: prog.__setitem__("wrap", len(prog["instrs"]) - 1),
        "rel": lambda i: ("rel", i),
    }
    for name in ("x", "y", "osr", "isr", "pins", "pin", "x_dec", "y_dec", "noblock", "block", "null"):
        ns[name] = name
    exec(compile(ast.Module(body=[fn], type_ignores=[]), str(PIO_SOURCE), "exec"), ns)
    ns["strobe"]()
    return prog


def preload():
    """Where Strober.prepare puts each word of fifo_words before the state machine runs: the
    destinations of pio._LOAD's `mov(…, osr)` after each pull, the last word left in the OSR."""
    tree = ast.parse(PIO_SOURCE.read_text())
    (node,) = [n for n in tree.body if isinstance(n, ast.Assign) and getattr(n.targets[0], "id", None) == "_LOAD"]
    texts = [call.args[0].value for call in node.value.elts]
    return [re.fullmatch(r"mov\((\w+), osr\)", text).group(1) for text in texts] + ["osr"]


def simulate(prog, words, cycles, jmp_pin="sync", sync_at=5, latency=2, sync_until=None):
    """Run one state machine; returns rise, fall, irq and push cycles."""
    instrs, labels = prog["instrs"], prog["labels"]
    reg = {"x": 0, "y": 0, "isr": 0, "osr": 0}
    for dest, word in zip(preload(), words):
        reg["osr"] = reg[dest] = word
    tx = []
    level, out = 0, []
    ev = {"rise": [], "fall": [], "irq": [], "push": []}
    pc = 0

    def seen(signal, c):  # an input as the state machine sees it at cycle c
        c -= latency
        if signal == "sync":
            return c >= sync_at and (sync_until is None or c < sync_until)
        return c >= 0 and out[c]

    for c in range(cycles):
        op = instrs[pc]
        nxt = prog["wrap_target"] if pc == prog["wrap"] else pc + 1
        kind = op[0]
        if kind == "pull":
            if not tx:
                nxt = pc  # stall
            else:
                reg["osr"] = tx.pop(0)
        elif kind == "mov":
            reg[op[1]] = reg[op[2]]
        elif kind == "wait":
            assert op[1:] == (1, "pin", 0)
            if not seen("sync", c):
                nxt = pc
        elif kind == "jmp":
            cond, target = op[1], labels[op[2]]
            if cond is None:
                taken = True
            elif cond in ("x_dec", "y_dec"):
                r = cond[0]
                taken = reg[r] != 0
                reg[r] = (reg[r] - 1) & M32
            elif cond == "pin":
                taken = bool(seen(jmp_pin, c))
            else:
                raise AssertionError(cond)
            if taken:
                nxt = target
        elif kind == "set":
            assert op[1] == "pins"
            if op[2] and not level:
                ev["rise"].append(c)
            if level and not op[2]:
                ev["fall"].append(c)
            level = op[2]
        elif kind == "irq":
            assert op[1] == ("rel", 0)
            ev["irq"].append(c)
        elif kind == "push":
            ev["push"].append(c)
            reg["isr"] = 0  # a push clears the ISR, full FIFO or not
        else:
            assert kind == "nop", op
        out.append(level)
        pc = nxt
    return ev


def test_program_fits_and_uses_known_instructions():
    prog = recorded_program()
    assert len(prog["instrs"]) <= 32  # one PIO block's instruction memory
    # Beside the timecode panel's 11 instructions (leds.py) in one block's 32.
    assert len(prog["instrs"]) + 11 <= 32
    assert {i[0] for i in prog["instrs"]} <= {"mov", "wait", "jmp", "set", "irq", "push", "nop"}
    # Loaded in the order of Timing.fifo_words: D -> x, L -> isr, N -> y, H stays in osr.
    assert preload() == ["x", "isr", "y", "osr"]


@pytest.mark.parametrize("mode_count", [0, 3])
def test_program_cycle_budget(mode_count):
    # 1 GHz: 1 cycle = 1 ns, so the ns figures are the cycle counts.
    t = T.plan(1_000_000_000, 40, 13, [0, 7])
    prog = recorded_program()
    runs = []
    for line in (0, 1):
        ev = simulate(prog, t.fifo_words(line, mode_count), 400, "self" if mode_count else "sync")
        runs.append(ev)
        rises, falls = ev["rise"], ev["fall"]
        assert [b - a for a, b in zip(rises, rises[1:])] == [t.period_cycles] * (len(rises) - 1)
        assert [f - r for r, f in zip(rises, falls)] == [t.high_cycles] * len(falls)
        assert ev["push"] == [r + 2 for r in rises]  # each edge's word for the timestamp DMA
        if mode_count:
            assert len(rises) == mode_count and len(ev["irq"]) == 1
            assert ev["irq"][0] > falls[-1] + t.low_cycles - T.LOW_OVERHEAD
        else:
            assert len(rises) >= 9 and ev["irq"] == []
    # Line 1's delay shifts every edge by its delay count, and only by that.
    assert [b - a for a, b in zip(runs[0]["rise"], runs[1]["rise"])] == [t.delay_counts[1]] * len(runs[1]["rise"])


@pytest.mark.parametrize("latency", [2, 3, 4, 5, 6])
def test_count_mode_at_minimum_low_time_survives_input_latency(latency):
    t = T.plan(1_000_000_000, T.MIN_HIGH_CYCLES + T.MIN_LOW_CYCLES, T.MIN_HIGH_CYCLES, [0])
    ev = simulate(recorded_program(), t.fifo_words(0, 4), 200, "self", latency=latency)
    assert len(ev["rise"]) == 4 and len(ev["irq"]) == 1
    rises = ev["rise"]
    assert [b - a for a, b in zip(rises, rises[1:])] == [t.period_cycles] * 3


def test_continuous_mode_stops_at_a_period_end_when_sync_drops():
    # The firmware's STOP stops at once; N = 0 in continuous mode also makes a
    # SYNC drop end the run cleanly at the end of the period under way.
    t = T.plan(1_000_000_000, 40, 13, [0])
    ev = simulate(recorded_program(), t.fifo_words(0), 400, "sync", sync_until=150)
    (done,) = ev["irq"]
    assert len(ev["rise"]) == len(ev["fall"]) and ev["rise"][-1] < 150 + 2 < done
    assert done - ev["rise"][-1] <= t.period_cycles

