"""`mocap-rig sim intrinsics` and a take of the simulated rig agree on the seed: --take describes
the very cameras the take was recorded with, and an option that disagrees with it is an error."""

from __future__ import annotations

import numpy as np
import pytest

from host_sdk.capture.rig import open_rig
from host_sdk.cli.main import main
from host_sdk.geometry import load_calibration
from host_sdk.io import TakeWriter


@pytest.fixture(scope="module")
def seeded_take(tmp_path_factory):
    """A take's header as `record --rig sim:cameras=3,scene=wand --seed 3` writes it, and the
    camera models that rig films through (the truth)."""
    path = tmp_path_factory.mktemp("take") / "wand.take"
    with open_rig("sim:cameras=3,scene=wand", seed=3) as rig:
        TakeWriter(path, rig=rig.description, cameras=rig.camera_names).close()
        truth = {c.name: c for c in rig.backend.camera_models}
    return path, truth


def test_intrinsics_from_the_take_are_the_takes_cameras(seeded_take, tmp_path):
    path, truth = seeded_take
    assert main(["sim", "intrinsics", "--take", str(path), "--out", str(tmp_path / "i.toml")]) == 0
    cal = load_calibration(tmp_path / "i.toml")
    assert sorted(cal.cameras) == sorted(truth)
    for name, cam in truth.items():
        np.testing.assert_array_equal(cal.cameras[name].K, cam.K)
        np.testing.assert_array_equal(cal.cameras[name].dist, cam.dist)
    # The premise: the default seed's cameras are other cameras.
    assert main(["sim", "intrinsics", "--rig", "sim:cameras=3", "--out", str(tmp_path / "d.toml")]) == 0
    other = load_calibration(tmp_path / "d.toml")
    assert not np.array_equal(other.cameras["cam0"].K, truth["cam0"].K)
    # --seed gives the same cameras as record --seed.
    assert main(["sim", "intrinsics", "--cameras", "3", "--seed", "3", "--out", str(tmp_path / "s.toml")]) == 0
    np.testing.assert_array_equal(load_calibration(tmp_path / "s.toml").cameras["cam1"].K, truth["cam1"].K)


@pytest.mark.parametrize(("options", "message"), [
    (["--seed", "0"], "recorded with seed 3, but seed 0 was given"),
    (["--rig", "sim:seed=1"], "recorded with seed 3, but seed 1 was given"),
    (["--cameras", "8"], "has 3 cameras, but 8 were asked for"),
])
def test_an_option_that_disagrees_with_the_take_is_an_error(seeded_take, tmp_path, capsys, options, message):
    path, _ = seeded_take
    out = tmp_path / "x.toml"
    assert main(["sim", "intrinsics", "--take", str(path), *options, "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1 and not out.exists()


def test_a_take_of_a_real_rig_is_refused(tmp_path, capsys):
    path = tmp_path / "studio.take"
    TakeWriter(path, rig={"version": 1, "name": "studio-a", "board": {"url": "serial:///dev/ttyACM0"}},
               cameras=["cam0"]).close()
    assert main(["sim", "intrinsics", "--take", str(path), "--out", str(tmp_path / "x.toml")]) == 1
    err = capsys.readouterr().err
    assert "not recorded on the simulated rig (its rig is studio-a)" in err and "calibrate intrinsics" in err
