"""Sphinx configuration: the rig-integration guide, then the API reference built from the docstrings.

The API pages are written at build time from each package's public surface (its ``__all__``),
so that a name added to or removed from a package shows up here without editing a page.
Build (as .ci/run does): ``python -m sphinx -W --keep-going -b html docs OUT``.
"""

from __future__ import annotations

import importlib
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

project = "mocap-rig"
author = "the mocap-rig authors"
extensions = ["sphinx.ext.autodoc", "sphinx.ext.intersphinx"]
root_doc = "index"
exclude_patterns = ["_build"]
html_theme = "alabaster"

# The docstrings write `name` for code, as Markdown does: show it as code, not as a cross-reference.
default_role = "literal"
# Every cross-reference must resolve (-n): a renamed function named in the guide fails the build.
nitpicky = True
# Signatures without annotations: those are for type checkers and would each need a target here.
autodoc_typehints = "none"
autodoc_default_options = {"members": True, "member-order": "bysource"}
autodoc_member_order = "bysource"
intersphinx_mapping = {}

# (package, one line about it): the public surfaces an integrator imports from.
PACKAGES = [
    ("host_sdk.board", "the trigger board client: open by URL, configure, strobe, ping"),
    ("host_sdk.cameras", "the camera interface, opening cameras by URL, a buffered base for backends"),
    ("host_sdk.capture", "the capture loop: strobes and frames in, framesets and a take out"),
    ("host_sdk.capture.rig", "opening a whole rig: a rig file or a rig plugin's spec"),
    ("host_sdk.vision", "marker detection: blobs, search windows, the tracked detector"),
    ("host_sdk.track", "2D Kalman tracks per camera"),
    ("host_sdk.geometry", "camera models, calibration, triangulation"),
    ("host_sdk.io", "takes, rig and calibration files, marker files (C3D, TRC, CSV), BVH"),
    ("host_sdk.recon", "3D reconstruction: correspondence, triangulation, tracks, labels, gaps"),
    ("host_sdk.animation", "skeletons and motion"),
    ("host_sdk.markers", "Markers3D, what reconstruction hands on"),
    ("host_sdk.demo", "the whole rig on simulated hardware"),
    ("host_sdk.errors", "the root of every error a user can fix"),
    ("host_sdk.plugins", "entry-point registries: boards, cameras, rigs, commands"),
    ("host_sdk.sync_capture", "the sync-test run: a capture that keeps every decision"),
    ("sync.types", "the types that cross package lines: Strobe, Frame, Detections, FrameSet"),
]


def _write_api_pages(app) -> None:
    out = Path(app.srcdir) / "api"
    out.mkdir(exist_ok=True)
    entries = []
    for name, about in PACKAGES:
        importlib.import_module(name)
        title = f"``{name}``: {about}"
        text = f"{title}\n{'=' * len(title)}\n\n.. automodule:: {name}\n"
        page = out / f"{name}.rst"
        if not page.exists() or page.read_text() != text:  # unchanged pages keep Sphinx's cache
            page.write_text(text)
        entries.append(f"   api/{name}")
    index = "API reference\n=============\n\n.. toctree::\n   :maxdepth: 1\n\n" + "\n".join(entries) + "\n"
    path = Path(app.srcdir) / "api.rst"
    if not path.exists() or path.read_text() != index:
        path.write_text(index)


def setup(app) -> None:
    app.connect("builder-inited", _write_api_pages)
