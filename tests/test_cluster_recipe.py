"""docs/training.md's multi-node recipe is the one .ci/ray_cluster_smoke runs: every command of the recipe
(but ``ray stop``: the smoke stops the nodes by process id) is in the script with all of its words, the
addresses, port and counts aside."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: Words that differ on one machine: addresses, the port, CPU and worker counts.
PLACEHOLDER = re.compile(r"^(\$?HEAD_IP|THIS_MACHINE_IP|\$?HEAD_IP:(6379|\$port)|6379|\$port|\d+)$")


def _recipe() -> list[list[str]]:
    text = (ROOT / "docs" / "training.md").read_text()
    block = re.search(r"### A multi-node run\n.*?```bash\n(.*?)```", text, re.DOTALL)
    assert block, "docs/training.md has no multi-node recipe"
    lines = [line for line in block.group(1).splitlines() if line.strip() and not line.startswith("#")]
    return [shlex.split(line) for line in lines if line != "ray stop"]


def _script_commands() -> list[list[str]]:
    script = (ROOT / ".ci" / "ray_cluster_smoke").read_text().replace("\\\n", " ")
    script = script.replace('"$HEAD_IP:$port"', "HEAD_IP:6379").replace('"$HEAD_IP"', "HEAD_IP")
    script = script.replace('"$port"', "6379")
    commands = []
    for line in script.splitlines():
        try:
            commands.append(shlex.split(line, comments=True))
        except ValueError:  # a line of the script's Python
            continue
    return [words for words in commands if words]


def _essential(words: list[str]) -> set[str]:
    return {word for word in words if not PLACEHOLDER.match(word)}


def test_every_command_of_the_recipe_runs_in_the_cluster_smoke_with_all_its_words():
    commands = _script_commands()
    recipe = _recipe()
    assert len(recipe) == 4  # token, head, worker, training
    for step in recipe:
        assert any(_essential(step) <= _essential(words) for words in commands), (
            f"not in .ci/ray_cluster_smoke: {shlex.join(step)}"
        )
