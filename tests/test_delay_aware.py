"""The delay-aware MDC (``MDCConfig(delay_aware=...)``, mdc_baselines.delay): the paper's MDC wherever the
information is fresh, steadier than MDC where it is late, and its options refused in one line when wrong."""

from __future__ import annotations

import numpy as np
import pytest

from mdc_baselines.chain import ChainConfig
from mdc_baselines.delay import MAX_HISTORY_STEPS, DelayAwareConfig, ModuleDelayState, slowed_chain
from mdc_baselines.evaluate import aggregate, make_env, run_episode
from mdc_baselines.mdc import AVOIDANCE_MODES, MDCConfig, MDCController, joint_goal
from mdc_env.core import OBS, OBS_DIM
from mdc_env.kinematics import module_rotation


def _actions_of_episode(config: MDCConfig, env_kwargs: dict, seed: int = 3, steps: int = 40) -> list[np.ndarray]:
    env = make_env("random_obstacles", {"backend": "kinematic", "control_dt": 0.05, **env_kwargs})
    controller = MDCController(config)
    observations, _ = env.reset(seed=seed)
    controller.reset(env, seed)
    out = []
    for _ in range(steps):
        actions = controller.act(observations)
        out.append(np.concatenate([actions[a] for a in sorted(actions)]))
        observations, *_ = env.step(actions)
        if not env.agents:
            break
    env.close()
    return out


@pytest.mark.parametrize("avoidance", AVOIDANCE_MODES)
@pytest.mark.parametrize("comms", [None, {"latency_steps": 0}, {"latency_steps": 0, "dropout": 0.0}])
def test_delay_aware_is_bitwise_mdc_with_fresh_information(avoidance: str, comms) -> None:
    hops = {"neighbour_hops": 2} if avoidance == "chain" else {}
    kwargs = {**hops, **({"comms": comms} if comms else {})}
    plain = _actions_of_episode(MDCConfig(avoidance=avoidance), kwargs)
    aware = _actions_of_episode(MDCConfig(avoidance=avoidance, delay_aware=True), kwargs)
    assert len(plain) == len(aware)
    for a, b in zip(plain, aware, strict=True):
        assert a.tobytes() == b.tobytes()


def test_delay_aware_with_broadcast_is_bitwise_mdc_with_fresh_information() -> None:
    kwargs = {"comms": {"latency_steps": 0}}
    with pytest.warns(UserWarning, match="relays its own avoidance messages"):  # the broadcast is instant
        plain = _actions_of_episode(MDCConfig(broadcast=True), kwargs)
        aware = _actions_of_episode(MDCConfig(broadcast=True, delay_aware=True), kwargs)
    assert all(a.tobytes() == b.tobytes() for a, b in zip(plain, aware, strict=True))


def test_delay_aware_changes_the_actions_under_latency() -> None:
    kwargs = {"comms": {"latency_steps": 2}}
    plain = _actions_of_episode(MDCConfig(), kwargs)
    aware = _actions_of_episode(MDCConfig(delay_aware=True), kwargs)
    assert any(a.tobytes() != b.tobytes() for a, b in zip(plain, aware, strict=True))


def _success(config: MDCConfig, latency: int, seeds: range) -> float:
    env = make_env("random_reach", {"backend": "kinematic", "comms": {"latency_steps": latency}})
    try:
        return aggregate([run_episode(env, MDCController(config), s) for s in seeds])["success_rate"]
    finally:
        env.close()


def test_delay_aware_mdc_reaches_where_mdc_swings_at_one_step_per_hop() -> None:
    seeds = range(7000, 7012)
    assert _success(MDCConfig(), 1, seeds) <= 0.25
    assert _success(MDCConfig(delay_aware=True), 1, seeds) >= 0.75


def test_own_motion_prediction_turns_the_stale_goal_by_the_modules_own_rotation() -> None:
    state = ModuleDelayState(DelayAwareConfig(predict_own_motion=True, damping=0.0))
    obs = np.zeros(OBS_DIM)
    obs[OBS["ee_position"]] = (0.0, 0.0, 0.1)
    obs[OBS["goal_position"]] = (0.05, 0.02, 0.2)
    then = np.array([0.0, 0.0])
    now = np.array([0.3, -0.2])
    obs[OBS["joint_angles"]] = then
    state.correct(obs, 0.0, 0.1, joint_goal)
    moved = obs.copy()
    moved[OBS["joint_angles"]] = now
    fixed, scale = state.correct(moved, 0.1, 0.1, joint_goal)  # information one step old: from `then`
    expected = module_rotation(now).T @ module_rotation(then) @ obs[OBS["goal_position"]]
    np.testing.assert_allclose(fixed[OBS["goal_position"]], expected)
    np.testing.assert_array_equal(fixed[OBS["ee_position"]], obs[OBS["ee_position"]])  # carried by the module
    assert scale == 1.0


def test_damping_slows_a_module_whose_late_information_changes_fast() -> None:
    state = ModuleDelayState(DelayAwareConfig(own_speed_weight=0.0))
    obs = np.zeros(OBS_DIM)
    obs[OBS["ee_position"]] = (0.0, 0.0, 0.1)
    scales = []
    for step in range(4):
        obs[OBS["goal_position"]] = (0.05 * step, 0.0, 0.2)  # the goal it is sent swings fast
        scales.append(state.correct(obs.copy(), 0.3, 0.1, joint_goal)[1])
    assert scales[0] == 1.0  # one message: no rate yet, and a still module
    assert all(0.0 < s < 0.5 for s in scales[1:])


def test_joint_history_is_bounded() -> None:
    state = ModuleDelayState(DelayAwareConfig(predict_own_motion=True))  # the history serves the prediction
    obs = np.zeros(OBS_DIM)
    obs[OBS["ee_position"]] = (0.0, 0.0, 0.1)
    obs[OBS["goal_position"]] = (0.0, 0.1, 0.1)
    for _ in range(MAX_HISTORY_STEPS + 50):
        state.correct(obs, 1e6, 0.1, joint_goal)  # a latency beyond the history: the oldest angles stand in
    assert len(state._angles) == MAX_HISTORY_STEPS


def test_slowed_chain_scales_the_chain_speed_caps() -> None:
    chain = ChainConfig()
    assert slowed_chain(chain, 1.0) is chain
    slow = slowed_chain(chain, 0.5)
    assert slow.link_speed == pytest.approx(chain.link_speed / 2)
    assert slow.cruise_speed == pytest.approx(chain.cruise_speed / 2)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"damping": -1.0}, "damping"),
        ({"damping": float("nan")}, "damping"),
        ({"own_speed_weight": -0.5}, "own_speed_weight"),
        ({"predict_own_motion": "yes"}, "predict_own_motion"),
    ],
)
def test_bad_delay_aware_fields_are_named_in_one_line(kwargs: dict, field: str) -> None:
    with pytest.raises((TypeError, ValueError), match=f"DelayAwareConfig.{field}") as err:
        DelayAwareConfig(**kwargs)
    assert "\n" not in str(err.value)


def test_mdc_config_takes_true_for_the_defaults_and_refuses_other_values() -> None:
    assert MDCConfig(delay_aware=True).delay_aware == DelayAwareConfig()
    assert MDCConfig(delay_aware=False).delay_aware is None
    with pytest.raises(TypeError, match="MDCConfig.delay_aware"):
        MDCConfig(delay_aware="on")


def test_predict_refuses_the_delay_aware_law() -> None:
    with pytest.raises(ValueError, match="act\\(observations\\)"):
        MDCController(delay_aware=True).predict(np.zeros(OBS_DIM))


def test_mdc_eval_delay_aware_combines_with_avoidance_and_broadcast(capsys) -> None:
    from mdc_baselines.evaluate import evaluate_command

    argv = ["--delay-aware", "--avoidance", "repel", "--broadcast", "--scenario", "random_reach"]
    argv += ["--episodes", "2", "--env-kwargs", "backend=kinematic", 'comms={"latency_steps": 1}']
    with pytest.warns(UserWarning, match="relays its own avoidance messages"):  # the broadcast is instant
        results = evaluate_command(argv, out=lambda line: None)
    assert [r.policy for r in results] == ["mdc[broadcast=True, delay_aware]"] * 2


def test_mdc_eval_refuses_delay_aware_for_a_policy_that_is_not_mdc(capsys) -> None:
    from mdc_baselines.evaluate import main

    with pytest.raises(SystemExit) as raised:
        main(["--policy", "dls", "--delay-aware"])
    assert raised.value.code == 2
    error = capsys.readouterr().err.strip().splitlines()[-1]
    assert error == "mdc-eval: error: --delay-aware is an MDC option; it does nothing with --policy dls"


def test_the_comparison_report_runs_the_delay_aware_law_on_request(tmp_path) -> None:
    from mdc_training import report

    family = next(f for f in report.default_families(2) if f.key == "random_reach")
    result = report.build_report(
        tmp_path, [], [family], "kinematic", log=lambda _: None, extra_controllers=[report.MDC_DELAY_AWARE]
    )
    rows = result["families"][0]["rows"]
    # On the ideal link the law is MDC, episode by episode.
    assert rows["MDC delay-aware"]["success_rate"] == rows["MDC"]["success_rate"]
    assert rows["MDC delay-aware"]["median_time_to_goal_s"] == rows["MDC"]["median_time_to_goal_s"]
