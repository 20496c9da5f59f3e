"""The firmware main loop (firmware/main.py) with fake hardware.

main.py imports machine and rp2, so its functions are lifted out of the source (ast) and run
with a fake clock, a fake Strober (pio.py) and a fake TimecodePanel (leds.py): edge
bookkeeping, the CONFIGURE validator, and when the LED timecode panel starts and stops.
"""

import ast
from pathlib import Path

import pytest

from firmware_proto import core as C
from firmware_proto import pio_timing as T
from firmware_proto import protocol as P
from firmware_proto import timecode as TC

MAIN_SOURCE = Path(T.__file__).resolve().parent / "firmware" / "main.py"
F125 = 125_000_000  # RP2040 default: 8 ns per cycle
BASE_PIN = 2  # main.STROBE_BASE_PIN


class FakeTime:
    def __init__(self):
        self.us = 0

    def ticks_us(self):
        return self.us % (1 << 30)

    def ticks_ms(self):
        return (self.us // 1000) % (1 << 30)

    def ticks_add(self, a, b):
        return (a + b) % (1 << 30)

    def ticks_diff(self, a, b):
        d = (a - b) % (1 << 30)
        return d - (1 << 30) if d >= 1 << 29 else d


class FakeStrober:
    channels = P.MAX_CHANNELS
    base_pin = BASE_PIN

    def __init__(self, clock, log=None):
        self.clock, self.ring, self.hw_done, self.ref_delay_us = clock, [], False, 0
        self.fired_at = self.stopped = None
        self.log = [] if log is None else log

    def prepare(self, cfg, sys_hz):
        self.log.append("prepare")
        t = T.plan(sys_hz, cfg["period_ns"], cfg["pulse_ns"], cfg["delays_ns"])
        self.ref_delay_us = t.delay_us(t.reference_line(cfg["channel_mask"]))
        return t

    def fire(self):
        self.log.append("fire")
        self.fired_at = self.clock.us

    def pop(self):
        return self.ring.pop(0) if self.ring else -1

    def done(self):
        return self.hw_done

    def stop(self):
        self.log.append("strober.stop")
        self.stopped = self.clock.us


class FakePanel:
    """leds.TimecodePanel's main-loop API; start() raises `fail` if set."""

    def __init__(self, log=None, fail=None):
        self.log = [] if log is None else log
        self.fail = fail
        self.running = False
        self.period_ns = 0
        self.seqs = []
        self.polls = 0

    def start(self, period_ns, ref_pin, state_machines, pulse_ns=0):
        self.log.append(("panel.start", period_ns, ref_pin, tuple(state_machines), pulse_ns))
        if self.fail is not None:
            raise self.fail
        self.period_ns = period_ns
        self.running = True

    def on_strobe(self, seq):
        self.seqs.append(seq)
        return True

    def stop(self, defer_us=0):
        self.log.append(("panel.stop", defer_us))
        if defer_us <= 0:
            self.running = False

    def poll(self):
        self.polls += 1


class FakeMachine:
    hz = F125

    @classmethod
    def freq(cls):
        return cls.hz

    @staticmethod
    def unique_id():
        return b"\x01\x02"

    class Pin:
        OUT = 1

        def __init__(self, *args):
            raise ValueError("no LED pin on this fake")


class FakeRp2:
    DMA = object  # MicroPython >= 1.22


def lifted_main(clock, machine=FakeMachine, rp2=FakeRp2):
    """main.py without its imports, main() and the call to it."""
    tree = ast.parse(MAIN_SOURCE.read_text())
    keep = [n for n in tree.body if isinstance(n, ast.Assign) and isinstance(n.value, ast.Constant)
            or isinstance(n, (ast.FunctionDef, ast.ClassDef)) and n.name != "main"]
    ns = {"P": P, "C": C, "pio_timing": T, "TC": TC, "time": clock, "machine": machine,
          "rp2": rp2, "binascii": __import__("binascii"),
          "sys": __import__("sys")}
    exec(compile(ast.Module(body=keep, type_ignores=[]), str(MAIN_SOURCE), "exec"), ns)
    return ns


def configure(core, now, period_ns=1_000_000, pulse_ns=100_000, mask=1, mode=P.MODE_CONTINUOUS,
              count=0, timecode=0, delays=()):
    core.receive(P.make("CONFIGURE", 1, period_ns=period_ns, pulse_ns=pulse_ns, channel_mask=mask,
                        mode=mode, count=count, timecode=timecode, delays_ns=list(delays)), now)


def started(mode=P.MODE_CONTINUOUS, count=0, delays=(0,), mask=1, timecode=0, panel=None, **kw):
    clock = FakeTime()
    fw = lifted_main(clock)
    core = C.BoardCore(clock_hz=F125)
    log = []
    strober = FakeStrober(clock, log)
    panel = FakePanel(log) if panel is None else panel
    panel.log = log
    ext = C.WrapExtender(30)
    clock.us = 1000
    configure(core, 1000, mask=mask, mode=mode, count=count, timecode=timecode, delays=delays, **kw)
    core.receive(P.make("START", 2, at_us=0), 1000)
    (cmd,) = core.take_commands()
    run = fw["execute"](cmd, core, strober, panel)
    fw["fire"](run, strober, ext)
    core.take_output()
    return fw, clock, core, strober, ext, run, panel


def strobes_sent(core):
    out = []
    for m in P.Decoder().feed(core.take_output()):
        if m.name == "STROBES":
            out.extend(P.strobe_list(m))
    return out


# ---------------------------------------------------------------- edge bookkeeping


def test_edges_reach_the_core_and_lost_ones_are_overruns():
    fw, clock, core, strober, ext, run, panel = started(delays=(40_000,), mask=1)
    assert strober.fired_at == 1000 and strober.ref_delay_us == 40
    # Edges (with interrupt latency) at 1 ms; the one at 4 ms lost its interrupt.
    strober.ring = [1000 + 40 + k * 1000 + lat for k, lat in ((0, 3), (1, 5), (2, 2), (4, 9), (5, 3))]
    clock.us = 7000
    fw["collect_edges"](run, core, strober, ext, panel)
    assert core.overruns == 1 and core.seq == 6
    core.tick(10_000)
    assert strobes_sent(core) == [(0, 1003), (1, 2005), (2, 3002), (4, 5009), (5, 6003)]
    assert panel.seqs == []  # timecode 0: the panel is not told


def test_a_lost_first_edge_is_seen_against_the_start_time():
    fw, clock, core, strober, ext, run, panel = started()
    strober.ring = [1000 + 1000 + 4, 1000 + 2000 + 4]
    fw["collect_edges"](run, core, strober, ext, panel)
    assert core.overruns == 1 and core.seq == 3


def test_count_run_whose_last_edges_lost_their_interrupts_still_ends():
    fw, clock, core, strober, ext, run, panel = started(mode=P.MODE_COUNT, count=5)
    strober.ring = [1002, 2003, 3001]
    fw["collect_edges"](run, core, strober, ext, panel)
    assert core.state != P.STATE_IDLE and core.take_commands() == []
    strober.hw_done = True  # the state machine pushed: its 5 edges are made
    fw["collect_edges"](run, core, strober, ext, panel)
    assert core.overruns == 2 and core.state == P.STATE_IDLE
    assert core.take_commands() == [("stop", "count")]
    assert [s for s, _ in strobes_sent(core)] == [0, 1, 2]


def test_timestamps_across_the_ticks_us_wrap():
    fw, clock, core, strober, ext, run, panel = started()
    base = (1 << 30) - 1500  # the µs counter wraps between the 2nd and 3rd edge
    for us in range(1000, base, 1 << 27):  # the main loop reads the clock all the time
        ext.extend(us)
    run.last_us = ext.extend(base) - 1000
    strober.ring = [(base + k * 1000) % (1 << 30) for k in range(4)]
    fw["collect_edges"](run, core, strober, ext, panel)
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
    # A START the PIO cannot run (low phase under 8 cycles) leaves the core IDLE, no panel.
    core = C.BoardCore(clock_hz=F125)
    configure(core, 10, pulse_ns=999_990, timecode=1)
    core.receive(P.make("START", 2, at_us=0), 20)
    (cmd,) = core.take_commands()
    panel = FakePanel()
    assert fw["execute"](cmd, core, FakeStrober(clock), panel) is None
    assert core.state == P.STATE_IDLE
    assert [e for e in panel.log if e[0] == "panel.start"] == []


# ---------------------------------------------------------------- CONFIGURE validator


def check(cfg_overrides=(), hz=F125):
    machine = type("machine", (FakeMachine,), {"hz": hz})
    fw = lifted_main(FakeTime(), machine)
    cfg = {"period_ns": 1_000_000, "pulse_ns": 100_000, "channel_mask": 1, "mode": 0, "count": 0,
           "timecode": 1, "delays_ns": [0] * 8}
    cfg.update(cfg_overrides)
    return fw["check"](cfg, 8)


def test_check_accepts_timecode_with_six_channels_and_refuses_seven():
    assert check({"channel_mask": 0x3F}) is None
    assert check({"channel_mask": 0xFC}) is None
    assert check({"channel_mask": 0xFF, "timecode": 0}) is None  # no panel: all 8 lines
    for mask in (0x7F, 0xFE, 0xFF, 0xBF):
        why = check({"channel_mask": mask})
        assert "two disabled channels" in why and "at most 6" in why, why
        assert "not %d" % bin(mask).count("1") in why


def test_check_refuses_a_timecode_other_than_0_or_1():
    assert "timecode 2 is neither off (0) nor on (1)" == check({"timecode": 2})
    assert "timecode 255" in check({"timecode": 255})


def test_check_refuses_a_pulse_the_panel_cannot_follow():
    for period in (20_000, 1_000_000, 33_333_333):
        end = TC.phase_end_ns(period, F125)
        assert end < period
        assert check({"period_ns": period, "pulse_ns": end - 1}) is None
        why = check({"period_ns": period, "pulse_ns": end})
        assert "pulse %d ns" % end in why and "%d ns after each edge" % end in why, why
        assert check({"period_ns": period, "pulse_ns": end, "timecode": 0}) is None


def test_check_refuses_a_period_too_short_for_the_phase_steps():
    # The core's 20 µs minimum is above the panel's 12.4 µs at 125 MHz; at 48 MHz it is not.
    hz = 48_000_000
    with pytest.raises(ValueError):
        TC.phase_delay_count(20_000, hz)
    why = check({"period_ns": 20_000, "pulse_ns": 1_000}, hz=hz)
    assert "timecode panel needs at least" in why, why
    assert check({"period_ns": 20_000, "pulse_ns": 1_000, "timecode": 0}, hz=hz) is None
    assert check({"period_ns": 40_000, "pulse_ns": 1_000}, hz=hz) is None


def test_check_keeps_refusing_what_the_strobe_pio_cannot_run():
    assert "low cycles" in check({"pulse_ns": 999_990, "timecode": 0})


def test_check_reasons_reach_the_host_as_nack():
    fw = lifted_main(FakeTime())
    core = C.BoardCore(clock_hz=F125, validate=lambda cfg: fw["check"](cfg, 8))
    configure(core, 10, mask=0x7F, timecode=1)
    configure(core, 20, mask=0x3F, timecode=1)
    nack, ack = P.Decoder().feed(core.take_output())
    assert nack.name == "NACK" and nack.code == P.ERR_BAD_VALUE and b"at most 6" in nack.reason
    assert ack.name == "ACK" and core.config["timecode"] == 1


# ---------------------------------------------------------------- the timecode panel


@pytest.mark.parametrize("mask, delays, ref, sms", [
    (0x01, (0,), 0, (6, 7)),
    (0x3F, (0,), 0, (6, 7)),
    (0x0E, (0, 50_000, 10_000, 30_000), 2, (6, 7)),
    (0xBD, (), 0, (1, 6)),
    (0xFC, (), 2, (0, 1)),
])
def test_start_arms_the_panel_on_the_reference_line_before_firing(mask, delays, ref, sms):
    fw, clock, core, strober, ext, run, panel = started(mask=mask, delays=delays, timecode=1,
                                                        pulse_ns=100_000)
    assert strober.log == ["prepare", ("panel.start", 1_000_000, BASE_PIN + ref, sms, 100_000), "fire"]
    assert run is not None and panel.running


def test_start_without_timecode_leaves_the_panel_off():
    fw, clock, core, strober, ext, run, panel = started(mask=0xFF, timecode=0)
    assert strober.log == ["prepare", "fire"]


@pytest.mark.parametrize("exc", [OSError(12, "ENOMEM"), ValueError("no room"), MemoryError()])
def test_a_panel_that_cannot_start_leaves_the_strobes_running(exc):
    fw, clock, core, strober, ext, run, panel = started(mask=0x03, timecode=1, panel=FakePanel(fail=exc))
    start = ("panel.start", 1_000_000, BASE_PIN, (6, 7), 100_000)
    assert strober.log == ["prepare", start, ("panel.stop", 0), "fire"]
    assert run is not None and run.fired and core.state == P.STATE_ARMED
    strober.ring = [1003, 2004]
    fw["collect_edges"](run, core, strober, ext, panel)
    assert core.seq == 2 and core.overruns == 0 and panel.seqs == []  # not running: not told


def test_the_panel_is_told_every_strobe_seq_overruns_included():
    fw, clock, core, strober, ext, run, panel = started(timecode=1)
    strober.ring = [1003, 2004, 4002, 5001]  # the edge at 3 ms lost its interrupt
    fw["collect_edges"](run, core, strober, ext, panel)
    assert core.overruns == 1 and panel.seqs == [0, 1, 3, 4]


def test_stop_defers_the_panel_by_a_period_and_reset_blanks_it_now():
    fw, clock, core, strober, ext, run, panel = started(timecode=1)
    assert fw["execute"](("stop",), core, strober, panel) is None
    assert strober.log[-2:] == ["strober.stop", ("panel.stop", 1_000_000 // 1000 + 100)]
    assert fw["execute"](("reset",), core, strober, panel) is None
    assert strober.log[-2:] == ["strober.stop", ("panel.stop", 0)]


def test_a_new_start_first_releases_the_panel_of_the_last_run():
    fw, clock, core, strober, ext, run, panel = started(mask=0x3F, timecode=1)
    core.receive(P.make("STOP", 3), 1500)
    (cmd,) = core.take_commands()
    assert fw["execute"](cmd, core, strober, panel) is None
    assert panel.running  # its stop is deferred: it still holds state machines 6 and 7
    configure(core, 2000, mask=0xFF, timecode=0)
    core.receive(P.make("START", 4, at_us=0), 2000)
    (cmd,) = core.take_commands()
    del strober.log[:]
    assert fw["execute"](cmd, core, strober, panel) is not None
    assert strober.log == [("panel.stop", 0), "prepare"] and not panel.running


def test_count_run_end_defers_the_panel_stop():
    fw, clock, core, strober, ext, run, panel = started(mode=P.MODE_COUNT, count=2, timecode=1,
                                                        period_ns=4_166_667, pulse_ns=1_000_000)
    strober.ring = [1000 + 3, 1000 + 4167 + 3]
    fw["collect_edges"](run, core, strober, ext, panel)
    (cmd,) = core.take_commands()
    assert cmd == ("stop", "count") and core.overruns == 0 and panel.seqs == [0, 1]
    assert fw["execute"](cmd, core, strober, panel, run, 5200) is run  # the last pulse is high
    assert fw["finish"](run, strober, panel, 5300) is run and strober.stopped is None
    strober.hw_done = True  # every state machine pushed: its last pulse and low phase are over
    assert fw["finish"](run, strober, panel, 9300) is None
    assert strober.log[-2:] == ["strober.stop", ("panel.stop", 4_166_667 // 1000 + 100)]


def test_a_count_run_that_never_reports_done_is_stopped_two_periods_on():
    fw, clock, core, strober, ext, run, panel = started(mode=P.MODE_COUNT, count=1, pulse_ns=500_000)
    strober.ring = [1003]
    fw["collect_edges"](run, core, strober, ext, panel)
    (cmd,) = core.take_commands()
    assert fw["execute"](cmd, core, strober, panel, run, 1010) is run
    assert fw["finish"](run, strober, panel, 1010 + 2999) is run
    assert fw["finish"](run, strober, panel, 1010 + 3000) is None and strober.stopped is not None


def test_a_host_stop_or_reset_stops_the_lines_at_once():
    for msg in (P.make("STOP", 3), P.make("RESET", 3)):
        fw, clock, core, strober, ext, run, panel = started(mode=P.MODE_COUNT, count=5)
        core.receive(msg, 1500)
        (cmd,) = core.take_commands()
        assert fw["execute"](cmd, core, strober, panel, run, 1500) is None
        assert "strober.stop" in strober.log


# ---------------------------------------------------------------- serve(): the loop itself


class FakeLink:
    """Runs one scripted step per main-loop iteration (at link.read); then time goes on."""

    def __init__(self, clock, steps):
        self.clock, self.steps = clock, list(steps)
        self.out = bytearray()
        self.reads = 0

    def read(self):
        self.reads += 1
        if self.steps:
            return self.steps.pop(0)()
        self.clock.us += 100_000
        return b""

    def backlog(self):
        return 0

    def write(self, data):
        self.out.extend(data)

    def flush(self):
        pass


def _serve_script(steps_of):
    """serve() on a scripted link: steps_of(at) -> the steps, at(us, data, edges) one of them
    (at time us the host sends data and the strobe ring holds edges more). BOOTSEL, polled
    while idle, ends serve() once the script is done."""
    clock = FakeTime()
    log = []
    strober, panel = FakeStrober(clock, log), FakePanel(log)

    def at(us, data=b"", edges=()):
        def step():
            clock.us = us
            strober.ring.extend(edges)
            return data
        return step

    link = FakeLink(clock, steps_of(at))
    rp2 = type("rp2", (FakeRp2,), {"bootsel_button": staticmethod(lambda: not link.steps)})
    fw = lifted_main(clock, rp2=rp2)
    read = link.read

    def bounded_read():
        assert link.reads < 1000, "serve() never went idle"
        return read()

    link.read = bounded_read
    fw["serve"](link, strober, panel)
    return clock, log, P.Decoder().feed(bytes(link.out)), panel, link


def test_serve_runs_a_timecode_run_and_polls_the_panel_every_iteration():
    # Line 1 has the smallest delay: the panel follows GP3. START fires at once, at 5 s.
    cfg = P.make("CONFIGURE", 1, period_ns=1_000_000, pulse_ns=100_000, channel_mask=0x07, mode=0,
                 count=0, timecode=1, delays_ns=[20_000, 0, 10_000])
    t0 = 5_000_000
    clock, log, msgs, panel, link = _serve_script(lambda at: [
        at(t0, cfg + P.make("START", 2, at_us=0)), at(t0 + 500), at(t0 + 1000, edges=[t0 + 3]),
        at(t0 + 1500, edges=[t0 + 1004]), at(t0 + 2000, P.make("STOP", 3)), at(t0 + 2500)])
    start = ("panel.start", 1_000_000, BASE_PIN + 1, (6, 7), 100_000)
    # STOP: halt() stops the lines and takes their last edges, then the core's "stop" command.
    assert log == ["prepare", start, "fire", "strober.stop", "strober.stop", ("panel.stop", 1100)]
    assert panel.seqs == [0, 1] and panel.polls == link.reads
    names = [m.name for m in msgs]
    assert names[:3] == ["INFO", "ACK", "ACK"] and "STROBES" in names and names[-1] == "ACK"


CFG_1KHZ = P.make("CONFIGURE", 1, period_ns=1_000_000, pulse_ns=100_000, channel_mask=1, mode=0, count=0,
                  timecode=0, delays_ns=[])


def test_serve_reports_the_edges_made_up_to_a_stop_before_its_ack():
    """An edge made after the loop last took the ring but before STOP stopped the lines exposed
    the cameras: it is reported, before STOP's ACK."""
    t0 = 5_000_000
    clock, log, msgs, _, _ = _serve_script(lambda at: [
        at(t0, CFG_1KHZ + P.make("START", 2, at_us=0)), at(t0 + 1500, edges=[t0, t0 + 1000]),
        at(t0 + 2100, P.make("STOP", 3), edges=[t0 + 2000])])
    stop_ack = next(i for i, m in enumerate(msgs) if m.name == "ACK" and m.req == 3)
    seqs = [s for m in msgs[:stop_ack] if m.name == "STROBES" for s, _ in P.strobe_list(m)]
    assert seqs == [0, 1, 2]
    assert not any(m.name == "STROBES" for m in msgs[stop_ack:])


def test_serve_stops_a_run_whose_host_went_silent_after_the_watchdog_timeout():
    t0 = 5_000_000
    clock, log, msgs, _, _ = _serve_script(lambda at: [
        at(t0, CFG_1KHZ + P.make("START", 2, at_us=0)), at(t0 + 1500, edges=[t0, t0 + 1000])])
    assert log == ["prepare", "fire", "strober.stop", "strober.stop", ("panel.stop", 100)]
    # The loop steps 100 ms a pass once the script is done: the lines stop on the first pass
    # at or after the timeout (START, at t0, was the host's last message), and serve() ends there.
    assert t0 + C.WATCHDOG_US <= clock.us < t0 + C.WATCHDOG_US + 100_000
    assert [s for m in msgs if m.name == "STROBES" for s, _ in P.strobe_list(m)] == [0, 1]
