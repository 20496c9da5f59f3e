// The trigger board image on an emulated RP2040 (rp2040js), for hw_mocks/emulated_board.py.
//
//   node board.mjs --image IMAGE.uf2 --bootrom bootrom-b1.bin [--edges EDGES.txt] [--fast]
//                  [--trace-usb]
//
// stdin carries the host's bytes to the board's USB CDC port and stdout the board's bytes back;
// stderr carries one JSON object a line about the run (enumerated; stats each board second: IN
// packets, bytes, the CPU's sleeping share; with --trace-usb the cycle at which each OUT packet of
// host bytes reached the board). With --edges, every
// level change of GP2..GP22 (strobe lines, SYNC, timecode panel) and GP25 (LED) is appended to
// EDGES as "cycle gpio level" (level 1, 0, or z when no longer driven), cycles counted from reset
// at the system clock. The emulator keeps its board time no faster than the wall clock unless
// --fast (it runs slower than real time on a small machine).
//
// Where rp2040js departs from the chip, this program does what the chip does, each said where
// it is done: the PIO on the CPU's clock, the pads' read-back, BOOTSEL released, FIFOs cleared
// by a join change, a USB host that NAKs. The boot ROM is the RP2040 B1's (bootrom-b1.bin, built
// from raspberrypi/pico-bootrom at 00a4a19114195e20fb817bdfbca1165e157eef37, BSD-3-Clause, as
// rp2040js's demo carries it); its SHA-256 is checked at start.
import { createHash } from 'node:crypto';
import { closeSync, openSync, readFileSync, writeFileSync, writeSync } from 'node:fs';
import { GPIOPinState, RP2040, USBCDC } from 'rp2040js';

const BOOTROM_SHA256 = '90b31e108faedfa6bbcfcc33ba05dac61e645108cfbbdc385f8dafc71fde44ae';
const FLASH_BASE = 0x10000000;
const SYS_HZ = 125_000_000; // the clock MicroPython's rp2 port sets on an RP2040
const CYCLE_NS = 1e9 / SYS_HZ;
const BATCH_CYCLES = 125_000; // 1 ms of board time between looks at the host's bytes
const RECORDED_PINS = [...Array.from({ length: 21 }, (_, i) => i + 2), 25];

function args(argv) {
  const out = { fast: false, traceUsb: false };
  for (let i = 0; i < argv.length; i++) {
    const a = argv[i];
    if (a === '--fast') out.fast = true;
    else if (a === '--trace-usb') out.traceUsb = true;
    else if (a.startsWith('--')) out[a.slice(2)] = argv[++i];
  }
  if (!out.image || !out.bootrom) {
    throw new Error('usage: node board.mjs --image IMAGE.uf2 --bootrom BOOTROM.bin [--edges FILE] [--fast]');
  }
  return out;
}

function status(obj) {
  process.stderr.write(JSON.stringify(obj) + '\n');
}

function loadUF2(mcu, data) {
  if (data.length === 0 || data.length % 512) {
    throw new Error(`UF2 image is ${data.length} bytes, not whole 512-byte blocks`);
  }
  const view = new DataView(data.buffer, data.byteOffset, data.byteLength);
  for (let off = 0; off < data.length; off += 512) {
    if (view.getUint32(off, true) !== 0x0a324655 || view.getUint32(off + 508, true) !== 0x0ab16f30) {
      throw new Error(`UF2 block at byte ${off} has a bad magic number`);
    }
    const addr = view.getUint32(off + 12, true);
    const size = view.getUint32(off + 16, true);
    mcu.flash.set(data.subarray(off + 32, off + 32 + size), addr - FLASH_BASE);
  }
}

function loadBootrom(mcu, data) {
  const sha = createHash('sha256').update(data).digest('hex');
  if (sha !== BOOTROM_SHA256) {
    throw new Error(`boot ROM SHA-256 is ${sha}, not the RP2040 B1 ROM's ${BOOTROM_SHA256}`);
  }
  mcu.loadBootrom(new Uint32Array(data.buffer.slice(data.byteOffset, data.byteOffset + data.length)));
}

// rp2040js logs to stdout, which carries the board's bytes here: its warnings and errors
// (peripherals it does not model, such as the PLLs and the flash's QSPI pads) go to stderr, each
// message once.
const logged = new Set();
function logOnce(level, component, message) {
  const key = `${component}: ${message}`.replace(/0x[0-9a-f-]+/gi, 'N');
  if (!logged.has(key)) {
    logged.add(key);
    status({ event: 'log', level, component, message });
  }
}
const logger = {
  debug() {},
  info() {},
  warn: (component, message) => logOnce('warn', component, message),
  error: (component, message) => logOnce('error', component, message),
};

const opts = args(process.argv.slice(2));
const mcu = new RP2040();
mcu.logger = logger;
const { core, clock } = mcu;
loadBootrom(mcu, readFileSync(opts.bootrom));
loadUF2(mcu, readFileSync(opts.image));

let cycle = 0; // system clock cycles since reset: the CPU's next instruction starts here
let cpuActing = false; // inside a CPU instruction (its pin writes happen at `cycle`)
// rp2040js's clock (the timer, DMA transfers, USB and every other alarm) is ticked to each cycle
// the PIO steps, before it steps, so that what the PIO sets off (a push pacing a DMA channel that
// copies the timer) sees the time of that cycle, as on the chip; ticked only after each CPU
// instruction or WFE span, a DMA read of the timer at an edge would read the span's start or end.
let clockCycle = 0;
function clockTo(c) {
  if (c > clockCycle) {
    clock.tick((c - clockCycle) * CYCLE_NS);
    clockCycle = c;
  }
}
function edgeCycle() {
  return cpuActing ? cycle : pioNow;
}

// Edges, written out once a batch.
const edgesFd = opts.edges ? openSync(opts.edges, 'w') : null;
let edgeLines = [];
function flushEdges() {
  if (edgesFd !== null && edgeLines.length) {
    writeSync(edgesFd, edgeLines.join(''));
    edgeLines = [];
  }
}

// The pad: on the chip a GPIO's input reads the level on its pad, so a pin the CPU or a PIO
// drives reads back what it drives (the firmware's state machines wait on SYNC, an output of
// the CPU's). rp2040js takes a pin's input only from outside, so each driven level is fed back
// to the pin's input here; an undriven pin reads its pull.
for (const pin of mcu.gpio) {
  pin.addListener((state) => {
    if (state === GPIOPinState.High || state === GPIOPinState.Low) {
      pin.setInputValue(state === GPIOPinState.High);
    } else {
      pin.setInputValue(state === GPIOPinState.InputPullUp);
    }
    wake();
  });
}
for (const n of RECORDED_PINS) {
  mcu.gpio[n].addListener((state) => {
    const level = state === GPIOPinState.High ? '1' : state === GPIOPinState.Low ? '0' : 'z';
    edgeLines.push(`${edgeCycle()} ${n} ${level}\n`);
  });
}

// BOOTSEL: on a Pico the button pulls the flash's chip select (QSPI_SS) low when pressed, and a
// pull-up holds it high when released; rp2040js gives the QSPI pins no level, which reads as
// pressed (and the firmware leaves for the REPL). The button is released here, and the pad's
// input enabled as the chip resets it (rp2040js resets it disabled).
mcu.qspi[1].padValue |= 0x40;
mcu.qspi[1].setInputValue(true);

// The PIO: stepped with the CPU on one clock, never on rp2040js's own timer. Each enabled state
// machine has the cycle of its next step (`due`); rp2040js steps every machine each call,
// enabled or not, and runs an instruction's delay [n] in no time, where the chip stalls n cycles:
// here only enabled machines step, an instruction with a delay takes 1 + n cycles, a machine
// that cannot go on (a wait or blocking pull/push not met, `jmp` to itself) waits for something
// that can change that (a pin input, an IRQ flag, a PIO register access), and a `jmp x--` / `jmp
// y--` to itself runs all its turns in one step, as many cycles later (what the strobe delay,
// high and low loops are). Clock dividers other than 1 are not modelled (rp2040js ignores them;
// the firmware runs every state machine at 1), nor are joined FIFOs' 8-word depth.
const NEVER = Number.MAX_SAFE_INTEGER;
let active = []; // { pio, sm, due }
let nextDue = NEVER; // the smallest due of active: the CPU loop looks at this alone
let pioNow = 0; // the cycle being stepped (edges stamped with it)
function recomputeNextDue() {
  nextDue = NEVER;
  for (const e of active) if (e.due < nextDue) nextDue = e.due;
}

function refreshActive() {
  const next = [];
  for (const pio of mcu.pio) {
    for (const sm of pio.machines) {
      if (!sm.enabled) continue;
      const old = active.find((e) => e.sm === sm);
      next.push(old ?? { pio, sm, due: cycle });
    }
  }
  active = next;
  recomputeNextDue();
}
function wake() {
  // Something a stalled machine may wait on changed: each tries again next cycle.
  const due = edgeCycle() + 1;
  for (const e of active) {
    if (e.due === NEVER) {
      e.due = due;
      if (due < nextDue) nextDue = due;
    }
  }
}
function selfLoopTurns(sm, op) {
  // Cycles a `jmp x--`/`jmp y--` to its own address (no delay or side-set) still runs, or 0.
  if (op >> 13 !== 0 || (op & 0x1f) !== sm.pc || (op >> 8) & 0x1f || sm.execValid) return 0;
  const cond = (op >> 5) & 7;
  if (cond === 2) {
    const turns = sm.x + 1;
    sm.x = 0xffffffff;
    return turns;
  }
  if (cond === 4) {
    const turns = sm.y + 1;
    sm.y = 0xffffffff;
    return turns;
  }
  return 0;
}
function stepMachine(e) {
  const { sm, pio } = e;
  const op = pio.instructions[sm.pc];
  const turns = selfLoopTurns(sm, op);
  if (turns) {
    sm.nextPC();
    e.due = pioNow + turns;
    return;
  }
  const pc = sm.pc;
  sm.step();
  pio.checkChangedPins();
  const delay = ((op >> 8) & 0x1f) & ((1 << (5 - sm.sidesetCount)) - 1);
  if (sm.waiting || (op >> 13 === 0 && (op & 0xe0) === 0 && (op & 0x1f) === pc && sm.pc === pc && !delay)) {
    e.due = NEVER; // stalled, or `jmp` to itself for ever
  } else {
    e.due = pioNow + 1 + delay;
  }
}
// PIO cycles up to (not including) `until`; stops early when a PIO interrupt wakes the CPU
// from WFE/WFI if `untilCpuWakes`. Returns the first cycle not yet stepped.
function advancePio(from, until, untilCpuWakes) {
  while (nextDue < until) {
    pioNow = Math.max(nextDue, from);
    clockTo(pioNow);
    for (const e of active) if (e.due <= pioNow) stepMachine(e);
    recomputeNextDue();
    if (untilCpuWakes && !core.waiting) return pioNow + 1;
  }
  return until;
}
const SM0_SHIFTCTRL = 0x0d0;
const SM_STRIDE = 0x18;
const FJOIN_BITS = 0xc0000000;
function shiftCtrlMachine(pio, offset) {
  const rel = offset - SM0_SHIFTCTRL;
  return rel >= 0 && rel % SM_STRIDE === 0 && rel / SM_STRIDE < 4 ? pio.machines[rel / SM_STRIDE] : null;
}
for (const pio of mcu.pio) {
  pio.run = () => {};
  const { readUint32, writeUint32, irqUpdated } = pio;
  pio.readUint32 = function (offset) {
    const value = readUint32.call(this, offset);
    wake(); // a read of the RX FIFO can unblock a push
    return value;
  };
  pio.writeUint32 = function (offset, value) {
    const sm = shiftCtrlMachine(this, offset);
    const joins = sm ? sm.shiftCtrl & FJOIN_BITS : 0;
    writeUint32.call(this, offset, value);
    if (sm && (sm.shiftCtrl & FJOIN_BITS) !== joins) {
      // A change of FJOIN_TX/RX clears both FIFOs (pico-sdk's pio_sm_clear_fifos, which
      // sm.init() calls, relies on it); rp2040js keeps them, so a word a count run pushed
      // at its end would greet the next run.
      sm.rxFIFO.reset();
      sm.txFIFO.reset();
    }
    this.checkChangedPins(); // an instruction the CPU made a machine execute may set pins
    refreshActive(); // CTRL enables and disables machines
    wake();
  };
  pio.irqUpdated = function () {
    irqUpdated.call(this);
    wake();
  };
}

// USB: rp2040js's CDC host answers every OUT request of the board at once, with an empty packet
// when it has nothing to send, and drops bytes past its 512-byte FIFO. A host NAKs until it has
// data and never drops it: OUT requests wait here for the host's bytes.
const cdc = new USBCDC(mcu.usbCtrl);
const hostBytes = [];
let pendingRead = null; // [endpoint, size] of an OUT request the board is waiting on
function deliver() {
  if (!pendingRead || !hostBytes.length) return;
  const [endpoint, size] = pendingRead;
  const out = [];
  while (out.length < size && hostBytes.length) {
    const chunk = hostBytes[0];
    const take = Math.min(size - out.length, chunk.length);
    for (let i = 0; i < take; i++) out.push(chunk[i]);
    if (take === chunk.length) hostBytes.shift();
    else hostBytes[0] = chunk.subarray(take);
  }
  pendingRead = null;
  if (opts.traceUsb) status({ event: 'host-bytes', cycle, bytes: out.length });
  mcu.usbCtrl.endpointReadDone(endpoint, Uint8Array.from(out));
}
mcu.usbCtrl.onEndpointRead = (endpoint, size) => {
  if (endpoint === cdc.outEndpoint) {
    pendingRead = [endpoint, size];
    deliver();
  }
};
cdc.onDeviceConnected = () => status({ event: 'enumerated', cycle });
// The board's bytes go out once a batch: one pipe write per USB packet (one per byte, when the
// firmware wrote byte by byte) cost the emulator more wall-clock time than the board's CPU.
let serialOut = [];
// Figures for each board second (a 'stats' line): the board's IN packets and their bytes, and the
// cycles its CPU slept in WFE/WFI (what the main loop left over).
const stats = { inPackets: 0, inBytes: 0, sleptCycles: 0, since: 0 };
cdc.onSerialData = (buffer) => {
  stats.inPackets++;
  stats.inBytes += buffer.length;
  serialOut.push(Buffer.from(buffer));
};
function reportStats() {
  const span = cycle - stats.since;
  status({ event: 'stats', cycle, board_s: span / SYS_HZ, in_packets: stats.inPackets, in_bytes: stats.inBytes,
           cpu_asleep: Number((stats.sleptCycles / span).toFixed(4)) });
  Object.assign(stats, { inPackets: 0, inBytes: 0, sleptCycles: 0, since: cycle });
}
function flushSerial() {
  if (serialOut.length) {
    process.stdout.write(Buffer.concat(serialOut));
    serialOut = [];
  }
}

process.stdin.on('data', (chunk) => {
  hostBytes.push(chunk);
  deliver();
});

// Run.
const started = process.hrtime.bigint();
let stopped = false;
function runBatch() {
  const target = cycle + BATCH_CYCLES;
  while (cycle < target) {
    if (profile) sample();
    if (core.waiting) {
      // WFE/WFI: nothing for the CPU until an alarm (timer, USB) or a PIO interrupt.
      const n = Math.max(1, Math.ceil(clock.nanosToNextAlarm / CYCLE_NS));
      const reached = advancePio(cycle, cycle + n, true);
      stats.sleptCycles += reached - cycle;
      cycle = reached;
      clockTo(cycle);
    } else {
      cpuActing = true;
      const n = core.executeInstruction();
      cpuActing = false;
      if (nextDue < cycle + n) advancePio(cycle, cycle + n, false);
      cycle += n;
      clockTo(cycle);
    }
  }
  flushEdges();
  flushSerial();
  if (cycle - stats.since >= SYS_HZ) reportStats();
  if (stopped) return;
  const wallNs = Number(process.hrtime.bigint() - started);
  const ahead = cycle * CYCLE_NS - wallNs;
  if (!opts.fast && ahead > 1e6) setTimeout(runBatch, ahead / 1e6);
  else setImmediate(runBatch);
}

// --profile FILE: the CPU's PC sampled every PROFILE_EVERY cycles, written to FILE at exit as
// "address count" lines (map them to functions with the image's ELF: nm, addr2line).
const PROFILE_EVERY = 997;
const profile = opts.profile ? new Map() : null;
let nextSample = PROFILE_EVERY;
function sample() {
  if (cycle >= nextSample) {
    nextSample = cycle + PROFILE_EVERY;
    const pc = core.waiting ? 0 : core.PC;
    profile.set(pc, (profile.get(pc) ?? 0) + 1);
  }
}

function finish(reason) {
  if (stopped) return;
  stopped = true;
  if (profile) {
    writeFileSync(opts.profile, [...profile].map(([pc, n]) => `${pc.toString(16)} ${n}\n`).join(''));
  }
  flushEdges();
  flushSerial();
  if (edgesFd !== null) closeSync(edgesFd);
  const wall = Number(process.hrtime.bigint() - started) / 1e9;
  status({ event: 'stopped', reason, cycle, board_s: cycle / SYS_HZ, wall_s: wall });
  process.exit(0);
}
process.stdin.on('end', () => finish('stdin closed'));
process.on('SIGTERM', () => finish('SIGTERM'));
process.on('SIGINT', () => finish('SIGINT'));

status({ event: 'started', sys_hz: SYS_HZ });
core.PC = FLASH_BASE; // boot stage 2 at the start of flash, as the boot ROM would jump to it
runBatch();
