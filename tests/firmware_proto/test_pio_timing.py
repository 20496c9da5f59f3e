"""PIO cycle arithmetic: hand-computed cases, error bounds, rejections; the cycle
budget checked against the program in firmware/pio.py, and main.py's edge
bookkeeping (both lifted from their source: they import rp2 and machine)."""

import ast
from fractions import Fraction
from pathlib import Path

import pytest
from hypothesis import given, strategies as st

from firmware_proto import core as C
from firmware_proto import pio_timing as T
from firmware_proto import protocol as P

F125 = 125_000_000  # RP2040 default: 8 ns per cycle


def test_program_overhead_constants():
    # The cycle budget documented in the module docstring.
    assert T.HIGH_OVERHEAD == 4 and T.LOW_OVERHEAD == 5 and T.PERIOD_OVERHEAD == 9
    assert T.MIN_HIGH_CYCLES == 4 and T.MIN_LOW_CYCLES == 8


def test_1khz_100us_at_125mhz():
    t = T.plan(F125, 1_000_000, 100_000)
    assert (t.period_cycles, t.high_cycles, t.low_cycles) == (125_000, 12_500, 112_500)
    # H + 4 high cycles, L + 5 low cycles.
    assert (t.high_count, t.low_count) == (12_496, 112_495)
    assert t.high_count + t.low_count + T.PERIOD_OVERHEAD == t.period_cycles
    assert (t.period_ps, t.pulse_ps) == (1_000_000_000, 100_000_000)
    assert (t.period_error_ps, t.pulse_error_ps) == (0, 0)
    assert t.achieved_ns() == (1_000_000, 100_000)


def test_240hz_rounds_to_nearest_cycle():
    # 4 166 667 ns * 0.125 cycles/ns = 520 833.375 -> 520 833 cycles = 4 166 664 ns.
    t = T.plan(F125, 4_166_667, 1_000_000)
    assert t.period_cycles == 520_833
    assert t.period_ps == 4_166_664_000 and t.period_error_ps == -3_000
    assert (t.high_count, t.low_count) == (124_996, 520_833 - 125_000 - 5)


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
    # D, L, N, H: the order the program pulls them.
    assert t.fifo_words(0) == [2, 112_495, 0, 12_496]
    assert t.fifo_words(1, count=10) == [0, 112_495, 9, 12_496]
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
    # 4 high + 8 low cycles = 12 cycles = 96 ns at 125 MHz.
    t = T.plan(F125, 96, 32)
    assert (t.high_count, t.low_count) == (0, T.MIN_LOW_COUNT)


@pytest.mark.parametrize("period, pulse, match", [
    (88, 32, "period 88 ns is 11 cycles"),
    (1000, 24, "pulse 24 ns is 3 cycles"),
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
# synchroniser of `latency` cycles). This checks the cycle budget in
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


def simulate(prog, words, cycles, jmp_pin="sync", sync_at=5, latency=2, sync_until=None):
    """Run one state machine; returns rise, fall, irq and push cycles."""
    instrs, labels = prog["instrs"], prog["labels"]
    reg = {"x": 0, "y": 0, "isr": 0, "osr": 0}
    tx = list(words)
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
        else:
            assert kind == "nop", op
        out.append(level)
        pc = nxt
    return ev


def test_program_fits_and_uses_known_instructions():
    prog = recorded_program()
    assert len(prog["instrs"]) <= 32  # one PIO block's instruction memory
    assert {i[0] for i in prog["instrs"]} <= {"pull", "mov", "wait", "jmp", "set", "irq", "push", "nop"}
    # Four pulls, in the order of Timing.fifo_words: D -> x, L -> isr, N -> y, H stays in osr.
    pulls = [prog["instrs"][i + 1] for i, op in enumerate(prog["instrs"]) if op[0] == "pull"]
    assert pulls[:3] == [("mov", "x", "osr"), ("mov", "isr", "osr"), ("mov", "y", "osr")]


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
        assert ev["irq"] == [r + 1 for r in rises]
        if mode_count:
            assert len(rises) == mode_count and len(ev["push"]) == 1
            assert ev["push"][0] > falls[-1] + t.low_cycles - T.LOW_OVERHEAD
        else:
            assert len(rises) >= 9 and ev["push"] == []
    # Line 1's delay shifts every edge by its delay count, and only by that.
    assert [b - a for a, b in zip(runs[0]["rise"], runs[1]["rise"])] == [t.delay_counts[1]] * len(runs[1]["rise"])


@pytest.mark.parametrize("latency", [2, 3, 4, 5, 6])
def test_count_mode_at_minimum_low_time_survives_input_latency(latency):
    t = T.plan(1_000_000_000, T.MIN_HIGH_CYCLES + T.MIN_LOW_CYCLES, T.MIN_HIGH_CYCLES, [0])
    ev = simulate(recorded_program(), t.fifo_words(0, 4), 200, "self", latency=latency)
    assert len(ev["rise"]) == 4 and len(ev["push"]) == 1
    rises = ev["rise"]
    assert [b - a for a, b in zip(rises, rises[1:])] == [t.period_cycles] * 3


def test_continuous_mode_stops_at_a_period_end_when_sync_drops():
    # The firmware's STOP stops at once; N = 0 in continuous mode also makes a
    # SYNC drop end the run cleanly at the end of the period under way.
    t = T.plan(1_000_000_000, 40, 13, [0])
    ev = simulate(recorded_program(), t.fifo_words(0), 400, "sync", sync_until=150)
    (push,) = ev["push"]
    assert len(ev["rise"]) == len(ev["fall"]) and ev["rise"][-1] < 150 + 2 < push
    assert push - ev["rise"][-1] <= t.period_cycles


# ---------------------------------------------------------------- the firmware's edge bookkeeping
# main.py's Run/execute/fire/collect_edges, lifted out of the source like the
# PIO program (main.py itself imports machine and rp2), with a fake Strober.

MAIN_SOURCE = PIO_SOURCE.parent / "main.py"


class FakeTime:
    def __init__(self):
        self.us = 0

    def ticks_us(self):
        return self.us % (1 << 30)

    def ticks_add(self, a, b):
        return (a + b) % (1 << 30)

    def ticks_diff(self, a, b):
        d = (a - b) % (1 << 30)
        return d - (1 << 30) if d >= 1 << 29 else d


class FakeStrober:
    def __init__(self, clock):
        self.clock, self.ring, self.hw_done, self.ref_delay_us = clock, [], False, 0
        self.fired_at = self.stopped = None

    def prepare(self, cfg, sys_hz):
        t = T.plan(sys_hz, cfg["period_ns"], cfg["pulse_ns"], cfg["delays_ns"])
        self.ref_delay_us = t.delay_us(t.reference_line(cfg["channel_mask"]))
        return t

    def fire(self):
        self.fired_at = self.clock.us

    def pop(self):
        return self.ring.pop(0) if self.ring else -1

    def done(self):
        return self.hw_done

    def stop(self):
        self.stopped = self.clock.us


def lifted_main(clock):
    tree = ast.parse(MAIN_SOURCE.read_text())
    keep = [n for n in tree.body if isinstance(n, (ast.FunctionDef, ast.ClassDef))
            and n.name in ("Run", "execute", "fire", "collect_edges")]
    ns = {"P": P, "C": C, "pio_timing": T, "time": clock,
          "machine": type("machine", (), {"freq": staticmethod(lambda: F125)})}
    exec(compile(ast.Module(body=keep, type_ignores=[]), str(MAIN_SOURCE), "exec"), ns)
    return ns


def started(mode=P.MODE_CONTINUOUS, count=0, delays=(0,), mask=1):
    clock = FakeTime()
    fw = lifted_main(clock)
    core = C.BoardCore(clock_hz=F125)
    strober = FakeStrober(clock)
    ext = C.WrapExtender(30)
    clock.us = 1000
    core.receive(P.make("CONFIGURE", 1, period_ns=1_000_000, pulse_ns=100_000, channel_mask=mask,
                        mode=mode, count=count, timecode=0, delays_ns=list(delays)), 1000)
    core.receive(P.make("START", 2, at_us=0), 1000)
    (cmd,) = core.take_commands()
    run = fw["execute"](cmd, core, strober)
    fw["fire"](run, strober, ext)
    core.take_output()
    return fw, clock, core, strober, ext, run


def strobes_sent(core):
    out = []
    for m in P.Decoder().feed(core.take_output()):
        if m.name == "STROBES":
            out.extend(P.strobe_list(m))
    return out


def test_edges_reach_the_core_and_lost_ones_are_overruns():
    fw, clock, core, strober, ext, run = started(delays=(40_000,), mask=1)
    assert strober.fired_at == 1000 and strober.ref_delay_us == 40
    # Edges (with interrupt latency) at 1 ms; the one at 4 ms lost its interrupt.
    strober.ring = [1000 + 40 + k * 1000 + lat for k, lat in ((0, 3), (1, 5), (2, 2), (4, 9), (5, 3))]
    clock.us = 7000
    fw["collect_edges"](run, core, strober, ext)
    assert core.overruns == 1 and core.seq == 6
    core.tick(10_000)
    assert strobes_sent(core) == [(0, 1003), (1, 2005), (2, 3002), (4, 5009), (5, 6003)]


def test_a_lost_first_edge_is_seen_against_the_start_time():
    fw, clock, core, strober, ext, run = started()
    strober.ring = [1000 + 1000 + 4, 1000 + 2000 + 4]
    fw["collect_edges"](run, core, strober, ext)
    assert core.overruns == 1 and core.seq == 3


def test_count_run_whose_last_edges_lost_their_interrupts_still_ends():
    fw, clock, core, strober, ext, run = started(mode=P.MODE_COUNT, count=5)
    strober.ring = [1002, 2003, 3001]
    fw["collect_edges"](run, core, strober, ext)
    assert core.state != P.STATE_IDLE and core.take_commands() == []
    strober.hw_done = True  # the state machine pushed: its 5 edges are made
    fw["collect_edges"](run, core, strober, ext)
    assert core.overruns == 2 and core.state == P.STATE_IDLE
    assert core.take_commands() == [("stop",)]
    assert [s for s, _ in strobes_sent(core)] == [0, 1, 2]


def test_timestamps_across_the_ticks_us_wrap():
    fw, clock, core, strober, ext, run = started()
    base = (1 << 30) - 1500  # the µs counter wraps between the 2nd and 3rd edge
    for us in range(1000, base, 1 << 27):  # the main loop reads the clock all the time
        ext.extend(us)
    run.last_us = ext.extend(base) - 1000
    strober.ring = [(base + k * 1000) % (1 << 30) for k in range(4)]
    fw["collect_edges"](run, core, strober, ext)
    core.tick(base + 10_000)
    assert [t for _, t in strobes_sent(core)] == [base + k * 1000 for k in range(4)]
    assert core.overruns == 0


def test_scheduled_start_fires_at_its_time_and_bad_timing_returns_to_idle():
    clock = FakeTime()
    fw = lifted_main(clock)
    strober = FakeStrober(clock)
    ext = C.WrapExtender(30)
    run = fw["Run"](T.plan(F125, 1_000_000, 100_000), 5000, 0)
    clock.us = 3500
    ticks = iter(range(3500, 10_000, 7))
    clock.ticks_us = lambda: next(ticks)  # time moves while fire() spins
    fw["fire"](run, strober, ext)
    assert run.fired
    assert 5000 <= run.last_us + run.period_us() <= 5000 + 2 * 7  # two clock reads late at most
    # A START the PIO cannot run (low phase under 8 cycles) leaves the core IDLE.
    core = C.BoardCore(clock_hz=F125)
    core.receive(P.make("CONFIGURE", 1, period_ns=1_000_000, pulse_ns=999_990, channel_mask=1,
                        mode=0, count=0, timecode=0, delays_ns=[]), 10)
    core.receive(P.make("START", 2, at_us=0), 20)
    (cmd,) = core.take_commands()
    assert fw["execute"](cmd, core, FakeStrober(clock)) is None
    assert core.state == P.STATE_IDLE
