"""docs/environment.md's headless run of PettingZoo's and Gymnasium's checkers, as a user would run it: no display."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

ENVIRONMENT_DOC = Path(__file__).resolve().parents[1] / "docs" / "environment.md"


def _checkers_block() -> str:
    match = re.search(r"<!-- checkers -->\n```python\n(.*?)```", ENVIRONMENT_DOC.read_text(), re.DOTALL)
    assert match, "docs/environment.md has no checkers block"
    return match.group(1)


def test_the_documented_checkers_pass_without_a_display_and_without_a_warning(tmp_path):
    environment = {key: value for key, value in os.environ.items() if key not in ("DISPLAY", "WAYLAND_DISPLAY")}
    result = subprocess.run(
        [sys.executable, "-W", "always", "-c", _checkers_block()],
        cwd=tmp_path,
        env=environment,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    assert "Passed API test" in result.stdout  # both PettingZoo API tests ran to their end
    output = result.stdout + result.stderr
    # Not one warning, from the checkers or the env: none of them would be the user's to act on.
    assert "warn" not in output.lower(), [line for line in output.splitlines() if "warn" in line.lower()]
