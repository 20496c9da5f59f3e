"""tests/conftest.py: only tests marked `long` are skipped by default, not a test with a parametrize id "long"."""

import shutil
import subprocess
import sys
from pathlib import Path

CASES = '''
import pytest

@pytest.mark.parametrize("size", ["short", "long"])
def test_sizes(size):
    pass

@pytest.mark.long
def test_soak():
    pass
'''


def test_only_the_long_marker_skips(tmp_path):
    shutil.copy(Path(__file__).with_name("conftest.py"), tmp_path / "conftest.py")
    (tmp_path / "test_cases.py").write_text(CASES)
    r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-rs", "-p", "no:cacheprovider", str(tmp_path)],
                       capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "2 passed, 1 skipped" in r.stdout, r.stdout
    assert "test_soak" in r.stdout or "long run: opt in" in r.stdout, r.stdout
    r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "--run-long", str(tmp_path)],
                       capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert "3 passed" in r.stdout, r.stdout
