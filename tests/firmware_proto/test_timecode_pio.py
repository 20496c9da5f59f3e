"""The timecode panel's PIO programs (firmware/leds.py) on a cycle-level model.

firmware/leds.py imports rp2, so its two programs are lifted out of the source (ast) and
recorded, then run on a small model of a PIO state machine: one cycle per instruction plus
its delay, stalls on wait and on an empty FIFO, side-set held through delays and stalls,
inputs (the reference strobe line, the read-back flag pin) seen through a 2-cycle
synchroniser. A 74HC595 chain model takes SER on SRCLK's rising edge and latches on RCLK's.
This checks the panel's timing against firmware_proto.timecode as written.
"""

import ast
from pathlib import Path

import pytest

from firmware_proto import timecode as TC

LEDS_SOURCE = Path(TC.__file__).resolve().parent / "firmware" / "leds.py"
M32 = 0xFFFFFFFF
SYNC = 2  # input synchroniser, cycles


class _Instr:
    def __init__(self, prog, op, args):
        self.op, self.args, self.side_value, self.delay = op, args, 0, 0
        prog["instrs"].append(self)

    def side(self, v):
        self.side_value = v
        return self

    def __getitem__(self, d):
        self.delay = d
        return self


def recorded(name):
    tree = ast.parse(LEDS_SOURCE.read_text())
    (fn,) = [n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name == name]
    fn.decorator_list = []
    prog = {"instrs": [], "labels": {}, "wrap_target": 0, "wrap": None}
    ns = {op: (lambda op: lambda *a: _Instr(prog, op, a))(op) for op in ("wait", "out", "mov", "jmp", "pull", "nop")}
    ns["label"] = lambda n: prog["labels"].__setitem__(n, len(prog["instrs"]))
    ns["wrap_target"] = lambda: prog.__setitem__("wrap_target", len(prog["instrs"]))
    ns["wrap"] = lambda: prog.__setitem__("wrap", len(prog["instrs"]) - 1)
    for n in ("pins", "pin", "x", "y", "isr", "osr", "null", "y_dec", "x_dec", "not_osre", "block"):
        ns[n] = n
    exec(compile(ast.Module(body=[fn], type_ignores=[]), str(LEDS_SOURCE), "exec"), ns)
    ns[name]()
    return prog


def ref_level(c, first_edge, period, pulse):
    """The reference strobe line at cycle c (edges at first_edge + k * period)."""
    if c < first_edge:
        return 0
    return int((c - first_edge) % period < pulse)


def run_sm(prog, cycles, words, *, ref, out_bits, shift_right, autopull, pull_thresh, isr=0, jmp_pin_bit=None):
    """Run a program; returns per-cycle (out pins value, side-set value) and words taken."""
    instrs, labels = prog["instrs"], prog["labels"]
    reg = {"x": 0, "y": 0, "isr": isr, "osr": 0}
    count = 32  # OSR empty
    fifo = iter(words)
    pins = 0
    side = 0
    taken = 0
    trace = []
    pc, wait_left = 0, 0
    for c in range(cycles):
        if wait_left:  # delay cycles of the last instruction
            wait_left -= 1
            trace.append((pins, side))
            continue
        ins = instrs[pc]
        side = ins.side_value
        nxt = prog["wrap_target"] if pc == prog["wrap"] else pc + 1
        stalled = False
        op, a = ins.op, ins.args
        if op == "wait":
            pol, src, idx = a
            assert (src, idx) == ("pin", 0)
            if ref(c - SYNC) != pol:
                stalled = True
        elif op == "pull":
            reg["osr"], count = next(fifo), 0
            taken += 1
        elif op == "out":
            dest, n = a
            if autopull and count >= pull_thresh:
                reg["osr"], count = next(fifo), 0
                taken += 1
            if shift_right:
                val = reg["osr"] & ((1 << n) - 1)
                reg["osr"] >>= n
            else:
                val = reg["osr"] >> (32 - n)
                reg["osr"] = (reg["osr"] << n) & M32
            count += n
            if dest == "pins":
                pins = val & ((1 << out_bits) - 1)
            else:
                reg[dest] = val
        elif op == "mov":
            reg[a[0]] = reg[a[1]]
        elif op == "jmp":
            cond, label = a
            if cond == "y_dec":
                take = reg["y"] != 0
                reg["y"] = (reg["y"] - 1) & M32
            elif cond == "pin":
                past = trace[c - SYNC][0] if c >= SYNC else 0
                take = bool(past >> jmp_pin_bit & 1)
            elif cond == "not_osre":
                take = count < pull_thresh
            else:
                raise AssertionError(cond)
            if take:
                nxt = labels[label]
        elif op != "nop":
            raise AssertionError(op)
        trace.append((pins, side))
        if not stalled:
            pc, wait_left = nxt, ins.delay
    return trace, taken


def cycles_of(period_ns, pulse_ns):
    return TC.ns_to_cycles(period_ns, TC.DEFAULT_SYS_HZ), TC.ns_to_cycles(pulse_ns, TC.DEFAULT_SYS_HZ)


def test_programs_fit_beside_the_strobe_program():
    # pio.strobe has 21 instructions; a PIO block holds 32.
    assert len(recorded("_phase_program")["instrs"]) + len(recorded("_code_program")["instrs"]) <= 11


@pytest.mark.parametrize("period_ns,pulse_ns", [(20000, 1000), (20000, 18000), (100003, 40000), (12500, 1000)])
def test_phase_steps_follow_the_layout(period_ns, pulse_ns):
    prog = recorded("_phase_program")
    P, H = cycles_of(period_ns, pulse_ns)
    assert pulse_ns < TC.phase_end_ns(period_ns)
    S = TC.phase_step_cycles(period_ns)
    first = 40
    periods = 3
    ref = lambda c: ref_level(c, first, P, H)  # noqa: E731
    words = [TC.phase_word(i % 256) for i in range(256 * (periods + 2))]
    trace, taken = run_sm(prog, first + periods * P, words, ref=ref, out_bits=9, shift_right=True,
                          autopull=True, pull_thresh=9, isr=TC.phase_delay_count(period_ns), jmp_pin_bit=8)
    shown = [t[0] & 0xFF for t in trace]
    assert all(v == 0 for v in shown[:first])
    # Step i of period k starts a fixed latency after edge k, i * S cycles on.
    lat = next(c for c in range(first, first + 2 * S + 10) if shown[c] == TC.phase_pattern(1)) - first - S
    changes = [c for c in range(1, len(shown)) if shown[c] != shown[c - 1]]
    for k in range(periods):
        edge = first + k * P
        for i in range(1, 256):
            c = edge + lat + i * S
            assert shown[c] == TC.phase_pattern(i) and shown[c - 1] == TC.phase_pattern(i - 1), (k, i)
        # The last step holds until the same latency after the next edge: step 0 (all off).
        if k < periods - 1:
            assert set(shown[edge + lat + 255 * S:edge + P + lat]) == {TC.phase_pattern(255)}
            assert shown[edge + P + lat] == TC.phase_pattern(0)
    assert 1 <= lat <= 4
    assert len(changes) >= periods * 255
    assert 256 * periods <= taken <= 256 * periods + 1  # exactly one word a step, none skipped


def test_code_latched_at_each_edge():
    prog = recorded("_code_program")
    period_ns, pulse_ns = 20000, 5000
    P, H = cycles_of(period_ns, pulse_ns)
    first = 600  # word 0 is shifted before the first edge
    periods = 5
    ref = lambda c: ref_level(c, first, P, H)  # noqa: E731
    words = [TC.code_word(k) << 16 for k in range(periods + 3)]
    trace, _ = run_sm(prog, first + periods * P, words, ref=ref, out_bits=1, shift_right=False,
                      autopull=False, pull_thresh=16)
    # 74HC595 chain: SER enters stage 0 on SRCLK's rise; RCLK's rise copies to the outputs.
    shift, latched, shown = 0, 0, []
    prev_side = 0
    for pins, side in trace:
        if side & 1 and not prev_side & 1:
            shift = ((shift << 1) | pins) & 0xFFFF
        if side & 2 and not prev_side & 2:
            latched = shift
        prev_side = side
        shown.append(latched)
    assert all(v == 0 for v in shown[:first])
    for k in range(periods):
        edge = first + k * P
        lat = next(c for c in range(edge, edge + 20) if shown[c] != shown[edge - 1]) - edge
        assert 1 <= lat <= 4
        assert shown[edge + lat] == TC.code_word(k)
        assert all(v == TC.code_word(k) for v in shown[edge + lat:edge + P])  # held to the next edge
    # SER is set up 8 cycles (64 ns) before each SRCLK rise, which is 8 cycles high.
    rises = [c for c in range(1, len(trace)) if trace[c][1] & 1 and not trace[c - 1][1] & 1]
    assert all(trace[c - 8][0] == trace[c][0] for c in rises)
    assert all(all(trace[c + d][1] & 1 for d in range(8)) for c in rises)


def test_pulse_past_phase_end_breaks_the_phase():
    """Why TimecodePanel.start refuses pulse_ns >= phase_end_ns: the phase SM would take the
    tail of the pulse for the next edge and restart mid-period."""
    prog = recorded("_phase_program")
    period_ns = 20000
    pulse_ns = TC.phase_end_ns(period_ns) + 400
    P, H = cycles_of(period_ns, pulse_ns)
    first, S = 40, TC.phase_step_cycles(period_ns)
    words = [TC.phase_word(i % 256) for i in range(256 * 6)]
    trace, _ = run_sm(prog, first + 2 * P, words, ref=lambda c: ref_level(c, first, P, H), out_bits=9,
                      shift_right=True, autopull=True, pull_thresh=9, isr=TC.phase_delay_count(period_ns),
                      jmp_pin_bit=8)
    shown = [t[0] & 0xFF for t in trace]
    edge = first + P
    assert any(shown[edge + 3 + i * S] != TC.phase_pattern(i) for i in range(1, 256))
