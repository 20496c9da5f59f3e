"""Issue 17 deliverable 8: the CLI fuzz harness. Every registered command (entry points, so the
commands other packages add are fuzzed as they land) gets random options and damaged input
files; each case must end with success or a user error (one `mocap-rig: error:` line, or
argparse's usage error), never a traceback or exit 70, never a hang (an alarm per case), with
its input files byte-for-byte unchanged and the served board idle.

Default run: a few cases per command; `--run-long`: many more.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import hashlib
import io
import os
import signal

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from firmware_proto import protocol as P
from host_sdk.cli.main import EXIT_BUG, build_parser, main
from hw_mocks.board import MockTriggerBoard

CASE_TIMEOUT_S = 30
# Servers that run until stopped (`live` streams until Ctrl-C; its option errors are tested in
# tests/host_sdk/stream), and `demo`, whose valid runs take minutes (its option errors are
# tested in tests/host_sdk/demo): by design, not a hang.
SERVERS = {("sim", "board"), ("demo",), ("live",)}
COUNTS: collections.Counter = collections.Counter()


def leaf_commands(parser: argparse.ArgumentParser, prefix=()) -> list[tuple[tuple[str, ...], argparse.ArgumentParser]]:
    """(command words, parser) of every runnable command below parser."""
    out = []
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs:
        return [(prefix, parser)]
    for name, p in subs[0].choices.items():
        out += leaf_commands(p, (*prefix, name))
    return out


COMMANDS = [c for c in leaf_commands(build_parser()) if c[0] not in SERVERS]


class Damage:
    """Input files of every kind a hostile user hands over, made once per session."""

    def __init__(self, root):
        from host_sdk.io.take import TakeWriter

        root.mkdir(exist_ok=True)
        self.root = root
        take = root / "good.take"
        w = TakeWriter(take, rig={"board": "sim://"}, cameras=["cam0", "cam1"])
        w.close()
        data = take.read_bytes()
        files = {
            "good.take": data,
            "trunc.take": data[: len(data) // 2],
            "flip.take": data[:20] + bytes([data[20] ^ 0xFF]) + data[21:],
            "empty.toml": b"",
            "deep.toml": b"a = " + b"[" * 5000 + b"]" * 5000 + b"\n",
            "types.toml": b'version = true\nboard = 5\ncamera = [1, 2]\nrate_hz = 1e12\n',
            "bin.png": os.urandom(64),
            "text.csv": b"x,y,z,u,v\n1,2,nan,4\n",
            "deep.json": b"[" * 5000 + b"]" * 5000,
        }
        for name, content in files.items():
            (root / name).write_bytes(content)
        fifos = ["fifo.take", "fifo.png", "fifo.toml", "fifo.bvh", "fifo.c3d", "fifo.trc", "fifo.csv"]
        for name in fifos:  # a reader that opens one without asking blocks until the case's alarm
            os.mkfifo(root / name)
        (root / "dir").mkdir(exist_ok=True)
        self.inputs = sorted(str(root / n) for n in (*files, *fifos, "dir"))

    def digests(self) -> dict:
        return {p: hashlib.sha256(open(p, "rb").read()).hexdigest()
                for p in self.inputs if os.path.isfile(p)}


NUMBERS = ["0", "-1", "nan", "inf", "1e300", "0.2", "1", "3", "60", "8589934592", "x", ""]


def value_strategy(action: argparse.Action, damage: Damage, board: str, out_dir) -> st.SearchStrategy:
    if action.choices:
        return st.sampled_from([str(c) for c in action.choices] + ["bogus"])
    opts = " ".join(action.option_strings)
    if action.type in (int, float):
        return st.sampled_from(NUMBERS)
    if "--board" in opts:
        return st.sampled_from([board, "bogus://x", damage.inputs[0]])
    if "--out" in opts or "--report" in opts or "--plot" in opts or action.dest == "output":
        return st.sampled_from([str(out_dir / "o.toml"), str(out_dir / "o.png"), str(out_dir / "o.take"),
                                str(out_dir / "o.c3d"), str(damage.root / "dir")] + damage.inputs)
    return st.sampled_from(damage.inputs + ["sim", "sim:cameras=2,rate=60", "chessboard:9x6:0.025", "0.1", "x"])


def case_strategy(parser: argparse.ArgumentParser, damage: Damage, board: str, out_dir) -> st.SearchStrategy:
    parts = []
    for a in parser._actions:
        if isinstance(a, argparse._HelpAction):
            continue
        if not a.option_strings:  # positional
            parts.append(st.lists(value_strategy(a, damage, board, out_dir), min_size=1, max_size=2))
        elif a.nargs == 0:
            parts.append(st.sampled_from([[], [a.option_strings[0]]]))
        else:
            flag = a.option_strings[0]
            present = st.just(True) if a.required else st.booleans()
            # --seconds stays short: a long, valid run is not what is fuzzed here
            val = st.sampled_from(["0.1", "0", "-1", "nan", "1e12"]) if flag == "--seconds" \
                else value_strategy(a, damage, board, out_dir)
            parts.append(st.tuples(present, val).map(lambda pv, f=flag: [f, pv[1]] if pv[0] else []))
    return st.tuples(*parts).map(lambda xs: [w for x in xs for w in x])


class Hang(Exception):
    pass


def _alarm(signum, frame):
    raise Hang()


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    with MockTriggerBoard() as mock:
        yield mock, mock.open_pty(), Damage(tmp_path_factory.mktemp("damage"))


def run_case(words, argv, mock, damage, out_dir) -> None:
    for p in out_dir.iterdir():
        p.unlink()
    before = damage.digests()
    err = io.StringIO()
    old = signal.signal(signal.SIGALRM, _alarm)
    signal.alarm(CASE_TIMEOUT_S)
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            try:
                code = main([*words, *argv])
            except SystemExit as exc:  # argparse's usage error
                code = exc.code
    except Hang:
        pytest.fail(f"hang: mocap-rig {' '.join([*words, *argv])}")
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)
    text = err.getvalue()
    cmd = "mocap-rig " + " ".join([*words, *argv])
    assert code != EXIT_BUG and "Traceback" not in text, f"{cmd}\n{text}"
    if code == 1:
        assert sum(ln.startswith("mocap-rig: error:") for ln in text.splitlines()) == 1, f"{cmd}\n{text}"
    after = damage.digests()
    for p in _asked_to_replace(argv):  # --force on a file given only as an output: what the user asked
        before.pop(p, None), after.pop(p, None)
    assert after == before, f"{cmd} changed an input file"
    assert mock.core.state == P.STATE_IDLE, f"{cmd} left the board strobing"
    COUNTS[" ".join(words)] += 1


OUTPUT_FLAGS = ("--out", "--report", "--plot")


def _asked_to_replace(argv: list[str]) -> set[str]:
    """Paths the case names once, as an output option's value, with --force: replacing them is
    the user's request, not damage to an input (a path also given as an input is never in it)."""
    if "--force" not in argv:
        return set()
    outs = {v for flag, v in zip(argv, argv[1:]) if flag in OUTPUT_FLAGS}
    return {p for p in outs if argv.count(p) == 1}


def _fuzz(rig, tmp_path_factory, examples: int) -> None:
    mock, board, damage = rig
    out_dir = tmp_path_factory.mktemp("out")
    for words, parser in COMMANDS:
        @settings(max_examples=examples, deadline=None, database=None, derandomize=True,
                  suppress_health_check=list(HealthCheck))
        @given(case_strategy(parser, damage, board, out_dir))
        def one(argv):
            run_case(words, argv, mock, damage, out_dir)

        one()
        print(f"fuzz: mocap-rig {' '.join(words)}: {COUNTS[' '.join(words)]} cases, none failing", flush=True)
    print("fuzz cases per command: " + ", ".join(f"{k} {v}" for k, v in sorted(COUNTS.items())))


def test_every_command_is_found():
    names = {w[0] for w, _ in COMMANDS}
    assert {"board", "calibrate", "record", "sync-test", "take", "convert"} <= names


def test_cli_fuzz_short(rig, tmp_path_factory):
    _fuzz(rig, tmp_path_factory, examples=3)


@pytest.mark.long
def test_cli_fuzz_long(rig, tmp_path_factory):
    _fuzz(rig, tmp_path_factory, examples=int(os.environ.get("MOCAP_RIG_FUZZ_EXAMPLES", "60")))
