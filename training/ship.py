"""Copy a trained model out of a run directory into ``models/`` with a model card.

``python -m mdc_training.ship runs/ppo/random_reach_7 models/ppo_shared_random_reach [--which best]``
writes ``models/<name>.zip`` and ``models/<name>.json``: the exact training command
lines, seed, timesteps, wall time and throughput, the resolved hyperparameters and
package versions (all read from the run's ``config.yml``, ``command.txt`` and
``summary.json``), the evaluation row of the shipped checkpoint from ``eval.csv``, and the
``env_kwargs`` the policy needs to be evaluated (see :data:`POLICY_ENV_KEYS`).
Nothing in the card is typed by hand.

A seed group (the same configuration trained with several seeds, e.g. ``mdc-train --seeds 0-4``):

``python -m mdc_training.ship --group runs/ppo/blocking_bars_3 models/ppo_shared_avoid``

takes every run directory given (or every ``seed_*/`` run of a sweep directory) and writes
``models/ppo_shared_avoid/seed_<s>.zip`` with its card ``seed_<s>.json``, plus the group's
card ``group.json`` (:data:`GROUP_CARD`), which ``python -m mdc_training.report`` discovers.
Each seed's card adds a ``seed_group`` entry: the group's name, this model's seed, its own
final evaluation (the last ``eval.csv`` row) and the mean, min and max of every seed's.

No card names a folder of the machine that trained: every path in it (``source``, the paths in the
command lines and hyperparameters, e.g. ``--log-folder`` and ``--init-from``) is written relative to the
folder the training command ran in, taken as the parent of the run's log folder (``--log-folder``,
``runs`` by default, so from a checkout's root the paths are relative to the checkout).
``python -m mdc_training.ship --relative-paths models`` rewrites the cards of an older ship that
recorded absolute paths; it touches the ``.json`` cards only, never the weights.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import re
import shlex
import shutil
import zipfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import yaml

__all__ = [
    "GROUP_CARD",
    "POLICY_ENV_KEYS",
    "group_card",
    "main",
    "model_card",
    "policy_env_kwargs",
    "relative_card",
    "rewrite_cards",
    "ship",
    "ship_group",
]

#: The card of a seed group, in the group's folder.
GROUP_CARD = "group.json"
#: Env arguments that change what a policy observes: a model trained with them must be evaluated with
#: them. Others (reward weights, backend, episode length) shape training only, and evaluation sets its own.
POLICY_ENV_KEYS = ("neighbour_hops", "comms")
#: ``eval.csv`` columns summarized over a group's seeds (``success_without_contact`` is absent from older runs).
FINAL_EVAL_KEYS = ("success_rate", "success_without_contact")
#: Rollout state SB3 saves with a model (the last observation of every training slot: 0.9 MB for
#: 256 arms with neighbour messages) and never needs to act or to start a new run from it.
ROLLOUT_STATE = ("_last_obs", "_last_original_obs", "_last_episode_starts")


def _timesteps_of(model_zip: Path) -> int:
    """``num_timesteps`` stored in an SB3 zip (without loading torch), or an RLlib checkpoint's (its state file)."""
    if model_zip.is_dir():  # mdc-train --engine rllib: a checkpoint directory
        from mdc_training.rllib_engine import STATE_FILE

        return int(json.loads((model_zip / STATE_FILE).read_text())["timesteps"])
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


def _last_eval_row(run_dir: Path) -> dict[str, Any] | None:
    """The last ``eval.csv`` row (the evaluation at the end of training), or None without one."""
    path = run_dir / "eval.csv"
    if not path.exists():
        return None
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return None
    values = {k: float(v) if v not in ("", "None") else math.nan for k, v in rows[-1].items()}
    return {k: (None if math.isnan(v) else v) for k, v in values.items()}


def working_folder(run_dir: Path) -> Path:
    """The folder the training command of ``run_dir`` ran in: the parent of its log folder.

    A run is ``<log folder>/<algo>/<scenario>_<n>`` (:func:`mdc_training.train.new_run_dir`), a seed of a
    sweep ``<log folder>/<algo>/<scenario>_<n>/seed_<s>``.
    """
    run_dir = Path(os.path.abspath(run_dir))
    log_folder = run_dir.parents[2] if re.fullmatch(r"seed_\d+", run_dir.name) else run_dir.parents[1]
    return log_folder.parent


def _relative(path: str, base: Path) -> str:
    """``path`` relative to ``base`` if it is absolute (``..`` where it lies outside ``base``), else as it is."""
    return os.path.relpath(path, base) if os.path.isabs(path) else path


def _relative_word(word: str, base: Path) -> str:
    """A command-line word with its path made relative: ``/a/b``, ``--flag=/a/b`` or ``key=/a/b``."""
    key, sep, value = word.rpartition("=")
    if sep and os.path.isabs(value):
        return f"{key}={_relative(value, base)}"
    return _relative(word, base)


def _relative_command(command: str, base: Path) -> str:
    return shlex.join(_relative_word(word, base) for word in shlex.split(command))


def _relative_values(value: Any, base: Path) -> Any:
    """Hyperparameters (nested dicts and lists) with every absolute path string made relative to ``base``."""
    if isinstance(value, dict):
        return {k: _relative_values(v, base) for k, v in value.items()}
    if isinstance(value, list):
        return [_relative_values(v, base) for v in value]
    if isinstance(value, str) and os.path.isabs(value):
        return _relative(value, base)
    return value


def relative_card(card: dict[str, Any], base: Path) -> dict[str, Any]:
    """``card`` (a model's or a group's) with its paths relative to ``base``, the training command's folder."""
    out = dict(card)
    if isinstance(out.get("source"), str):
        out["source"] = _relative(out["source"], base)
    if isinstance(out.get("commands"), list):
        out["commands"] = [_relative_command(c, base) for c in out["commands"]]
    elif isinstance(out.get("commands"), dict):  # a group's: commands per seed
        out["commands"] = {k: [_relative_command(c, base) for c in v] for k, v in out["commands"].items()}
    if isinstance(out.get("models"), list):
        out["models"] = [relative_card(entry, base) for entry in out["models"]]
    if "hyperparams" in out:
        out["hyperparams"] = _relative_values(out["hyperparams"], base)
    return out


def _recorded_base(card: dict[str, Any]) -> Path | None:
    """The training command's folder of a card that recorded absolute paths: from its ``source`` (its own or
    its first model's), else from an absolute ``--log-folder`` in its commands; None if it records none."""
    source = card.get("source")
    if source is None and card.get("models"):
        source = card["models"][0].get("source")
    if isinstance(source, str) and os.path.isabs(source):
        return working_folder(Path(source).parent)
    commands = card.get("commands") or []
    for command in commands if isinstance(commands, list) else [c for cs in commands.values() for c in cs]:
        words = shlex.split(command)
        for flag, value in zip(words, words[1:], strict=False):
            if flag == "--log-folder" and os.path.isabs(value):
                return Path(value).parent
    return None


def rewrite_cards(folder: Path) -> list[Path]:
    """Rewrite every model card under ``folder`` that records absolute paths (see :func:`relative_card`).

    Cards are the ``.json`` files beside a model (``<name>.zip`` or an RLlib checkpoint folder ``<name>/``)
    and groups' ``group.json``; nothing else is opened for writing. Returns the cards rewritten.
    """
    rewritten = []
    for path in sorted(folder.rglob("*.json")):
        if not (path.name == GROUP_CARD or path.with_suffix(".zip").is_file() or path.with_suffix("").is_dir()):
            continue  # not a card (e.g. the files inside an RLlib checkpoint)
        card = json.loads(path.read_text())
        base = _recorded_base(card)
        if base is None:
            continue
        path.write_text(json.dumps(relative_card(card, base), indent=2) + "\n")
        rewritten.append(path)
    return rewritten


def policy_env_kwargs(config: dict[str, Any]) -> dict[str, Any]:
    """The training ``env_kwargs`` of :data:`POLICY_ENV_KEYS`: what the evaluation env must be given."""
    env_kwargs = config["hyperparams"].get("env_kwargs") or {}
    return {key: env_kwargs[key] for key in POLICY_ENV_KEYS if key in env_kwargs}


def copy_model(source: Path, destination: Path) -> None:
    """Copy the SB3 zip ``source`` to ``destination`` without its rollout state (:data:`ROLLOUT_STATE`).

    Every other archive member is copied unchanged, so weights, optimizer state and
    hyperparameters load exactly as from ``source``.
    """
    with zipfile.ZipFile(source) as archive, zipfile.ZipFile(destination, "w", zipfile.ZIP_DEFLATED) as out:
        for member in archive.infolist():
            payload = archive.read(member)
            if member.filename == "data":
                data = json.loads(payload)
                payload = json.dumps({k: v for k, v in data.items() if k not in ROLLOUT_STATE}, indent=4).encode()
            out.writestr(member, payload)


def model_card(run_dir: Path, model_zip: Path) -> dict[str, Any]:
    """Everything known about how ``model_zip`` (a model of ``run_dir``) was made."""
    config = yaml.safe_load((run_dir / "config.yml").read_text())
    summary = json.loads((run_dir / "summary.json").read_text())
    timesteps = _timesteps_of(model_zip)
    return {
        "engine": config.get("engine", "sb3"),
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
        "env_kwargs": policy_env_kwargs(config),
        "hyperparams": config["hyperparams"],
        "versions": config["versions"],
        "machine_note": "trained on the project's shared 2-core CPU machine; wall time includes periodic evaluation",
    }


def ship(run_dir: Path, destination: Path, which: str = "final") -> tuple[Path, Path]:
    """Copy ``<which>_model.zip`` of ``run_dir`` to ``destination.zip`` and write ``destination.json``.

    A run of ``mdc-train --engine rllib`` has a checkpoint directory ``<which>_model/`` instead: it is
    copied whole to the directory ``destination`` (``mdc-eval --policy destination`` loads it).
    """
    rllib = (run_dir / f"{which}_model").is_dir()
    source = run_dir / (f"{which}_model" if rllib else f"{which}_model.zip")
    if not source.exists():
        raise SystemExit(f"no {source}")
    destination.parent.mkdir(parents=True, exist_ok=True)
    if rllib:
        model_zip = destination
        shutil.rmtree(model_zip, ignore_errors=True)
        shutil.copytree(source, model_zip)
    else:
        model_zip = destination.with_suffix(".zip")
        copy_model(source, model_zip)
    card = {"model": model_zip.name, "source": str(source), **model_card(run_dir, source)}
    card = relative_card(card, working_folder(run_dir))
    card_path = destination.with_suffix(".json")
    card_path.write_text(json.dumps(card, indent=2) + "\n")
    return model_zip, card_path


def _run_dirs(sources: Sequence[Path]) -> list[Path]:
    """Run directories (with a ``config.yml``) of ``sources``: run directories, or sweep directories of ``seed_*/`` runs."""
    runs: list[Path] = []
    for source in sources:
        if (source / "config.yml").is_file():
            runs.append(source)
            continue
        seeds = sorted(p for p in source.glob("seed_*") if (p / "config.yml").is_file())
        if not seeds:
            raise SystemExit(
                f"mdc_training.ship: {source} is neither a run directory (config.yml) nor a sweep of seed_*/ runs"
            )
        runs += seeds
    return runs


def _spread(values: Sequence[float | None]) -> dict[str, float | None]:
    known = [v for v in values if v is not None]
    if not known:
        return {"mean": None, "min": None, "max": None}
    return {"mean": sum(known) / len(known), "min": min(known), "max": max(known)}


def group_card(name: str, cards: Sequence[dict[str, Any]], finals: Sequence[dict[str, Any] | None]) -> dict[str, Any]:
    """The card of seed group ``name`` from its models' cards and final evaluation rows (same order)."""
    env_kwargs = [card["env_kwargs"] for card in cards]
    if any(kw != env_kwargs[0] for kw in env_kwargs):
        raise SystemExit(f"mdc_training.ship: the runs of group {name} need different env_kwargs: {env_kwargs}")
    seeds = [card["seed"] for card in cards]
    if len(set(seeds)) != len(seeds):
        raise SystemExit(f"mdc_training.ship: group {name} has seed {seeds[0]} more than once: {seeds}")
    final_eval = [{key: (row or {}).get(key) for key in FINAL_EVAL_KEYS} for row in finals]
    return {
        "group": name,
        "seeds": seeds,
        "env_kwargs": env_kwargs[0],
        "models": [
            {"model": card["model"], "seed": card["seed"], "source": card["source"], "final_eval": final}
            for card, final in zip(cards, final_eval, strict=True)
        ],
        "final_eval_over_seeds": {key: _spread([f[key] for f in final_eval]) for key in FINAL_EVAL_KEYS},
        "commands": {str(card["seed"]): card["commands"] for card in cards},
    }


def ship_group(sources: Sequence[Path], destination: Path, which: str = "final") -> list[Path]:
    """Ship every run of ``sources`` into the folder ``destination`` as ``seed_<s>.zip``/``.json``, and its ``group.json``."""
    name = destination.name
    shipped = []
    for run_dir in _run_dirs(sources):
        source = run_dir / f"{which}_model.zip"
        if not source.exists():
            raise SystemExit(f"mdc_training.ship: no {source}")
        card = model_card(run_dir, source)
        card = {"model": f"seed_{card['seed']}.zip", "source": str(source), **card}
        shipped.append((run_dir, relative_card(card, working_folder(run_dir))))
    shipped.sort(key=lambda item: item[1]["seed"])  # seed order, not the folders' (seed_10 before seed_2)
    runs = [run_dir for run_dir, _ in shipped]
    cards = [card for _, card in shipped]
    group = group_card(name, cards, [_last_eval_row(run_dir) for run_dir in runs])
    destination.mkdir(parents=True, exist_ok=True)
    written = []
    for run_dir, card, entry in zip(runs, cards, group["models"], strict=True):
        model_zip = destination / card["model"]
        copy_model(run_dir / f"{which}_model.zip", model_zip)
        card["seed_group"] = {
            "group": name,
            "seed": card["seed"],
            "seeds": group["seeds"],
            "final_eval": entry["final_eval"],
            "final_eval_over_seeds": group["final_eval_over_seeds"],
        }
        card_path = model_zip.with_suffix(".json")
        card_path.write_text(json.dumps(card, indent=2) + "\n")
        written += [model_zip, card_path]
    group_path = destination / GROUP_CARD
    group_path.write_text(json.dumps(group, indent=2) + "\n")
    return [*written, group_path]


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m mdc_training.ship", description=__doc__.splitlines()[0])
    parser.add_argument(
        "paths",
        nargs="+",
        type=Path,
        metavar="RUN_DIR... DESTINATION",
        help="run directory (or, with --group, "
        "run or sweep directories) and models/<name> (the .zip and .json are added; with --group, a folder)",
    )
    parser.add_argument("--which", choices=("final", "best"), default="final")
    parser.add_argument("--group", action="store_true", help="ship a seed group into the folder DESTINATION")
    parser.add_argument(
        "--relative-paths",
        action="store_true",
        help="rewrite the cards under the folder given (e.g. models) that record absolute paths; the weights stay",
    )
    args = parser.parse_args(argv)
    if args.relative_paths:
        if len(args.paths) != 1 or args.group:
            parser.error("--relative-paths takes one folder of models and nothing else")
        for path in rewrite_cards(args.paths[0]):
            print(path)
        return 0
    if len(args.paths) < 2 or (not args.group and len(args.paths) != 2):
        parser.error(
            "give RUN_DIR DESTINATION (or, with --group, one or more run or sweep directories, then DESTINATION)"
        )
    sources, destination = args.paths[:-1], args.paths[-1]
    paths = ship_group(sources, destination, args.which) if args.group else ship(sources[0], destination, args.which)
    for path in paths:
        print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
