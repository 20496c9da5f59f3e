"""Issue 17 row 13: Ctrl-C while the CLI is still importing its commands exits quietly (one line,
exit 130), not with a KeyboardInterrupt traceback. The interrupt is raised from the loading of a
command module, where a real Ctrl-C in the first half second lands, so the test does not depend
on when a signal arrives."""

import subprocess
import sys

# Runs in a child so that an unhandled KeyboardInterrupt ends that process, not the test session.
CHILD = """
import sys
import host_sdk.cli.main as m
real_load = m.COMMANDS.load
def load(name):
    if name == "record":
        raise KeyboardInterrupt
    return real_load(name)
m.COMMANDS.load = load
sys.exit(m.main(["record", "--rig", "sim", "--seconds", "1", "--out", sys.argv[1]]))
"""


def test_ctrl_c_while_commands_load_is_one_line(tmp_path):
    out = tmp_path / "t.take"
    proc = subprocess.run([sys.executable, "-c", CHILD, str(out)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 130, proc.stderr[-2000:]
    assert proc.stderr == "mocap-rig: interrupted\n"
    assert not out.exists()  # nothing was started, so nothing is left behind
