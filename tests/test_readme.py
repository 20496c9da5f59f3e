"""Every Python block of README.md runs as written, so an example cannot rot.

Each block runs in a fresh namespace in a temporary folder, on the simulated rig (the README
writes its examples against it, with the hardware line beside them). The files a block reads
are made first the way the README says to make them:

- ``world.toml``: ``mocap-rig sim intrinsics --rig sim:cameras=4 --poses --out world.toml``
  (the simulated rig's true cameras, what ``calibrate wand`` + ``calibrate ground`` find);
- ``rig.toml`` of the backend example is written by the block itself;
- ``walk.bvh`` and ``trial.c3d``: the reference recordings (CMU 131_01, Qualisys) from
  ``../shared/data``; the block is skipped, saying so, where that folder is absent.

After a block has run, what it computed is checked against the truth it stands for.
"""

from __future__ import annotations

import ast
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from host_sdk.cli.main import main as mocap_rig
from host_sdk.plugins import CAMERAS

ROOT = Path(__file__).resolve().parent.parent
BLOCKS = re.findall(r"```python\n(.*?)```", (ROOT / "README.md").read_text(encoding="utf-8"), re.S)


def block_id(src: str) -> str:
    first = next(line for line in src.splitlines() if line.startswith(("from host_sdk", "import")))
    return f"{BLOCKS.index(src)}:{first.split(' import ')[0].split()[-1]}"


def prepare(src: str, folder: Path, request) -> None:
    if "world.toml" in src:
        assert mocap_rig(["sim", "intrinsics", "--rig", "sim:cameras=4", "--poses", "--out",
                          str(folder / "world.toml")]) == 0
    shared = {"walk.bvh": "bvh/cmu_131_01_walk.bvh", "trial.c3d": "c3d/ezc3d_Qualisys.c3d"}
    for name, where in shared.items():
        if f'"{name}"' in src:
            shutil.copy(request.getfixturevalue("shared_data") / where, folder / name)


def check(src: str, ns: dict) -> None:
    """What the block computed, against what it stands for."""
    if "cap.stats()" in src:
        stats = ns["stats"]
        # The newcomer's capture: every frameset complete, no deadline given by hand.
        assert stats["framesets"] == stats["complete_framesets"] > 0, stats
        assert stats["timing"] == "ok"
        if "framesets(seconds=5)" in src and "rate=120" in src:
            assert stats["framesets"] == 600  # round(5 s x 120 Hz): one frameset per strobe
    if "points" in ns and "markers" in ns:
        X, Y = ns["markers"].xyz[0], ns["points"]
        seen = np.isfinite(X).all(axis=1)
        assert seen.sum() >= 20  # the walking body's markers were reconstructed
        np.testing.assert_allclose(Y[seen], X[seen], atol=1e-6)
        assert ns["markers"].labels[:3] and ns["summary"].labelled_fraction > 0.5
    if "pong" in ns:
        assert ns["strobe"].seq == 239  # every strobe of count=240 came, in order
    if "complete" in ns:
        assert ns["complete"] == 120  # the backend's frames: one per strobe, every frameset complete
    if "received" in ns:  # the stream's example: one frame through qtm-rt, mm, NaN kept
        got = [(m.x, m.y, m.z) for m in ns["received"]]
        np.testing.assert_allclose(got[0], (100.0, 200.0, 1500.0), rtol=1e-6)
        assert np.isnan(got[1]).all()
    if "trial" in ns:
        assert ns["trial"].xyz.shape[1:] == (55, 3)  # the Qualisys recording's published 55 markers


@pytest.mark.parametrize("src", BLOCKS, ids=[block_id(b) for b in BLOCKS])
def test_readme_block_runs(src, tmp_path, monkeypatch, request):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(CAMERAS, "registered", dict(CAMERAS.registered))  # a block's register_scheme ends with it
    prepare(src, tmp_path, request)
    ns: dict = {"__name__": "__readme__"}
    exec(compile(src, "README.md", "exec"), ns)
    check(src, ns)


def test_every_block_is_run_and_a_broken_import_fails():
    assert len(BLOCKS) >= 4 and any("open_rig(" in b and "Capture(" in b for b in BLOCKS)
    for src in BLOCKS:
        imports = [n for n in ast.parse(src).body if isinstance(n, (ast.Import, ast.ImportFrom))]
        exec(compile(ast.Module(imports, []), "README.md", "exec"), {})
        at = src.index("from host_sdk")
        broken = src[:at] + src[at:].replace(" import ", " import NoSuchName, ", 1)
        with pytest.raises(ImportError):
            exec(compile(broken, "README.md", "exec"), {})


def test_the_readme_links_only_to_files_in_the_repository():
    links = re.findall(r"\]\(([^)\s]+)\)", (ROOT / "README.md").read_text(encoding="utf-8"))
    assert links  # the premise: it links the firmware's README and the protocol
    for link in links:
        target = link.split("#")[0]
        assert "://" not in link and not link.startswith("/"), f"README links outside the repository: {link}"
        path = (ROOT / target).resolve()
        assert path.is_relative_to(ROOT) and path.exists(), f"README links {link}, which is not in the repository"
