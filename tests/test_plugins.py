"""A plugin installed out of tree (its own dist-info on sys.path) is found through its entry
points: its camera opens by URL, a rig file may name it, its command joins the CLI, with
no change to the SDK."""

from __future__ import annotations

import importlib
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from host_sdk.cameras import CameraError, open_camera
from host_sdk.capture.rig import open_rig
from host_sdk.cli.main import main
from host_sdk.io.rigfile import RigFile, RigFileError
from host_sdk.plugins import CAMERAS, COMMANDS, PluginError

PLUGIN = '''
"""A camera backend of another vendor, as a third party would ship it."""
import time

import numpy as np

from host_sdk.cameras import CameraInfo
from sync.types import Frame


class GradientCamera:
    def __init__(self, url):
        self.serial = url.split("://", 1)[1]
        self.info = CameraInfo(f"grad-{self.serial}", url, 8, 4, hardware_sync=False, model="Gradient 1")
        self.seq = 0
        self.running = False

    def configure(self, *, exposure_us=None, gain=None, external_trigger=True):
        self.exposure_us = exposure_us

    def start(self):
        self.running = True

    def stop(self):
        self.running = False

    def read(self, timeout):
        if not self.running:
            return None
        self.seq += 1
        image = np.full((4, 8), self.seq % 256, np.uint8)
        return Frame(self.info.name, self.seq, 1000 * self.seq, time.monotonic_ns(), image)

    def close(self):
        self.running = False


def open_camera(url, **kw):
    return GradientCamera(url)


def add_parser(sub):
    p = sub.add_parser("gradient", help="say which gradient cameras there are")
    p.set_defaults(func=lambda args: print("gradient://0 gradient://1") or 0)
'''


@pytest.fixture
def plugin_dir(tmp_path, monkeypatch):
    """mocap_gradient 0.1: a module and its dist-info, on sys.path (as `pip install --target` leaves them)."""
    (tmp_path / "mocap_gradient.py").write_text(textwrap.dedent(PLUGIN))
    info = tmp_path / "mocap_gradient-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: mocap-gradient\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[mocap_rig.cameras]\ngradient = mocap_gradient:open_camera\n\n"
                                           "[mocap_rig.commands]\ngradient = mocap_gradient:add_parser\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    importlib.invalidate_caches()
    yield tmp_path
    sys.modules.pop("mocap_gradient", None)


def test_a_camera_is_opened_by_url_from_an_out_of_tree_plugin(plugin_dir):
    assert "gradient" in CAMERAS.names() and "gradient" not in CAMERAS.registered
    cam = open_camera("gradient://A17")
    cam.start()
    frames = [cam.read(0.1) for _ in range(3)]
    cam.close()
    assert type(cam).__module__ == "mocap_gradient" and cam.info.name == "grad-A17"
    assert [f.seq for f in frames] == [1, 2, 3] and np.all(frames[2].image == 3)


def test_without_the_plugin_the_scheme_is_unknown_and_the_error_lists_the_installed_ones():
    with pytest.raises(CameraError, match=r"unknown camera URL 'gradient://A17'; installed camera schemes: "
                                          r"oak://, sim://, uvc://$"):
        open_camera("gradient://A17")


def test_a_rig_file_takes_any_installed_camera_scheme(plugin_dir, tmp_path):
    data = {"version": 1, "board": {"url": "sim://"}, "cameras": [{"name": "left", "url": "gradient://A17"}]}
    (tmp_path / "rig.toml").write_text('version = 1\n[board]\nurl = "sim://"\n[[cameras]]\nname = "left"\n'
                                       'url = "gradient://A17"\n')
    with open_rig(tmp_path / "rig.toml") as rig:
        assert rig.camera_names == ["left"] and rig.cameras[0].info.model == "Gradient 1"
    data["cameras"][0]["url"] = "flir://1"
    with pytest.raises(RigFileError, match=r"cameras\[0\]\.url: 'flir://1' is not a URL of an installed camera "
                                           r"URL scheme; use gradient://..., oak://..., sim://..., uvc://..."):
        RigFile.from_dict(data)


def test_a_command_group_joins_the_cli(plugin_dir, capsys):
    assert main(["gradient"]) == 0
    assert capsys.readouterr().out == "gradient://0 gradient://1\n"


def test_the_installed_cli_runs_the_plugins_command(plugin_dir):
    env = dict(os.environ, PYTHONPATH=str(plugin_dir))
    r = subprocess.run([sys.executable, "-m", "host_sdk.cli.main", "gradient"], capture_output=True, text=True,
                       env=env, timeout=120)
    assert (r.returncode, r.stdout, r.stderr) == (0, "gradient://0 gradient://1\n", "")


def test_a_plugin_that_cannot_load_is_named(plugin_dir):
    (plugin_dir / "mocap_gradient-0.1.dist-info" / "entry_points.txt").write_text(
        "[mocap_rig.cameras]\nbroken = mocap_gradient:no_such_function\n")
    with pytest.raises(PluginError, match=r"camera URL scheme 'broken' \(mocap_gradient:no_such_function, from "
                                          r"mocap-gradient\) cannot be loaded: .*reinstall mocap-gradient"):
        open_camera("broken://1")
    assert "broken" in CAMERAS.names() and "gradient" not in COMMANDS.names()
