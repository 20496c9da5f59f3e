"""kill -9 a real `mocap-rig record` mid-take: everything it had appended reads back intact."""

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time

from host_sdk.io.take import Take

CLI = [shutil.which("mocap-rig")] if shutil.which("mocap-rig") else [sys.executable, "-m", "host_sdk.cli.main"]
SYNCED = re.compile(r"(\d+) records synced \((\d+) bytes\)")
APPENDED = re.compile(r"(\d+) records appended")


def synced(log_path):
    """(records, bytes) of the last fsync the recorder logged."""
    found = SYNCED.findall(log_path.read_text())
    return tuple(map(int, found[-1])) if found else (0, 0)


def appended(log_path):
    """Records the recorder had appended (handed to the OS) by its last such log line."""
    found = APPENDED.findall(log_path.read_text())
    return int(found[-1]) if found else 0


def test_kill_9_mid_take_loses_nothing_appended(tmp_path):
    take_path = tmp_path / "k.take"
    log_path = tmp_path / "record.log"
    with open(log_path, "w") as log:
        proc = subprocess.Popen([*CLI, "-vv", "record", "--rig", "sim:cameras=4,rate=240", "--seconds", "60",
                                 "--out", str(take_path), "--sync-every", "32", "--sync-ms", "50", "--raw"],
                                stdout=subprocess.DEVNULL, stderr=log)
    try:
        deadline = time.monotonic() + 30
        while synced(log_path)[0] < 400 and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.05)
        assert proc.poll() is None, log_path.read_text()[-2000:]
        assert synced(log_path)[0] >= 400, "the recorder never got going"
        time.sleep(0.137)  # somewhere between two syncs, likely inside a record
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGKILL
    n_synced, bytes_synced = synced(log_path)  # written before the kill: the log line follows the fsync
    n_appended = appended(log_path)  # logged after those records' writes returned

    take = Take.open(take_path)  # never raises on what a kill leaves
    assert not take.ended_cleanly  # no END record: the recording was cut off
    assert take.records >= n_appended and take._scan.good_bytes >= bytes_synced
    assert take.dropped_bytes == os.path.getsize(take_path) - take._scan.good_bytes
    assert take.truncated == (take.dropped_bytes > 0)
    fss = list(take.framesets())  # every record yielded passed its crc32
    seqs = [fs.strobe.seq for fs in fss]
    assert len(seqs) > 50 and seqs == list(range(len(seqs)))
    for fs in fss:
        assert set(fs.frames) | set(fs.missing) == {"cam0", "cam1", "cam2", "cam3"}
        for f in fs.frames.values():
            assert f.image is not None and f.image.shape == (24, 160)  # raw frames decode
    assert take.strobes[: len(seqs), 0].tolist() == seqs

    r = subprocess.run([*CLI, "take", "info", str(take_path), "--json"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    info = json.loads(r.stdout)
    assert info["framesets"] == len(seqs) and info["ended_cleanly"] is False
    assert info["truncated"] == take.truncated and info["dropped_bytes"] == take.dropped_bytes
