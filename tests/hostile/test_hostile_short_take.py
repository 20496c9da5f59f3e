"""Issue 17 row 5: a take with fewer strobes than a camera's lock needs keeps every frame and says
plainly that none could be placed, with a non-zero exit; it never calls the cameras free-running
nor the take ok."""

import json

from host_sdk.cli.main import main
from host_sdk.io.take import Take
from sync.camclock import MIN_LOCK_FRAMES


def test_a_take_too_short_to_lock_is_an_error_that_keeps_every_frame(tmp_path, capsys):
    out = tmp_path / "short.take"
    code = main(["record", "--rig", "sim:cameras=2,rate=60", "--seconds", "0.1", "--out", str(out), "--json"])
    captured = capsys.readouterr()
    stats = json.loads(captured.out)
    n = stats["strobes"]
    assert n == 6 < MIN_LOCK_FRAMES  # 0.1 s at 60 Hz
    assert code == 1
    err = [line for line in captured.err.splitlines() if line.startswith("mocap-rig: error:")]
    assert len(err) == 1 and f"{n} strobes, fewer than the {MIN_LOCK_FRAMES}" in err[0]
    assert "record for at least 0.133 s" in err[0]
    for c in stats["cameras"].values():
        assert c["status"] == "too_short" and c["delivered"] == n and c["placed"] == 0
    take = Take.open(out)
    # every frame is in the take, unplaced, and its END says why
    assert len(take.frames()) == 2 * n and (take.frames()["extra"] != 0).all()
    assert take.ended_cleanly and {c["status"] for c in take.stats["cameras"].values()} == {"too_short"}


def test_a_take_long_enough_to_lock_places_its_frames(tmp_path, capsys):
    out = tmp_path / "ok.take"
    code = main(["record", "--rig", "sim:cameras=2,rate=60", "--seconds", "0.25", "--out", str(out), "--json"])
    stats = json.loads(capsys.readouterr().out)
    assert code == 0 and stats["strobes"] == 15 >= MIN_LOCK_FRAMES
    assert all(c["status"] == "ok" and c["placed"] == 15 for c in stats["cameras"].values())
