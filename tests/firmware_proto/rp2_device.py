"""A simulated RP2040 under MicroPython that runs the firmware's own files on CPython.

main.py, pio.py, leds.py and transport.py are executed unchanged from firmware_proto/firmware,
with the MicroPython modules they import (machine, micropython, rp2, time, sys, select,
uctypes) replaced by the models below; firmware_proto's portable modules are the real ones.
What is modelled is what the firmware depends on, as MicroPython's rp2 port does it:

- USB CDC receive (shared/tinyusb/mp_usbd_cdc.c, tud_cdc_rx_cb): a byte equal to the
  interrupt character empties the receive ring and schedules KeyboardInterrupt, which the VM
  raises at its next check (here: the next call into any model). pyexec sets the character
  to 3 before it runs main.py (shared/runtime/pyexec.c), and USB is up by then
  (ports/rp2/main.c starts it after boot.py).
- USB CDC transmit (mp_usbd_cdc_tx_strn): a 256-byte FIFO (CFG_TUD_CDC_TX_BUFSIZE at full
  speed); POLLOUT is set while at least one byte is free; while the host holds the port open a
  write waits for room 1 ms at a time and gives up after MICROPY_HW_USB_CDC_TX_TIMEOUT (500 ms)
  without progress, returning what it wrote. Hard IRQs keep running meanwhile.
- StateMachine.exec(str) assembles its text with rp2.asm_pio_encode (ports/rp2/rp2_pio.c),
  which runs Python's exec() on it: counted in ``encodes``.
- time: one simulated µs clock; every call into a model costs CALL_US.

Strobe edges: while SYNC is high, an edge comes every ``edge_period_us`` (the run's period as
the test configures it): every active line rises, and a DMA channel paced by a state
machine's RX DREQ (pio.strobe pushes at each edge) has its CHAIN_TO channel copy the µs timer
(TIMERAWL) to that channel's write address, which advances and wraps in its ring, as the
RP2040's DMA does. The count run's state machines set their IRQ flag (read through
machine.mem32, PIO IRQ register) a period after their last edge, as pio.strobe does after the
last low phase; each line's level is logged so a test can see a pulse cut short.
"""

import binascii
import builtins
import importlib
import traceback
from pathlib import Path

import firmware_proto

FIRMWARE = Path(firmware_proto.__file__).resolve().parent / "firmware"
CALL_US = 5  # one call into the runtime
COMPILE_US = 150_000  # importing (compiling) one firmware module on the board
TX_FIFO = 256  # CFG_TUD_CDC_TX_BUFSIZE (shared/tinyusb/tusb_config.h, full speed)
RX_RING = 512
TX_TIMEOUT_MS = 500  # MICROPY_HW_USB_CDC_TX_TIMEOUT (ports/rp2/mphalport.h)
SYNC_GPIO = 10  # main.SYNC_PIN: the state machines leave their wait when the CPU raises it
USB_BYTES_PER_MS = 1000  # what a reading host takes per USB frame (far above our rates)
TIMERAWL = 0x40054028
PIO_IRQ = (0x50200030, 0x50300030)
PIO_RX_DREQS = (4, 5, 6, 7, 12, 13, 14, 15)


class Halt(BaseException):
    """The simulation ran out of time (not an Exception: the firmware must not catch it)."""


class Rp2Device:
    """One board: clock, USB CDC link to a scripted host, pins, state machines, DMA."""

    def __init__(self, *, limit_us=5_000_000, has_dma=True, repl_jumper=False, pico_w=False,
                 version=(1, 29, 0)):
        self.us = 0
        self.limit_us = limit_us
        self.int_char = -1  # pyexec sets 3 once main.py is compiled, just before running it
        self.kbd_pending = False
        self.kbd_raised = 0
        self.rx = bytearray()
        self.tx = bytearray()
        self.host_rx = bytearray()  # what reached the host
        self.host_open = True  # DTR: tud_cdc_connected()
        self.host_reading = True
        self.sends = []  # (t_us, bytes) still to come from the host
        self.log = []  # (t_us, event, ...)
        self.levels = {}  # gpio -> [(t_us, level)]
        self.led_writes = 0
        self.encodes = 0
        self.has_dma = has_dma
        self.version = version
        self.repl_jumper = repl_jumper
        self.pico_w = pico_w
        self.sms = {}
        self.sync_high_at = None
        self.edge_period_us = 1000
        self.next_edge = None
        self.edges_fired = 0
        self.count = 0  # count-mode edges the running state machines make (0: continuous)
        self.in_irq = False
        self.bootsel = lambda dev: False
        self.files = {}
        self.modules = {}
        self.dmas = []  # every rp2.DMA made
        self.stamps = 0  # edges the timestamp DMA wrote

    # ------------------------------------------------------------ the host side

    def host_send(self, t_us, data):
        self.sends.append((t_us, bytes(data)))
        self.sends.sort(key=lambda s: s[0])

    # ------------------------------------------------------------ time and USB

    def step(self, us=CALL_US):
        """Time passes by us: host bytes arrive, the host reads, edges fire; then the VM's
        pending-exception check."""
        self.advance(us)
        self.check()

    def advance(self, us):
        end = self.us + us
        while True:
            nxt = min([end] + [t for t, _ in self.sends[:1]] + ([self.next_edge] if self.next_edge else []))
            self.us = max(self.us, nxt)
            while self.sends and self.sends[0][0] <= self.us:
                self._cdc_rx(self.sends.pop(0)[1])
            if self.next_edge is not None and self.next_edge <= self.us:
                self._edge()
            self.lines_update()
            if self.us >= end:
                break
        if self.host_reading and self.tx:
            n = min(len(self.tx), USB_BYTES_PER_MS * max(us, 1) // 1000 or 1)
            self.host_rx += self.tx[:n]
            del self.tx[:n]
        if self.us > self.limit_us:
            raise Halt("simulated time ran out at %d us" % self.us)

    def check(self):
        if self.kbd_pending and not self.in_irq:
            self.kbd_pending = False
            self.kbd_raised += 1
            self.log.append((self.us, "KeyboardInterrupt"))
            raise KeyboardInterrupt

    def _cdc_rx(self, data):
        for b in data:
            if b == self.int_char:
                del self.rx[:]  # stdin_ringbuf.iget = iput = 0
                self.kbd_pending = True  # mp_sched_keyboard_interrupt()
            elif len(self.rx) < RX_RING:
                self.rx.append(b)

    def tx_write(self, data):
        """mp_usbd_cdc_tx_strn: bytes written (all, part after a timeout)."""
        data = bytes(data)
        if not self.host_open:
            self.tx += data
            del self.tx[:-TX_FIFO]
            return len(data)
        i, last = 0, self.us
        while i < len(data):
            n = min(len(data) - i, TX_FIFO - len(self.tx))
            self.tx += data[i:i + n]
            i += n
            if i < len(data):
                if n:
                    last = self.us
                elif self.us - last >= TX_TIMEOUT_MS * 1000:
                    self.log.append((self.us, "tx timeout"))
                    break
                self.advance(1000)  # mp_event_wait_ms(1): IRQs run, the host may read
        return i

    # ------------------------------------------------------------ pins and state machines

    def set_level(self, gpio, level):
        if isinstance(gpio, int):
            seq = self.levels.setdefault(gpio, [])
            if not seq or seq[-1][1] != level:
                seq.append((self.us, level))

    def level(self, gpio):
        seq = self.levels.get(gpio)
        return seq[-1][1] if seq else None

    def sync(self, level):
        if level and self.sync_high_at is None:
            self.sync_high_at = self.us
            self.edges_fired = 0
            self.next_edge = self.us + 1
        elif not level:
            self.sync_high_at = None
            self.next_edge = None

    def _edge(self):
        """The reference line rises: every active line pulses, the reference SM's IRQ runs."""
        k = self.edges_fired
        self.edges_fired += 1
        pulse_us = self.pulse_us
        self.lines_update()  # the last pulse fell first, though both come at this step
        for sm in self.sms.values():
            if sm.active_ and sm.pin is not None:
                self.set_level(sm.pin, 1)
                sm.pulse_end = self.us + pulse_us
        for dma in self.dmas:
            if dma.enabled and dma.ctrl.get("treq_sel") in PIO_RX_DREQS:
                chained = [d for d in self.dmas if d.enabled and d.channel == dma.ctrl.get("chain_to")]
                for d in chained:
                    d.transfer(self.us % (1 << 32))
                    self.stamps += 1
        if self.count and self.edges_fired >= self.count:
            self.next_edge = None
            for sm in self.sms.values():
                if sm.active_:
                    sm.done_at = self.us + self.edge_period_us
        else:
            self.next_edge = self.us + self.edge_period_us
        del k

    def lines_update(self):
        """Pulses that ended fall; a line driven low while high is logged as cut."""
        for sm in self.sms.values():
            if sm.pin is not None and sm.pulse_end is not None and self.us >= sm.pulse_end:
                self.levels.setdefault(sm.pin, []).append((sm.pulse_end, 0))
                self.levels[sm.pin].sort()
                sm.pulse_end = None

    pulse_us = 100

    # ------------------------------------------------------------ running the firmware

    def boot(self):
        """Run main.py as pyexec_file does after reset; returns when main() returns.

        A KeyboardInterrupt out of main.py is the board at the REPL: an AssertionError here."""
        self.step(COMPILE_US)  # main.py is compiled first, with the interrupt character off
        self.int_char = 3
        try:
            return self.load("main", as_main=True)
        except KeyboardInterrupt:
            raise AssertionError("KeyboardInterrupt escaped main.py at %d us: the board is at the "
                                 "REPL and the host's bytes go there" % self.us) from None

    def load(self, name, as_main=False):
        if name in self.modules:
            return self.modules[name]
        if not as_main:
            self.log.append((self.us, "import", name))
            self.step(COMPILE_US)
        path = FIRMWARE / (name + ".py")
        mod = type(builtins)(name)
        self.modules[name] = mod
        mod.__dict__["__builtins__"] = self._builtins()
        mod.__dict__["__name__"] = "__main__" if as_main else name
        exec(compile(path.read_text(), str(path), "exec"), mod.__dict__)
        return mod

    def _builtins(self):
        b = dict(vars(builtins))
        fakes = fake_modules(self)
        real_import = builtins.__import__

        def imp(name, globals=None, locals=None, fromlist=(), level=0):
            if name in fakes:
                return fakes[name]
            if name in ("pio", "leds", "transport"):
                return self.load(name)
            if name.startswith("firmware_proto"):
                self.log.append((self.us, "import", name))
                self.step(COMPILE_US)
            return real_import(name, globals, locals, fromlist, level)

        def open_(path, mode="r"):
            return _File(self.files, path)

        b["__import__"] = imp
        b["open"] = open_
        return b

    def events(self, kind):
        return [e for e in self.log if e[1] == kind]


class _File:
    def __init__(self, files, path):
        self.files, self.path = files, path
        files[path] = ""

    def write(self, s):
        self.files[self.path] += s

    def __enter__(self):
        return self

    def __exit__(self, *a):
        return False


def fake_modules(dev):
    """The MicroPython modules the firmware imports, over one Rp2Device."""
    M = type(builtins)

    # ---- micropython
    mp = M("micropython")

    def kbd_intr(c):
        dev.advance(CALL_US)  # bytes that came before the call see the old character
        dev.int_char = c
        dev.log.append((dev.us, "kbd_intr", c))
        dev.check()

    mp.kbd_intr = kbd_intr
    mp.alloc_emergency_exception_buf = lambda n: dev.step()
    mp.const = lambda x: x

    # ---- time
    tm = M("time")

    def ticks_us():
        if not dev.in_irq:
            dev.step()
        return dev.us % (1 << 30)

    def sleep_ms(ms):
        dev.log.append((dev.us, "sleep_ms", ms))
        for _ in range(ms):
            dev.step(1000)

    def sleep_us(us):
        dev.step(us)

    def ticks_diff(a, b):
        d = (a - b) % (1 << 30)
        return d - (1 << 30) if d >= 1 << 29 else d

    tm.ticks_us = ticks_us
    def ticks_ms():
        dev.step()
        return dev.us // 1000 % (1 << 30)

    tm.ticks_ms = ticks_ms
    tm.ticks_add = lambda a, b: (a + b) % (1 << 30)
    tm.ticks_diff = ticks_diff
    tm.sleep_ms = sleep_ms
    tm.sleep_us = sleep_us

    # ---- machine
    ma = M("machine")

    class Pin:
        IN, OUT, OPEN_DRAIN, ALT = 0, 1, 2, 3
        PULL_UP, PULL_DOWN = 1, 2

        def __init__(self, id, mode=-1, pull=-1, *, value=None):
            self.id = id
            dev.step()
            self.init(mode, pull, value=value)

        def init(self, mode=-1, pull=-1, *, value=None):
            dev.step()
            if mode != -1:
                self.mode = mode
                dev.log.append((dev.us, "pin", self.id, mode, value))
            if value is not None:
                self._write(value)

        def _write(self, v):
            if self.id == "LED":
                dev.led_writes += 1
                if dev.pico_w:
                    dev.step(20)  # through the radio chip's SPI
            dev.set_level(self.id, 1 if v else 0)
            if self.id == SYNC_GPIO:
                dev.sync(v)

        def value(self, v=None):
            dev.step()
            if v is None:
                if self.id == 28:
                    return 0 if dev.repl_jumper else 1
                return dev.level(self.id) or 0
            self._write(v)

    ma.Pin = Pin
    ma.freq = lambda: 125_000_000
    ma.unique_id = lambda: b"\xe6\x61\x38\x52\x83\x2c\x4b\x29"
    class Mem32(dict):
        """RAM as words; the PIO IRQ registers read the count run's done flags."""

        def __getitem__(self, addr):
            dev.step()
            if addr in PIO_IRQ:
                block = PIO_IRQ.index(addr)
                return sum(1 << (sm.id % 4) for sm in dev.sms.values()
                           if sm.id // 4 == block and sm.done_at is not None and dev.us >= sm.done_at)
            return self.get(addr, 0)

    ma.mem32 = Mem32()

    # ---- rp2
    r = M("rp2")

    class PIO:
        OUT_LOW, OUT_HIGH, IN_LOW, IN_HIGH = 0, 1, 2, 3
        SHIFT_LEFT, SHIFT_RIGHT = 0, 1
        JOIN_NONE, JOIN_TX, JOIN_RX = 0, 1, 2

    def asm_pio(**kw):
        return lambda fn: ("program", fn.__name__)

    def asm_pio_encode(instr, sideset_count, sideset_opt=False):
        dev.encodes += 1
        dev.log.append((dev.us, "encode", instr))
        dev.step(500)  # exec() of the text
        return hash(instr) & 0xFFFF

    class StateMachine:
        def __new__(cls, id, *args, **kw):
            sm = dev.sms.get(id)
            if sm is None:
                sm = object.__new__(cls)
                sm.id, sm.active_, sm.handler, sm.pin, sm.words = id, False, None, None, []
                sm.pulse_end = sm.done_at = None
                dev.sms[id] = sm
            return sm

        def __init__(self, id, prog=None, **kw):
            if prog is not None:
                self.init(prog, **kw)

        def init(self, prog, freq=-1, *, set_base=None, jmp_pin=None, **kw):
            dev.step()
            self.pin = set_base.id if set_base is not None else None
            self.words = []
            self.done_at = None

        def exec(self, instr):
            if not isinstance(instr, int):
                instr = asm_pio_encode(instr, 0)
            dev.step()
            if self.pin is not None and dev.level(self.pin) == 1 and not self.active_:
                dev.set_level(self.pin, 0)  # set(pins, 0) forced
                dev.log.append((dev.us, "forced low", self.pin, self.pulse_end))
                self.pulse_end = None

        def put(self, w):
            dev.step()
            self.words.append(w)
            if len(self.words) == 3:
                dev.count = w + 1 if w else 0  # N: strobes - 1 in count mode

        def active(self, v=None):
            dev.step()
            if v is not None:
                self.active_ = bool(v)
            return self.active_


    r.PIO = PIO
    r.asm_pio = asm_pio
    r.asm_pio_encode = asm_pio_encode
    r.StateMachine = StateMachine
    r.bootsel_button = lambda: bool(dev.step() or dev.bootsel(dev))
    if dev.has_dma:
        class DMA:
            """A channel: config() keeps its settings; pack_ctrl gives them back as a dict."""

            def __init__(self):
                dev.step()
                self.channel = len(dev.dmas)
                self.count = 0xFFFFFFFF
                self.read = self.write = 0
                self.ctrl = {}
                self.enabled = False
                dev.dmas.append(self)

            def pack_ctrl(self, **kw):
                return dict(kw)

            def config(self, read=None, write=None, count=None, ctrl=None, trigger=False):
                dev.step()
                self.read = read if isinstance(read, int) or read is None else uc.addressof(read)
                self.write = write if isinstance(write, int) or write is None else uc.addressof(write)
                self.ctrl = ctrl or {}
                self.enabled = True
                self._base = self.write

            def transfer(self, value):
                """One word from read (the timer) to write; the write address advances in its ring."""
                assert self.read == TIMERAWL, hex(self.read)
                ma.mem32[self.write] = value
                size = 1 << self.ctrl.get("ring_size", 0) if self.ctrl.get("ring_sel") else 0
                nxt = self.write + 4
                self.write = (self.write & ~(size - 1)) | (nxt & (size - 1)) if size else nxt

            def active(self, v=None):
                if v is not None:
                    self.enabled = bool(v)
                return self.enabled

            def close(self):
                self.enabled = False

        r.DMA = DMA

    # ---- sys and select: stdin/stdout over the CDC model
    class _Buffer:
        def read(self, n):
            out = bytearray()
            while len(out) < n:  # stdio_buffer_read: blocks for every byte asked
                dev.step()
                if dev.rx:
                    out.append(dev.rx.pop(0))
                else:
                    dev.step(1000)
            return bytes(out)

        def write(self, data):
            dev.step()
            return dev.tx_write(data)

    class _Stdio:
        def __init__(self, name):
            self.name = name
            self.buffer = _Buffer()

    sy = M("sys")
    sy.stdin, sy.stdout = _Stdio("stdin"), _Stdio("stdout")
    sy.implementation = type("impl", (), {"name": "micropython", "version": dev.version + ("",)})()
    sy.print_exception = lambda exc, f=None: (f.write("".join(traceback.format_exception(exc)))
                                              if f is not None else None)

    se = M("select")
    se.POLLIN, se.POLLOUT = 1, 4

    class _Poll:
        def __init__(self):
            self.regs = []

        def register(self, obj, flags):
            self.regs.append((obj, flags))

        def poll(self, timeout=-1):
            dev.step()
            ready = []
            for obj, flags in self.regs:
                ev = 0
                if flags & se.POLLIN and obj.name == "stdin" and dev.rx:
                    ev |= se.POLLIN
                if flags & se.POLLOUT and obj.name == "stdout" and (not dev.host_open or len(dev.tx) < TX_FIFO):
                    ev |= se.POLLOUT
                if ev:
                    ready.append((obj, ev))
            return ready

    se.poll = _Poll

    uc = M("uctypes")
    placed = {}  # id(obj) -> (obj, address): each buffer its own RAM, as the heap gives it

    def addressof(obj):
        if id(obj) not in placed:
            end = max([a + len(o) for o, a in placed.values()], default=0x20010004)
            placed[id(obj)] = (obj, end + 4)
        return placed[id(obj)][1]

    uc.addressof = addressof

    return {"micropython": mp, "time": tm, "machine": ma, "rp2": r, "sys": sy, "select": se,
            "uctypes": uc, "binascii": binascii, "array": importlib.import_module("array")}
