"""Importing the package and making an env print nothing: no PyBullet banner, real errors still shown."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _python(code: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120, check=False
    )


def test_making_and_resetting_an_env_prints_no_pybullet_banner():
    done = _python("import mdc_env; mdc_env.parallel_env().reset(seed=0)")
    assert done.returncode == 0, done.stderr
    assert "pybullet build time" not in done.stderr
    assert done.stderr == "" and done.stdout == ""


def test_what_else_c_code_writes_to_stderr_during_the_import_still_shows():
    code = (
        "import os\n"
        "from mdc_env.sim.pybullet import _without_banner\n"
        "with _without_banner():\n"
        "    os.write(2, b'pybullet build time: Jan 1 2025\\nreal trouble\\n')\n"
        "    os.write(1, b'out\\n')\n"
    )
    done = _python(code)
    assert done.returncode == 0
    assert done.stderr == "real trouble\n" and done.stdout == "out\n"


def test_an_error_raised_inside_the_filter_propagates_with_what_was_written():
    code = (
        "import os\n"
        "from mdc_env.sim.pybullet import _without_banner\n"
        "with _without_banner():\n"
        "    os.write(2, b'before the failure\\n')\n"
        "    raise ImportError('no such module')\n"
    )
    done = _python(code)
    assert done.returncode == 1
    assert done.stderr.startswith("before the failure\n") and "ImportError: no such module" in done.stderr
