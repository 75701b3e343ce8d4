"""Models saved with the earlier ±inf observation spaces still load with an env, and predict the same."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
from gymnasium import spaces  # noqa: E402
from stable_baselines3 import PPO  # noqa: E402

from mdc_baselines.legacy_spaces import contains_space, space_overrides  # noqa: E402
from mdc_training.bridge import make_vec_env  # noqa: E402

SHIPPED = Path(__file__).resolve().parents[1] / "models" / "ppo_shared_random_reach.zip"


def test_a_shipped_model_saved_with_unbounded_spaces_attaches_to_the_bounded_env_and_predicts_the_same():
    venv = make_vec_env(num_arms=2, scenario="random_reach", seed=0)
    with pytest.raises(ValueError, match="Observation spaces do not match"):
        PPO.load(SHIPPED, env=venv, device="cpu")  # what SB3 alone says
    overrides = space_overrides(SHIPPED, venv.observation_space)
    assert overrides == {"observation_space": venv.observation_space}
    attached = PPO.load(SHIPPED, env=venv, device="cpu", custom_objects=overrides)
    plain = PPO.load(SHIPPED, device="cpu")
    assert np.isinf(plain.observation_space.high).any()  # saved before the bounds were finite
    observations = venv.reset()
    np.testing.assert_array_equal(
        attached.predict(observations, deterministic=True)[0], plain.predict(observations, deterministic=True)[0]
    )


def test_a_space_that_does_not_contain_the_envs_is_left_for_sb3_to_reject(tmp_path):
    venv = make_vec_env(num_arms=1, scenario="random_reach", seed=0)
    model = PPO("MlpPolicy", venv, n_steps=8, batch_size=8, device="cpu")
    model.observation_space = spaces.Box(-1.0, 1.0, venv.observation_space.shape, np.float32)  # narrower
    model.save(tmp_path / "narrow.zip")
    assert space_overrides(tmp_path / "narrow.zip", venv.observation_space) == {}
    model.observation_space = venv.observation_space
    model.save(tmp_path / "current.zip")
    assert space_overrides(tmp_path / "current.zip", venv.observation_space) == {}  # nothing to replace


def test_contains_space_compares_shape_dtype_and_every_bound():
    box = spaces.Box(-1.0, 1.0, (3,), np.float32)
    assert contains_space(spaces.Box(-np.inf, np.inf, (3,), np.float32), box)
    assert not contains_space(spaces.Box(-np.inf, np.inf, (4,), np.float32), box)
    assert not contains_space(spaces.Box(-np.inf, np.inf, (3,), np.float64), box)
    assert not contains_space(spaces.Box(-np.inf, 0.5, (3,), np.float32), box)
    unbounded = spaces.Dict({"a": spaces.Box(-np.inf, np.inf, (3,), np.float32)})
    assert contains_space(unbounded, spaces.Dict({"a": box}))
    assert not contains_space(unbounded, spaces.Dict({"b": box}))
