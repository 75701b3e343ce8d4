"""The package layers: mdc_env imports neither stable-baselines3 nor torch, and its pure modules
load without PettingZoo or the PettingZoo env (docs/architecture.md)."""

from __future__ import annotations

import json
import pkgutil
import subprocess
import sys

import mdc_env

#: What the pure modules must not load: PettingZoo, the env built on it, and the training stack.
NOT_PURE = ("pettingzoo", "mdc_env.env", "mdc_env.gym_env", "stable_baselines3", "torch")
PURE_MODULES = (
    "mdc_env.core",
    "mdc_env.kinematics",
    "mdc_env.kernels",
    "mdc_env.actuators",
    "mdc_env.comms",
    "mdc_env.sensors",
    "mdc_env.messages",
    "mdc_env.scenarios",
    "mdc_env.stepping",
    "mdc_env.vector",
    "mdc_env.sim.kinematic",
)


def _loaded_after_importing(modules: list[str], watched: tuple[str, ...]) -> list[str]:
    """Which of ``watched`` a fresh interpreter holds after importing ``modules``."""
    code = (
        "import importlib, json, sys\n"
        f"for name in {modules!r}: importlib.import_module(name)\n"
        f"print(json.dumps([m for m in {watched!r} if m in sys.modules]))\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return json.loads(result.stdout.strip().splitlines()[-1])


def test_the_pure_modules_import_without_pettingzoo_or_the_env():
    assert _loaded_after_importing(list(PURE_MODULES), NOT_PURE) == []


def test_no_module_of_mdc_env_imports_stable_baselines3_or_torch():
    every = [info.name for info in pkgutil.walk_packages(mdc_env.__path__, "mdc_env.")]
    assert "mdc_env.env" in every and "mdc_env.vector" in every
    assert _loaded_after_importing(every, ("stable_baselines3", "torch")) == []


def test_the_package_still_registers_its_gymnasium_ids_and_serves_the_env_on_first_use():
    code = (
        "import gymnasium, mdc_env\n"
        "assert 'mdc_env/ModularArm-v0' in gymnasium.registry\n"
        "import sys; assert 'pettingzoo' not in sys.modules\n"
        "env = mdc_env.parallel_env(scenario='paper_reach', backend='kinematic')\n"
        "import mdc_env.env\n"
        "assert callable(mdc_env.env) and not isinstance(mdc_env.env, type(sys))\n"
        "print(type(env).__name__, type(mdc_env.env(scenario='paper_reach')).__name__)\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert result.stdout.split() == ["ModularArmEnv", "OrderEnforcingWrapper"]


def test_the_package_pickles_by_name_so_env_creators_that_use_it_pickle_too() -> None:
    """Ray's cloudpickle pickles an env creator defined in a script by value, with the ``mdc_env`` it
    refers to; the package's module subclass must pickle by name as any module does."""
    import pickle

    import mdc_env

    assert pickle.loads(pickle.dumps(mdc_env)) is mdc_env
    code = (
        "import pickle, cloudpickle, mdc_env\n"
        "def make_env(config):\n"
        "    return mdc_env.parallel_env(scenario='random_reach', backend='kinematic')\n"
        "restored = pickle.loads(cloudpickle.dumps(make_env))\n"
        "print(type(restored({})).__name__)\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip() == "ModularArmEnv"
