"""sync-test judges the path that records: the same Capture loop and online associator as
`record`, checked against the simulated cameras' ground truth and against the batch
associator run offline over the same frames."""

from __future__ import annotations

import numpy as np

from host_sdk.capture.rig import open_rig
from host_sdk.cli.main import main
from host_sdk.io.take import Take
from host_sdk.sync_capture import capture
from sync.associate import associate
from sync.clock import fit_board_clock
from sync.report import analyze
from sync.timecode import TimecodeDecoder

SPEC = "sim:cameras=3,rate=240"
FAULTS = ["drop:cam=1,rate=0.05", "slip:cam=2,frames=1"]
SECONDS = 1.5


def sync_capture_of_the_rig():
    """-> (SyncCapture, {camera: {frame seq: strobe that exposed it}}) of one sync-test run."""
    with open_rig(SPEC, faults=FAULTS, seed=7, panel=True) as rig:
        sc = capture(rig.board, rig.cameras, rate_hz=rig.rate_hz, seconds=SECONDS)
        truth = {n: dict(rig.backend.camera(n).exposures) for n in rig.camera_names}
    return sc, truth


def decided(sc) -> dict:
    """{(camera, frame seq): strobe seq} of every frame the online associator placed in the sync capture."""
    out, start = {}, 0
    for c in sc.cameras:
        seqs = sc.association.strobe_seq[start:start + len(c.seq)]
        start += len(c.seq)
        out.update({(c.name, int(f)): int(s) for f, s in zip(c.seq, seqs) if s >= 0})
    return out


def test_sync_test_and_record_of_the_same_rig_assign_every_frame_to_the_same_strobe(tmp_path):
    sc, truth = sync_capture_of_the_rig()
    in_sync_test = decided(sc)
    take_path = tmp_path / "same.take"
    argv = ["record", "--rig", SPEC, "--seed", "7", "--seconds", str(SECONDS), "--out", str(take_path), "--json"]
    assert main(argv + [a for f in FAULTS for a in ("--fault", f)]) == 0
    take = Take.open(take_path)
    rows = take.frames()
    in_record = {(take.cameras[r["camera"]], int(r["seq"])): int(r["strobe_seq"]) for r in rows if r["strobe_seq"] >= 0}
    common = in_sync_test.keys() & in_record.keys()
    assert len(common) > 0.9 * 3 * 240 * SECONDS  # nearly every frame is in both runs
    assert {k: in_sync_test[k] for k in common} == {k: in_record[k] for k in common}
    # and both are right: the strobe that exposed the frame
    assert all(truth[n][f] == s for (n, f), s in in_sync_test.items())
    # the slip and the drops were seen by the path that decided
    summary = sc.association.cameras
    assert [list(map(int, x)) for x in summary["cam2"].slips] == [[100, 1]] and summary["cam1"].n_dropped > 5


def test_the_report_counts_what_the_online_associator_decided_and_an_offline_batch_recheck_agrees():
    sc, truth = sync_capture_of_the_rig()
    decoder = TimecodeDecoder(sc.period_ns)
    records = [raw.record(decoder) for raw in sc.cameras]
    report = analyze(sc.strobes, sc.pongs, records, rate_hz=sc.rate_hz, expected=sc.expected,
                     association=sc.association)
    by = {v.name: v for v in report.cameras}
    online = sc.association.cameras
    for name, v in by.items():
        assert v.duplicated == online[name].n_duplicate and v.late == online[name].n_late
        assert v.slips == [[int(a), int(k)] for a, k in online[name].slips]
    exposed = {n: len([k for _, k in truth[n].items() if 0 <= k < sc.expected]) for n in truth}
    assert by["cam1"].dropped >= sc.expected - exposed["cam1"]  # the device's own drops, at least
    assert by["cam1"].verdict == "FAIL" and by["cam2"].verdict == "FAIL" and by["cam0"].verdict == "PASS"
    # The batch associator, kept as the offline re-check, over the same frames and the run's clock
    cam = np.concatenate([np.full(len(c.seq), c.name, dtype=object) for c in sc.cameras])
    cat = {k: np.concatenate([getattr(c, k) for c in sc.cameras]) for k in ("seq", "t_device_us", "t_host_ns")}
    batch = associate(sc.strobes[:, 0], sc.strobes[:, 1], cam, cat["seq"], cat["t_device_us"], cat["t_host_ns"],
                      clock=fit_board_clock(sc.pongs), cameras=[c.name for c in sc.cameras])
    assert np.array_equal(batch.strobe_seq, sc.association.strobe_seq)
    assert {n: s.slips for n, s in batch.cameras.items()} == {n: s.slips for n, s in online.items()}
