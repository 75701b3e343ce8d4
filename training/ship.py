"""Copy a trained model out of a run directory into ``models/`` with a model card.

``python -m training.ship runs/ppo/random_reach_7 models/ppo_shared_random_reach [--which best]``
writes ``models/<name>.zip`` and ``models/<name>.json``: the exact training command
lines, seed, timesteps, wall time and throughput, the resolved hyperparameters and
package versions (all read from the run's ``config.yml``, ``command.txt`` and
``summary.json``), and the evaluation row of the shipped checkpoint from ``eval.csv``.
Nothing in the card is typed by hand.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import shutil
import zipfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import yaml

__all__ = ["main", "model_card", "ship"]


def _timesteps_of(model_zip: Path) -> int:
    """``num_timesteps`` stored in an SB3 zip (without loading torch)."""
    with zipfile.ZipFile(model_zip) as archive:
        return int(json.loads(archive.read("data"))["num_timesteps"])


def _eval_row(run_dir: Path, timesteps: int) -> dict[str, Any] | None:
    """The ``eval.csv`` row at ``timesteps`` (None if that checkpoint was not evaluated)."""
    path = run_dir / "eval.csv"
    if not path.exists():
        return None
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            if int(float(row["timesteps"])) == timesteps:
                values = {k: float(v) for k, v in row.items()}
                return {k: (None if math.isnan(v) else v) for k, v in values.items()}
    return None


def model_card(run_dir: Path, model_zip: Path) -> dict[str, Any]:
    """Everything known about how ``model_zip`` (a model of ``run_dir``) was made."""
    config = yaml.safe_load((run_dir / "config.yml").read_text())
    summary = json.loads((run_dir / "summary.json").read_text())
    timesteps = _timesteps_of(model_zip)
    return {
        "algo": config["algo"],
        "env": config["env"],
        "scenario": config["scenario"],
        "seed": config["seed"],
        "commands": (run_dir / "command.txt").read_text().splitlines(),
        "timesteps": timesteps,
        "timesteps_unit": "module-samples" if config["env"] == "shared" else "arm steps",
        "run_timesteps": summary["num_timesteps"],
        "wall_seconds": summary["wall_seconds"],
        "timesteps_per_second_last_session": summary["last_session_timesteps_per_second"],
        "eval_at_these_timesteps": _eval_row(run_dir, timesteps),
        "eval_seed": config["hyperparams"].get("eval_seed"),
        "hyperparams": config["hyperparams"],
        "versions": config["versions"],
        "machine_note": "trained on the project's shared 2-core CPU machine; wall time includes periodic evaluation",
    }


def ship(run_dir: Path, destination: Path, which: str = "final") -> tuple[Path, Path]:
    """Copy ``<which>_model.zip`` of ``run_dir`` to ``destination.zip`` and write ``destination.json``."""
    source = run_dir / f"{which}_model.zip"
    if not source.exists():
        raise SystemExit(f"no {source}")
    destination.parent.mkdir(parents=True, exist_ok=True)
    model_zip = destination.with_suffix(".zip")
    shutil.copyfile(source, model_zip)
    card = {"model": model_zip.name, "source": str(source), **model_card(run_dir, source)}
    card_path = destination.with_suffix(".json")
    card_path.write_text(json.dumps(card, indent=2) + "\n")
    return model_zip, card_path


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m training.ship", description=__doc__.splitlines()[0])
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("destination", type=Path, help="models/<name> (the .zip and .json are added)")
    parser.add_argument("--which", choices=("final", "best"), default="final")
    args = parser.parse_args(argv)
    for path in ship(args.run_dir, args.destination, args.which):
        print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
