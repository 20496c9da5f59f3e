"""Issue 17 row 12: a full disk ends a take with its summary and what survived, and a failed
start leaves no empty take to block the retry. The disk is a real 1 MiB tmpfs, mounted in a
private mount namespace (unshare), so the test needs no privilege beyond user namespaces."""

import shutil
import subprocess
import sys

import pytest

from host_sdk.io.take import Take

UNSHARE = shutil.which("unshare")


def _in_small_fs(tmp_path, script: str) -> subprocess.CompletedProcess:
    """Run script (sh) with $D a fresh 1 MiB tmpfs and $OUT a folder outside it; $CLI runs mocap-rig."""
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    env = {"D": str(mnt), "OUT": str(tmp_path), "CLI": f"{sys.executable} -m host_sdk.cli.main", "PATH": "/usr/bin:/bin"}
    return subprocess.run([UNSHARE, "--user", "--map-root-user", "--mount", "sh", "-c",
                           'mount -t tmpfs -o size=1m none "$D" || exit 99\n' + script],
                          capture_output=True, text=True, timeout=300, env=env)


@pytest.fixture(autouse=True)
def _needs_namespaces(tmp_path):
    if UNSHARE is None:
        pytest.skip("needs unshare(1) to mount a private tmpfs")
    (tmp_path / "probe").mkdir()
    probe = _in_small_fs(tmp_path / "probe", "true")
    if probe.returncode == 99 or "unshare:" in probe.stderr:
        pytest.skip(f"cannot mount a private tmpfs here: {probe.stderr.strip()[:200]}")


def _one_line(stderr: str) -> str:
    lines = [ln for ln in stderr.splitlines() if ln.startswith("mocap-rig:")]
    assert "Traceback" not in stderr and len(lines) == 1, stderr
    return lines[0]


def test_a_full_disk_ends_the_take_with_its_summary(tmp_path):
    r = _in_small_fs(tmp_path, '$CLI record --rig sim:cameras=2,rate=60 --raw --seconds 20 --out "$D/t.take" --json'
                               '; rc=$?; cp "$D/t.take" "$OUT/copy.take"; exit $rc')
    assert r.returncode == 1, r.stderr[-2000:]
    line = _one_line(r.stderr)
    assert "No space left on device while recording; the take keeps" in line and "free some space" in line, line
    assert '"framesets"' in r.stdout  # the summary still comes out
    take = Take.open(tmp_path / "copy.take")
    kept = int(line.split("the take keeps ")[1].split()[0])
    assert kept == len(list(take.framesets())) > 0
    assert not take.ended_cleanly


def test_a_failed_start_on_a_full_disk_does_not_block_the_retry(tmp_path):
    r = _in_small_fs(tmp_path, 'cat /dev/zero > "$D/fill" 2>/dev/null\n'
                               '$CLI record --rig sim:cameras=2,rate=60 --seconds 0.5 --out "$D/t.take"; echo "rc=$?"\n'
                               'ls -la "$D"; rm "$D/fill"\n'
                               '$CLI record --rig sim:cameras=2,rate=60 --seconds 0.5 --out "$D/t.take" --json')
    assert "rc=1" in r.stdout, r.stdout + r.stderr
    first = r.stderr.split("\n")[0]
    assert first.startswith("mocap-rig: error:") and "cannot start" in first and "No space left" in first, r.stderr
    assert " t.take" not in r.stdout.split("rc=1")[1].split('"framesets"')[0]  # no stub left by the failed start
    assert r.returncode == 0, r.stderr[-2000:]
    assert '"framesets": 30' in r.stdout
