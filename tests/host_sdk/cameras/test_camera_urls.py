"""Opening cameras by URL, lazy backends, discovery and `mocap-rig devices`."""

import glob
import json
import subprocess
import sys

import pytest

from host_sdk.cameras import CameraError, open_camera
from host_sdk.cameras.discovery import find_uvc_cameras, uvc_candidates


@pytest.mark.parametrize("url", ["gige://10.0.0.5", "cam0", "/dev/video0"])
def test_unknown_scheme_names_the_installed_ones(url):
    with pytest.raises(CameraError) as exc:
        open_camera(url)
    msg = str(exc.value)
    # the built-in backends and the simulated rig's plugin, each found through its entry point
    assert msg == f"unknown camera URL {url!r}; installed camera schemes: oak://, sim://, uvc://"


def test_importing_the_sdk_loads_no_camera_library():
    code = ("import sys, host_sdk.cameras, host_sdk.cli.main; "
            "print(sorted(m for m in ('depthai', 'host_sdk.cameras.uvc', 'host_sdk.cameras.oak_camera') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


def test_uvc_probe_lists_only_indices_that_open():
    if sys.platform.startswith("linux"):
        assert uvc_candidates() == sorted(int(p[len("/dev/video"):]) for p in glob.glob("/dev/video*")
                                          if p[len("/dev/video"):].isdigit())
    assert find_uvc_cameras(indices=[57, 58]) == []  # no such devices: nothing listed, nothing raised


def test_devices_json_lists_boards_and_cameras():
    r = subprocess.run([sys.executable, "-m", "host_sdk.cli.main", "devices", "--json"], capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert isinstance(out["boards"], list) and isinstance(out["cameras"], list)
    for cam in out["cameras"]:
        assert set(cam) == {"url", "kind", "description", "hardware_sync"}
        assert cam["url"].startswith(cam["kind"] + "://") and cam["hardware_sync"] == (cam["kind"] == "oak")
    assert "Traceback" not in r.stderr
