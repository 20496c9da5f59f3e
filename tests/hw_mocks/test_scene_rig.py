"""The simulated rig filming the scene: triggered frames show the markers where the truth says."""

import numpy as np
import pytest

from host_sdk.board import TriggerBoard
from host_sdk.cameras import open_camera
from hw_mocks.leds import PanelRenderer
from hw_mocks.rig import RigSpecError, SimRig, parse_rig_spec
from hw_mocks.scene_render import view_truth


def _run(rig, n):
    cams = [open_camera(f"sim://{name}", rig=rig) for name in rig.camera_names]
    with TriggerBoard.open(rig.board_url) as board:
        for c in cams:
            c.start()
        board.configure(rate_hz=rig.rate, count=n)
        board.start()
        strobes = list(board.strobes(timeout=2.0))
    frames = {c.info.name: [] for c in cams}
    for c in cams:
        while (f := c.read(0.5)) is not None:
            frames[c.info.name].append(f)
    return strobes, frames


def test_rig_frames_show_the_scene_at_each_strobe():
    with SimRig.from_spec("sim:cameras=2,rate=120,scene=walk", seed=1) as rig:
        strobes, frames = _run(rig, 12)
    assert len(strobes) == 12
    for name, model in zip(rig.camera_names, rig.camera_models):
        fs = frames[name]
        assert len(fs) == 12 and fs[0].image.shape == (800, 1280)
        sim = rig.camera(name).sim
        for f, (seq, k) in zip(fs, rig.camera(name).exposures):
            assert f.seq == seq
            truth = rig.view_truth(name, k)
            assert truth.t0 == pytest.approx(k * rig.period_ns() * 1e-9 + sim.trigger_delay_us * 1e-6, abs=1e-9)
            assert truth.t1 - truth.t0 == pytest.approx(sim.exposure_us * 1e-6)
            # The same truth as the pure function's on that camera model and window.
            again, _ = view_truth(model, rig.scene, truth.t0, truth.t1)
            np.testing.assert_array_equal(again.xy, truth.xy)
            assert truth.visible.sum() > 15
            for x, y in np.round(truth.xy[truth.visible]).astype(int):
                assert f.image[max(y - 2, 0):y + 3, max(x - 2, 0):x + 3].max() > 40


def test_panel_in_the_corner_when_asked():
    with SimRig(cameras=1, rate=120, seed=2, scene="wand", render=PanelRenderer()) as rig:
        _, frames = _run(rig, 3)
    img = frames["cam0"][-1].image
    panel = PanelRenderer()(2, 20_000, 520_000, rig.period_ns(), np.random.default_rng(0))
    h, w = panel.shape
    assert img.shape == (800, 1280)
    lit = panel > 128
    assert lit.any() and np.all(img[:h, :w][lit] > 100)


def test_scene_spec_errors():
    assert parse_rig_spec("sim:scene=walk") == {"scene": "walk"}
    with SimRig(cameras=1) as plain:
        with pytest.raises(RigSpecError, match="films no scene"):
            plain.view_truth("cam0", 0)
    with pytest.raises(RigSpecError, match="walk, wand"):
        SimRig(cameras=1, scene="dance")
    with pytest.raises(RigSpecError, match="camera models"):
        from hw_mocks.scene import Scene, ring_layout
        SimRig(cameras=2, scene=Scene.default(), camera_models=ring_layout(3))
