"""The GUI (render_mode="human") under a virtual X server, when one is installed."""

import shutil
import subprocess
import sys
import textwrap

import pytest

SCRIPT = textwrap.dedent(
    """
    import numpy as np
    from pettingzoo.test import render_test

    import mdc_env

    render_test(lambda render_mode=None: mdc_env.env(render_mode=render_mode, max_cycles=5))
    env = mdc_env.parallel_env(render_mode="human")
    env.reset(seed=0)
    for _ in range(3):
        env.step({})
    assert env.render() is None
    env.close()
    env.close()
    print("GUI OK")
    """
)


@pytest.mark.skipif(shutil.which("xvfb-run") is None, reason="xvfb-run is not installed (apt-get install xvfb)")
def test_human_render_mode_opens_the_gui_and_passes_pettingzoo_render_test():
    result = subprocess.run(
        ["xvfb-run", "-a", "-s", "-screen 0 800x600x24", sys.executable, "-c", SCRIPT],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 0, result.stderr[-2000:]
    assert "GUI OK" in result.stdout
