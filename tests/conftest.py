"""Shared test options: long runs are opt-in."""

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SHARED_DATA = ROOT.parent / "shared" / "data"


def pytest_addoption(parser):
    parser.addoption("--run-long", action="store_true", default=False,
                     help="also run long soaks and large fuzz runs (marker 'long')")


def pytest_collection_modifyitems(config, items):
    if config.getoption("--run-long") or os.environ.get("MOCAP_RIG_LONG") == "1":
        return
    skip = pytest.mark.skip(reason="long run: opt in with --run-long or MOCAP_RIG_LONG=1")
    for item in items:
        if item.get_closest_marker("long") is not None:  # not item.keywords: a parametrize id "long" is one too
            item.add_marker(skip)


@pytest.fixture
def shared_data() -> Path:
    """../shared/data (real recordings made by others); the test skips, saying why, when it is absent."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"reference data folder {SHARED_DATA} is absent (it lives beside the project, in shared/data)")
    return SHARED_DATA
