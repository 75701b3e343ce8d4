"""Evaluate any policy on any scenario: per-episode metrics, tables, JSON/CSV, figures and video.

``mdc-eval`` with no arguments runs MDC on ``paper_reach`` (one episode, seed 0), prints a
result line and writes ``mdc_paper_reach.png``. Episode ``k`` of a run uses reset seed
``seed + k``, so two policies run with the same ``--seed`` face identical episodes.

    mdc-eval --policy mdc --scenario random_reach --episodes 100 --json out.json
    mdc-eval --policy dls --scenario blocking_bars --episodes 100 --csv dls.csv
    mdc-eval --policy model.zip --scenario random_reach --episodes 10      # a saved SB3 model
    mdc-eval --plots figs --video run.gif                                   # figures and a GIF
    mdc-eval reproduce --out docs/results                                   # the paper and the benchmark

Policies: ``mdc`` (options ``--avoidance``, ``--broadcast``, ``--tau-ee`` …), ``random``,
``zero``, ``dls`` (centralized), or a path to a stable-baselines3 ``.zip``. A model whose
observation space is one module's 18-entry observation is run as a shared decentralized
policy (every module's own observation fed to it); one whose observation is the global
``state()`` is run centrally.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import zipfile
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from baselines.mdc import AVOIDANCE_MODES, MDCConfig, MDCController
from baselines.plotting import Trajectory, plot_angles, plot_end_effector, plot_path, plot_summary, write_video
from baselines.reference import DLSController, RandomPolicy, ZeroPolicy
from mdc_env.env import OBS_DIM, ModularArmEnv
from mdc_env.scenarios import SCENARIOS
from mdc_env.sim import BACKENDS

__all__ = [
    "EpisodeResult",
    "SB3Policy",
    "aggregate",
    "format_table",
    "load_sb3_model",
    "main",
    "make_policy",
    "run_episode",
    "run_episodes",
]

POLICY_NAMES = ("mdc", "random", "zero", "dls")


# -- policies ------------------------------------------------------------------------------------
class SB3Policy:
    """A saved stable-baselines3 model behind the common ``reset``/``act``/``predict`` interface.

    Decentralized (observation space of shape ``(18,)``, or ``(22,)`` for a model trained on
    :func:`training.features.with_error_features`): all modules' observations are stacked
    and fed to the one shared policy in a single batched ``predict``. Centralized
    (observation of the global ``state()``): one ``(2N,)`` action split across modules.
    """

    def __init__(self, model: Any, name: str = "sb3") -> None:
        self.model = model
        self.name = name
        self._env: ModularArmEnv | None = None
        shape = tuple(model.observation_space.shape)
        self._features = _feature_fn(shape)
        self.decentralized = shape == (OBS_DIM,) or self._features is not None

    def reset(self, env: Any = None, seed: int | None = None) -> None:
        self._env = getattr(env, "parallel", env)
        if not self.decentralized and self._env is not None:
            expected = self._env.state_space.shape
            if tuple(self.model.observation_space.shape) != tuple(expected):
                raise ValueError(
                    f"model observation shape {self.model.observation_space.shape} is neither one module's "
                    f"({OBS_DIM},) nor this arm's global state {expected}"
                )

    def predict(self, observation: np.ndarray, state: Any = None, episode_start: Any = None, deterministic=True):
        return self.model.predict(observation, state=state, episode_start=episode_start, deterministic=deterministic)

    def act(self, observations: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        agents = list(observations)
        if self.decentralized:
            batch = np.stack([np.asarray(observations[a], dtype=np.float32) for a in agents])
            if self._features is not None:
                batch = self._features(batch)
            actions, _ = self.model.predict(batch, deterministic=True)
            return {a: np.asarray(actions[k], dtype=np.float32).reshape(2) for k, a in enumerate(agents)}
        if self._env is None:
            raise RuntimeError("a centralized SB3 policy needs reset(env) before act()")
        action, _ = self.model.predict(self._env.state(), deterministic=True)
        rows = np.asarray(action, dtype=np.float32).reshape(-1, 2)
        order = self._env.possible_agents
        return {a: rows[order.index(a)] for a in agents}


def _feature_fn(shape: tuple[int, ...]) -> Callable[[np.ndarray], np.ndarray] | None:
    """For a model trained on ``training.features.with_error_features`` observations, that function."""
    try:
        from training.features import ERROR_FEATURE_DIM, with_error_features
    except ImportError:
        return None
    return with_error_features if shape == (OBS_DIM + ERROR_FEATURE_DIM,) else None


def _algorithm_from_zip(path: Path) -> str | None:
    """The SB3 algorithm module named by a saved model's policy class (``"sac"``, ``"td3"`` …), if any."""
    try:
        with zipfile.ZipFile(path) as archive:
            data = json.loads(archive.read("data"))
    except (OSError, KeyError, ValueError, zipfile.BadZipFile):
        return None
    module = str(data.get("policy_class", {}).get("__module__", ""))
    parts = module.split(".")
    return parts[1] if len(parts) > 2 and parts[0] == "stable_baselines3" and parts[1] != "common" else None


def load_sb3_model(path: str | Path) -> Any:
    """Load a saved SB3 model (PPO, A2C, SAC, TD3, DDPG) on the CPU, picking the class from the file."""
    try:
        import stable_baselines3 as sb3
    except ImportError as err:  # pragma: no cover - depends on the install
        raise SystemExit("loading a saved model needs stable-baselines3: pip install -e '.[train]'") from err
    path = Path(path)
    if not path.exists():
        raise SystemExit(f"no such model file: {path}")
    classes = {"ppo": sb3.PPO, "a2c": sb3.A2C, "sac": sb3.SAC, "td3": sb3.TD3, "ddpg": sb3.DDPG}
    named = _algorithm_from_zip(path)
    order = [classes[named]] if named in classes else [sb3.PPO, sb3.A2C, sb3.SAC, sb3.TD3]
    errors = []
    for cls in order:
        try:
            return cls.load(path, device="cpu")
        except Exception as err:  # noqa: BLE001 - SB3 raises many types for a class mismatch
            errors.append(f"{cls.__name__}: {err}")
    raise SystemExit(f"could not load {path} as an SB3 model:\n  " + "\n  ".join(errors))


def make_policy(name: str, mdc_config: MDCConfig | None = None) -> Any:
    """``mdc``/``random``/``zero``/``dls`` or a path to an SB3 ``.zip``."""
    if name == "mdc":
        return MDCController(mdc_config)
    if name == "random":
        return RandomPolicy()
    if name == "zero":
        return ZeroPolicy()
    if name == "dls":
        return DLSController()
    if name.endswith(".zip") or Path(name).exists():
        return SB3Policy(load_sb3_model(name), name=Path(name).stem)
    raise SystemExit(f"--policy must be one of {POLICY_NAMES} or a path to a saved SB3 model (.zip), got {name!r}")


# -- episodes -------------------------------------------------------------------------------------
@dataclass
class EpisodeResult:
    """Metrics of one episode (lengths in mm, times in s).

    ``time_to_goal_s`` is ``None`` when the goal was not reached; ``min_clearance_mm`` (arm
    surface to the nearest obstacle surface over the episode) is ``None`` without obstacles;
    ``peak_speed_mm_s`` is the end effector's largest displacement in one step over the step time;
    ``goal_reach_fraction`` is the goal's distance from the arm's base over the arm's reach;
    ``contacts`` sums the arm-obstacle contacts of every step and ``contact_steps`` counts
    steps with any; ``saturations`` sums joints at their range limit over steps;
    ``failed_modules`` is the count at the end.
    """

    scenario: str
    policy: str
    seed: int
    success: bool
    time_to_goal_s: float | None
    final_distance_mm: float
    path_length_mm: float
    peak_speed_mm_s: float
    goal_reach_fraction: float
    min_clearance_mm: float | None
    contacts: int
    contact_steps: int
    saturations: int
    failed_modules: int
    steps: int
    episode_return: float
    trajectory: Trajectory | None = field(default=None, repr=False)

    def row(self) -> dict[str, Any]:
        """The metrics as a flat dict (no trajectory), for JSON and CSV."""
        data = asdict(self)
        data.pop("trajectory")
        return data


def run_episode(
    env: ModularArmEnv,
    policy: Any,
    seed: int,
    *,
    label: str | None = None,
    record: bool = False,
    frames: list[np.ndarray] | None = None,
    frame_every: int = 1,
) -> EpisodeResult:
    """Run one episode from ``env.reset(seed=seed)``; ``frames`` (if a list) collects ``rgb_array`` pictures."""
    observations, infos = env.reset(seed=seed)
    policy.reset(env, seed)
    agent = env.possible_agents[0]
    n = env.arm.num_modules
    info = infos[agent]
    ee = [np.asarray(info["end_effector"], dtype=float)]
    angles = [env.state()[: 2 * n].reshape(n, 2).astype(float)]
    times = [0.0]
    clearance = float(info["min_clearance"])
    contacts = contact_steps = saturations = steps = 0
    total = 0.0
    time_to_goal = 0.0 if info["is_success"] else None
    if frames is not None:
        frames.append(env.render())
    while env.agents:
        observations, rewards, _, _, infos = env.step(policy.act(observations))
        info = infos[agent]
        steps += 1
        total += float(rewards[agent])
        contacts += int(info["collisions"])
        contact_steps += int(info["collisions"] > 0)
        saturations += int(info["saturated_joints"])
        clearance = min(clearance, float(info["min_clearance"]))
        ee.append(np.asarray(info["end_effector"], dtype=float))
        if record:
            angles.append(env.state()[: 2 * n].reshape(n, 2).astype(float))
            times.append(float(info["time"]))
        if time_to_goal is None and info["is_success"]:
            time_to_goal = float(info["time"])
        if frames is not None and steps % frame_every == 0:
            frames.append(env.render())
    path = np.asarray(ee)
    step_lengths = np.linalg.norm(np.diff(path, axis=0), axis=1)
    name = label or getattr(policy, "name", type(policy).__name__)
    trajectory = None
    if record:
        trajectory = Trajectory(
            times=np.asarray(times),
            angles=np.asarray(angles),
            end_effector=path,
            goal=np.asarray(info["goal"], dtype=float),
            arm=env.arm,
            obstacles=tuple(env.episode.obstacles),
            title=f"{name} on {env.scenario.name} (seed {seed})",
        )
    return EpisodeResult(
        scenario=env.scenario.name,
        policy=name,
        seed=int(seed),
        success=time_to_goal is not None,
        time_to_goal_s=time_to_goal,
        final_distance_mm=float(info["distance"]) * 1000.0,
        path_length_mm=float(np.sum(step_lengths)) * 1000.0,
        peak_speed_mm_s=float(np.max(step_lengths, initial=0.0)) * 1000.0 / env.control_dt,
        goal_reach_fraction=float(np.linalg.norm(np.asarray(info["goal"]) - env.arm.base_position)) / env.arm.reach,
        min_clearance_mm=clearance * 1000.0 if math.isfinite(clearance) else None,
        contacts=contacts,
        contact_steps=contact_steps,
        saturations=saturations,
        failed_modules=int(info["failed_modules"]),
        steps=steps,
        episode_return=total,
        trajectory=trajectory,
    )


def run_episodes(
    policy: Any,
    scenario: str,
    episodes: int,
    seed: int = 0,
    *,
    label: str | None = None,
    record_first: bool = False,
    progress: bool = False,
    env_kwargs: Mapping[str, Any] | None = None,
) -> list[EpisodeResult]:
    """``episodes`` episodes with seeds ``seed, seed + 1, …`` on one env; the first one recorded if asked."""
    from tqdm import tqdm

    env = ModularArmEnv(scenario, **dict(env_kwargs or {}))
    try:
        seeds = range(seed, seed + episodes)
        bar = tqdm(seeds, desc=f"{label or policy.name} on {scenario}", disable=not progress, leave=False)
        return [run_episode(env, policy, s, label=label, record=record_first and k == 0) for k, s in enumerate(bar)]
    finally:
        env.close()


# -- summaries -------------------------------------------------------------------------------------
_NUMERIC = (
    "time_to_goal_s",
    "final_distance_mm",
    "path_length_mm",
    "peak_speed_mm_s",
    "min_clearance_mm",
    "contacts",
    "saturations",
)


def _mean_std(values: Sequence[float]) -> tuple[float | None, float | None]:
    if not values:
        return None, None
    arr = np.asarray(values, dtype=float)
    return float(arr.mean()), float(arr.std())


def aggregate(results: Sequence[EpisodeResult]) -> dict[str, Any]:
    """Success rates and mean ± std of every metric (``time_to_goal_s`` over successful episodes only)."""
    n = len(results)
    summary: dict[str, Any] = {
        "episodes": n,
        "success_rate": sum(r.success for r in results) / n if n else None,
        "collision_free_success_rate": sum(r.success and r.contacts == 0 for r in results) / n if n else None,
        "collision_episode_rate": sum(r.contacts > 0 for r in results) / n if n else None,
    }
    for key in _NUMERIC:
        values = [getattr(r, key) for r in results if getattr(r, key) is not None]
        summary[f"{key}_mean"], summary[f"{key}_std"] = _mean_std(values)
    return summary


def _pm(mean: float | None, std: float | None, digits: int = 1) -> str:
    return "—" if mean is None else f"{mean:.{digits}f} ± {std:.{digits}f}"


def _pct(value: float | None) -> str:
    return "—" if value is None else f"{100 * value:.0f} %"


TABLE_COLUMNS = (
    ("policy", "policy"),
    ("scenario", "scenario"),
    ("episodes", "episodes"),
    ("success", "success"),
    ("clean", "success w/o contact"),
    ("collided", "episodes with contact"),
    ("time", "time to goal (s)"),
    ("distance", "final distance (mm)"),
    ("path", "EE path (mm)"),
    ("speed", "peak EE speed (mm/s)"),
    ("clearance", "min clearance (mm)"),
)


def table_row(label: str, scenario: str, summary: Mapping[str, Any]) -> dict[str, str]:
    """One row of the results table as strings, keyed like :data:`TABLE_COLUMNS`."""
    return {
        "policy": label,
        "scenario": scenario,
        "episodes": str(summary["episodes"]),
        "success": _pct(summary["success_rate"]),
        "clean": _pct(summary["collision_free_success_rate"]),
        "collided": _pct(summary["collision_episode_rate"]),
        "time": _pm(summary["time_to_goal_s_mean"], summary["time_to_goal_s_std"]),
        "distance": _pm(summary["final_distance_mm_mean"], summary["final_distance_mm_std"]),
        "path": _pm(summary["path_length_mm_mean"], summary["path_length_mm_std"], 0),
        "speed": _pm(summary["peak_speed_mm_s_mean"], summary["peak_speed_mm_s_std"], 0),
        "clearance": _pm(summary["min_clearance_mm_mean"], summary["min_clearance_mm_std"]),
    }


def format_table(rows: Sequence[Mapping[str, str]], markdown: bool = False) -> str:
    """Rows from :func:`table_row` as an aligned console table, or a Markdown table."""
    keys = [k for k, _ in TABLE_COLUMNS]
    heads = [h for _, h in TABLE_COLUMNS]
    if markdown:
        lines = ["| " + " | ".join(heads) + " |", "|" + "---|" * len(heads)]
        lines += ["| " + " | ".join(row[k] for k in keys) + " |" for row in rows]
        return "\n".join(lines)
    widths = [max(len(h), *(len(row[k]) for row in rows)) for k, h in zip(keys, heads, strict=False)]
    lines = ["  ".join(h.ljust(w) for h, w in zip(heads, widths, strict=False))]
    lines.append("  ".join("-" * w for w in widths))
    lines += ["  ".join(row[k].ljust(w) for k, w in zip(keys, widths, strict=False)) for row in rows]
    return "\n".join(lines)


def result_line(result: EpisodeResult) -> str:
    """One episode in one line: success, time to goal (s), final distance (mm), and the rest."""
    reached = f"reached the goal in {result.time_to_goal_s:.1f} s" if result.success else "did not reach the goal"
    clearance = "" if result.min_clearance_mm is None else f", min clearance {result.min_clearance_mm:.1f} mm"
    return (
        f"{result.policy} on {result.scenario} (seed {result.seed}): success={'yes' if result.success else 'no'}, "
        f"{reached}, final distance {result.final_distance_mm:.1f} mm, path {result.path_length_mm:.0f} mm"
        f"{clearance}, contacts {result.contacts}, failed modules {result.failed_modules}"
    )


def _json_ready(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_ready(v) for v in value]
    return value


def write_json(path: str | Path, meta: Mapping[str, Any], results: Sequence[EpisodeResult]) -> Path:
    """``{"meta": …, "summary": …, "episodes": [per-episode rows]}``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    data = {"meta": dict(meta), "summary": aggregate(results), "episodes": [r.row() for r in results]}
    path.write_text(json.dumps(_json_ready(data), indent=2) + "\n")
    return path


def write_csv(path: str | Path, results: Sequence[EpisodeResult]) -> Path:
    """One row per episode (empty cells for ``None``)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    rows = [r.row() for r in results]
    with path.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    return path


def write_figures(traj: Trajectory, directory: str | Path, stem: str) -> list[Path]:
    """The three paper-style figures and the summary picture of one trajectory, as PNGs in ``directory``."""
    directory = Path(directory)
    return [
        plot_summary(traj, directory / f"{stem}.png"),
        plot_path(traj, directory / f"{stem}_path.png"),
        plot_angles(traj, directory / f"{stem}_angles.png"),
        plot_end_effector(traj, directory / f"{stem}_end_effector.png"),
    ]


def record_video(
    policy: Any, scenario: str, seed: int, path: str | Path, frame_every: int = 1, env_kwargs: Mapping | None = None
) -> tuple[Path, int]:
    """Run one episode with ``render_mode="rgb_array"`` and write its frames; returns the path and frame count."""
    env = ModularArmEnv(scenario, render_mode="rgb_array", **dict(env_kwargs or {}))
    frames: list[np.ndarray] = []
    try:
        run_episode(env, policy, seed, frames=frames, frame_every=frame_every)
    finally:
        env.close()
    fps = env.metadata["render_fps"] / frame_every
    return write_video(frames, path, fps=fps), len(frames)


# -- command line ----------------------------------------------------------------------------------
def _add_mdc_options(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("MDC options")
    defaults = MDCConfig()
    group.add_argument("--avoidance", choices=AVOIDANCE_MODES, default=defaults.avoidance)
    group.add_argument("--broadcast", action="store_true", help="relay avoidance to base-side modules")
    group.add_argument("--broadcast-depth", type=int, default=defaults.broadcast_depth, help="hops a request travels")
    group.add_argument("--tau-ee", type=float, default=defaults.tau_end_effector, help="end-effector τ (s)")
    group.add_argument("--tau-growth", type=float, default=defaults.tau_growth, help="τ factor per hop to the base")


def _mdc_config(args: argparse.Namespace) -> MDCConfig:
    return MDCConfig(
        tau_end_effector=args.tau_ee,
        tau_growth=args.tau_growth,
        avoidance=args.avoidance,
        broadcast=args.broadcast,
        broadcast_depth=args.broadcast_depth,
    )


def mdc_label(config: MDCConfig) -> str:
    """A short name of an MDC variant, e.g. ``mdc`` or ``mdc[avoidance=off]``."""
    default = MDCConfig()
    changed = [
        f"{k}={v}"
        for k, v in asdict(config).items()
        if v != getattr(default, k) and not (k.startswith("broadcast_") and not config.broadcast)
    ]
    return "mdc" + (f"[{', '.join(changed)}]" if changed else "")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="mdc-eval",
        description="Evaluate a policy on a modular-arm scenario (no arguments: MDC on paper_reach). "
        "'mdc-eval reproduce --out DIR' reproduces the paper and the benchmark.",
    )
    parser.add_argument("--policy", default="mdc", help=f"one of {POLICY_NAMES} or a saved SB3 model .zip")
    parser.add_argument("--scenario", default="paper_reach", choices=SCENARIOS)
    parser.add_argument("--episodes", type=int, default=1)
    parser.add_argument("--seed", type=int, default=0, help="episode k uses reset seed seed + k")
    parser.add_argument("--max-cycles", type=int, default=None, help="override the scenario's episode length")
    parser.add_argument("--backend", choices=BACKENDS, default="pybullet", help="physics backend of the env")
    parser.add_argument("--json", type=Path, help="per-episode rows and the summary as JSON")
    parser.add_argument("--csv", type=Path, help="per-episode rows as CSV")
    parser.add_argument("--plots", "--out", dest="plots", type=Path, help="directory for the figures (first episode)")
    parser.add_argument("--picture", type=Path, help="summary picture path (default: <policy>_<scenario>.png)")
    parser.add_argument("--no-picture", action="store_true", help="write no picture for a single-episode run")
    parser.add_argument("--video", type=Path, help="GIF (or MP4 with imageio-ffmpeg) of the first episode")
    parser.add_argument("--frame-every", type=int, default=1, help="keep every k-th frame in the video")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    _add_mdc_options(parser)
    return parser


def evaluate_command(argv: Sequence[str] | None = None, out: Callable[[str], None] = print) -> list[EpisodeResult]:
    """The ``mdc-eval`` run command; returns the episode results."""
    args = build_parser().parse_args(argv)
    if args.episodes < 1:
        raise SystemExit("--episodes must be at least 1")
    config = _mdc_config(args)
    policy = make_policy(args.policy, config)
    label = mdc_label(config) if args.policy == "mdc" else getattr(policy, "name", args.policy)
    env_kwargs: dict[str, Any] = {"backend": args.backend}
    if args.max_cycles:
        env_kwargs["max_cycles"] = args.max_cycles
    want_picture = args.plots is not None or (args.episodes == 1 and not args.no_picture) or args.picture
    results = run_episodes(
        policy,
        args.scenario,
        args.episodes,
        args.seed,
        label=label,
        record_first=bool(want_picture),
        progress=not args.no_progress and args.episodes > 1,
        env_kwargs=env_kwargs,
    )
    if args.episodes <= 10:
        for result in results:
            out(result_line(result))
    if args.episodes > 1:
        out(format_table([table_row(label, args.scenario, aggregate(results))]))
    stem = f"{args.policy if args.policy in POLICY_NAMES else policy.name}_{args.scenario}"
    traj = results[0].trajectory
    if traj is not None:
        if args.plots is not None:
            for path in write_figures(traj, args.plots, stem):
                out(f"wrote {path}")
        if args.picture is not None or args.plots is None:
            picture = args.picture or Path(f"{stem}.png")
            out(f"wrote {plot_summary(traj, picture)}")
    if args.video is not None:
        path, count = record_video(policy, args.scenario, args.seed, args.video, args.frame_every, env_kwargs)
        out(f"wrote {path} ({count} frames)")
    meta = {"command": "mdc-eval " + " ".join(argv if argv is not None else sys.argv[1:]), "policy": label}
    meta.update(scenario=args.scenario, episodes=args.episodes, seed=args.seed, backend=args.backend)
    if args.json is not None:
        out(f"wrote {write_json(args.json, meta, results)}")
    if args.csv is not None:
        out(f"wrote {write_csv(args.csv, results)}")
    return results


def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point: ``mdc-eval [options]`` or ``mdc-eval reproduce [options]``."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "reproduce":
        from baselines.reproduce import reproduce_command

        reproduce_command(argv[1:])
    else:
        evaluate_command(argv)
    return 0


if __name__ == "__main__":
    sys.exit(main())
