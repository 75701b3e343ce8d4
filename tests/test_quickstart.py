"""The README's quick start, run as a user would: the installed console scripts."""

import shutil
import subprocess
import sys
from pathlib import Path

import pytest


def _script(name: str) -> str:
    found = shutil.which(name, path=str(Path(sys.executable).parent)) or shutil.which(name)
    if found is None:
        pytest.fail(f"console script {name!r} is not installed; run pip install -e '.[dev]'")
    return found


def test_mdc_eval_without_arguments_prints_a_result_line_and_writes_a_picture(tmp_path):
    result = subprocess.run([_script("mdc-eval")], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    assert "mdc on paper_reach (seed 0): success=yes" in result.stdout
    picture = tmp_path / "mdc_paper_reach.png"
    assert picture.is_file() and picture.stat().st_size > 10_000
    assert "argv[0]" not in result.stdout  # PyBullet's C chatter is silenced


def test_mdc_train_is_installed():
    pytest.importorskip("stable_baselines3")  # mdc-train needs the train extra
    result = subprocess.run([_script("mdc-train"), "--help"], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0 and "--algo" in result.stdout
