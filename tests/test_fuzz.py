"""Property-based fuzzing of arm specs, scenario overrides, env arguments, reset options and actions.

Every invalid input must raise ValueError or TypeError whose message names the bad field; every valid
one must run. Examples are few and deadlines off, so CI stays fast.
"""

from __future__ import annotations

import math
from dataclasses import fields

import numpy as np
import pytest

pytest.importorskip("hypothesis")  # the dev extra

from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

import mdc_env  # noqa: E402
from mdc_env import SIMULATION_MODULE, ArmSpec, ModuleSpec, Sphere  # noqa: E402
from mdc_env.arm import MAX_LENGTH, MIN_LENGTH  # noqa: E402
from mdc_env.env import OBS  # noqa: E402
from mdc_env.infos import point, reward_terms
from mdc_env.scenarios import make_scenario  # noqa: E402

FAST = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
SLOW = settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])

VALID_POSITIVE = st.floats(min_value=1e-3, max_value=1e3, allow_nan=False, allow_infinity=False)
INVALID_NUMBER = st.one_of(
    st.just(0.0),
    st.floats(max_value=-1e-9, allow_nan=False, allow_infinity=True),
    st.just(math.nan),
    st.just(math.inf),
    st.booleans(),
    st.text(max_size=3),
    st.none(),
    st.just([1.0]),
)
NUMERIC_FIELDS = [f.name for f in fields(ModuleSpec) if f.name != "name"]


def _raises_naming(call, *names: str) -> None:
    with pytest.raises((ValueError, TypeError)) as info:
        call()
    message = str(info.value)
    assert any(name in message for name in names), f"{message!r} names none of {names}"


# -- arm specs -----------------------------------------------------------------------------------------------
@FAST
@given(data=st.data())
def test_module_spec_accepts_valid_fields_and_names_the_first_invalid_one(data):
    values, invalid = {}, []
    for name in NUMERIC_FIELDS:
        if data.draw(st.booleans(), label=f"{name} invalid"):
            values[name] = data.draw(INVALID_NUMBER, label=name)
            invalid.append(name)
        elif name == "joint_limit":
            values[name] = data.draw(st.floats(1e-3, math.pi), label=name)
        else:
            values[name] = data.draw(VALID_POSITIVE, label=name)
    if not invalid:
        spec = ModuleSpec(**values)
        assert all(getattr(spec, k) == pytest.approx(float(v)) for k, v in values.items())
        return
    # Validation runs field by field: the first invalid field in declaration order is the one reported.
    _raises_naming(lambda: ModuleSpec(**values), f"ModuleSpec.{invalid[0]}")


@FAST
@given(limit=st.floats(min_value=math.pi + 1e-9, max_value=100.0))
def test_module_spec_rejects_joint_limits_beyond_pi(limit):
    _raises_naming(lambda: SIMULATION_MODULE.with_changes(joint_limit=limit), "ModuleSpec.joint_limit")


@FAST
@given(
    position=st.one_of(
        st.lists(st.floats(-5, 5), min_size=0, max_size=5).filter(lambda v: len(v) != 3),
        st.tuples(st.just(math.nan), st.floats(-1, 1), st.floats(-1, 1)),
    )
)
def test_arm_spec_names_a_bad_base_position(position):
    _raises_naming(lambda: ArmSpec((SIMULATION_MODULE,), base_position=position), "ArmSpec.base_position")


@FAST
@given(quat=st.lists(st.floats(-2, 2), min_size=4, max_size=4).filter(lambda q: abs(np.linalg.norm(q) - 1) > 1e-3))
def test_arm_spec_names_a_non_unit_base_orientation(quat):
    _raises_naming(lambda: ArmSpec((SIMULATION_MODULE,), base_orientation=quat), "ArmSpec.base_orientation")


@FAST
@given(modules=st.one_of(st.just(()), st.lists(st.one_of(st.integers(), st.text(max_size=2)), min_size=1, max_size=3)))
def test_arm_spec_names_bad_module_lists(modules):
    _raises_naming(lambda: ArmSpec(tuple(modules)), "ArmSpec.modules")


# -- scenario overrides and env arguments ------------------------------------------------------------------------
BAD_OVERRIDES = {
    "num_modules": st.one_of(st.integers(max_value=0), st.floats(0.5, 9.5), st.booleans(), st.text(max_size=2)),
    "goal": st.one_of(
        st.lists(st.floats(-1, 1), max_size=5).filter(lambda v: len(v) != 3),
        st.just([math.nan, 0.0, 0.0]),
        st.just("abc"),
    ),
    "failures": st.one_of(
        st.just([(6, 1.0)]),
        st.just([(0, -1.0)]),
        st.just([(0, math.nan)]),
        st.just([(1.5, 0.0)]),
        st.just([(0,)]),
        st.just("0"),
    ),
    "max_cycles": st.one_of(st.integers(max_value=0), st.floats(0.5, 9.5), st.booleans()),
    "success_tolerance": st.one_of(st.just(0.0), st.floats(max_value=-1e-9), st.just(math.nan), st.booleans()),
    "obstacles": st.one_of(st.just(["bar"]), st.just([(0, 0, 0)]), st.just(Sphere((0, 0, 1))), st.just(3)),
    "modules": st.one_of(st.just([1, 2]), st.just([SIMULATION_MODULE, "x"])),
}


@FAST
@given(field=st.sampled_from(sorted(BAD_OVERRIDES)), data=st.data())
def test_invalid_scenario_override_raises_naming_the_field(field, data):
    value = data.draw(BAD_OVERRIDES[field], label=field)
    _raises_naming(lambda: make_scenario("paper_reach", **{field: value}), field)


BAD_ENV_ARGUMENTS = {
    "control_dt": st.one_of(st.just(0.0), st.just(-0.1), st.just(math.nan), st.just(True), st.just("0.1")),
    "physics_dt": st.one_of(st.just(0.0), st.just(-0.01), st.just(math.nan), st.just(math.inf), st.just(True)),
    "solver_iterations": st.one_of(st.integers(max_value=0), st.just(2.5), st.just(True), st.just("50")),
    "render_size": st.one_of(st.just((0, 10)), st.just((320,)), st.just(5), st.just(("a", 1)), st.just((1.5, 2))),
    "render_mode": st.text(max_size=4).filter(lambda s: s not in ("human", "rgb_array")),
    "terminate_on_success": st.one_of(st.just("no"), st.just(0), st.just(None)),
    "reward_weights": st.one_of(st.just({"speed": 1.0}), st.just({"progress": math.nan}), st.just([1.0])),
    "backend": st.one_of(st.just("bullet"), st.just(3)),
}


@FAST
@given(field=st.sampled_from(sorted(BAD_ENV_ARGUMENTS)), data=st.data())
def test_invalid_env_argument_raises_naming_the_field(field, data):
    value = data.draw(BAD_ENV_ARGUMENTS[field], label=field)
    _raises_naming(lambda: mdc_env.parallel_env(**{field: value}), field)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("physics_dt", 0.0),  # was ZeroDivisionError
        ("physics_dt", math.nan),  # was "cannot convert float NaN to integer"
        ("solver_iterations", 0),  # was accepted
        ("solver_iterations", "50"),  # was "invalid literal for int()"
        ("render_size", (0, 10)),  # was accepted
        ("render_size", 5),  # was "'int' object is not subscriptable"
        ("terminate_on_success", "no"),  # was accepted as True
        ("control_dt", True),  # was accepted as 1 s
        ("success_tolerance", True),  # was accepted as 1 m
    ],
)
def test_env_arguments_the_fuzzer_found_unchecked_are_rejected_by_name(field, value):
    _raises_naming(lambda: mdc_env.parallel_env(**{field: value}), field)


def _far_obstacle(draw_radius: float, reach: float) -> Sphere:
    # Outside the arm's reach, so any start pose is clear of it.
    return Sphere(center=(reach + 0.2 + draw_radius, 0.0, 0.0), radius=draw_radius)


@SLOW
@given(
    scenario=st.sampled_from(["random_reach", "random_obstacles", "paper_reach", "paper_link_failure"]),
    lengths=st.lists(st.floats(MIN_LENGTH, MAX_LENGTH), min_size=1, max_size=8),
    goal=st.one_of(st.none(), st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1))),
    max_cycles=st.integers(1, 6),
    tolerance=st.floats(1e-4, 0.5),
    radius=st.floats(0.01, 0.1),
    with_obstacle=st.booleans(),
    seed=st.integers(0, 2**31 - 1),
)
def test_every_valid_scenario_override_runs(
    make_env, scenario, lengths, goal, max_cycles, tolerance, radius, with_obstacle, seed
):
    modules = tuple(SIMULATION_MODULE.with_changes(length=length) for length in lengths)
    reach = sum(lengths)
    failures = [(len(lengths) - 1, 0.1 * (seed % 5))]
    obstacles = [_far_obstacle(radius, reach)] if with_obstacle else None
    env = make_env(
        scenario=scenario,
        modules=modules,
        goal=goal,
        obstacles=obstacles,
        failures=failures,
        max_cycles=max_cycles,
        success_tolerance=tolerance,
    )
    obs, _ = env.reset(seed=seed)
    for _ in range(max_cycles):
        obs, rewards, terms, truncs, _ = env.step({a: np.ones(2) for a in env.agents})
        assert all(np.all(np.isfinite(o)) for o in obs.values())
        if any(terms.values()) or any(truncs.values()):
            break
    assert not env.agents  # ended by success or by truncation at max_cycles


# -- reset options -----------------------------------------------------------------------------------------------
BAD_OPTIONS = {
    "joint_angles": st.one_of(
        st.just(np.zeros((5, 2))),
        st.just(np.zeros(12)),
        st.just(np.full((6, 2), np.nan)),
        st.floats(math.pi + 1e-6, 10).map(lambda a: np.full((6, 2), a)),
        st.just("straight"),
    ),
    "goal": BAD_OVERRIDES["goal"],
    "obstacles": BAD_OVERRIDES["obstacles"],
    "failures": BAD_OVERRIDES["failures"],
}


@FAST
@given(option=st.sampled_from(sorted(BAD_OPTIONS)), data=st.data())
def test_invalid_reset_option_raises_naming_the_option(make_env, option, data):
    env = make_env(scenario="random_reach")
    value = data.draw(BAD_OPTIONS[option], label=option)
    _raises_naming(lambda: env.reset(seed=0, options={option: value}), option)
    env.reset(seed=0)  # a rejected reset leaves the env usable


@SLOW
@given(
    angles=st.lists(st.floats(-math.pi, math.pi), min_size=12, max_size=12),
    goal=st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1)),
    failure_times=st.lists(st.floats(0.0, 1.0), max_size=6),
)
def test_every_valid_reset_option_runs(make_env, angles, goal, failure_times):
    env = make_env(scenario="random_reach", max_cycles=5)
    options = {
        "joint_angles": np.array(angles).reshape(6, 2),
        "goal": goal,
        "obstacles": [_far_obstacle(0.05, env.arm.reach)],
        "failures": [(i, t) for i, t in enumerate(failure_times)],
    }
    obs, infos = env.reset(seed=0, options=options)
    np.testing.assert_allclose(point(infos["module_0"], "goal"), goal)
    np.testing.assert_allclose([obs[a][OBS["joint_angles"]] for a in env.agents], options["joint_angles"], atol=1e-6)
    for _ in range(5):
        obs, *_ = env.step({a: -np.ones(2) for a in env.agents})
        assert all(np.all(np.isfinite(o)) for o in obs.values())


# -- actions -----------------------------------------------------------------------------------------------------
@FAST
@given(
    values=st.lists(st.floats(-1e6, 1e6), min_size=12, max_size=12),
    subset=st.lists(st.booleans(), min_size=6, max_size=6),
)
def test_any_finite_action_of_any_agent_subset_runs_and_is_clipped(make_env, values, subset):
    env = make_env(scenario="random_reach", max_cycles=50)
    env.reset(seed=1)
    rows = np.array(values).reshape(6, 2)
    actions = {a: rows[i] for i, a in enumerate(env.possible_agents) if subset[i]}
    obs, rewards, *_ = env.step(actions)
    terms = reward_terms(env.step({})[4]["module_0"])  # a missing agent commands zero
    assert terms["action"] == 0.0
    v = np.array([obs[a][OBS["joint_velocities"]] for a in env.possible_agents])
    assert np.all(np.abs(v) <= SIMULATION_MODULE.max_velocity + 1e-6)
    assert math.isfinite(rewards["module_0"])


BAD_ACTIONS = st.one_of(
    st.sampled_from([math.nan, math.inf, -math.inf]).map(lambda x: ("finite", np.array([0.0, x]))),
    st.integers(0, 5).filter(lambda k: k != 2).map(lambda k: ("shape", np.zeros(k))),
    st.just(("numeric", "up")),
    st.just(("numeric", {"x": 1})),
)


@FAST
@given(bad=BAD_ACTIONS, agent=st.sampled_from([f"module_{i}" for i in range(6)]))
def test_invalid_action_raises_naming_the_agent(make_env, bad, agent):
    env = make_env(scenario="random_reach", max_cycles=50)
    env.reset(seed=0)
    _, action = bad
    _raises_naming(lambda: env.step({agent: action}), agent)
    env.step({})  # the rejected action did not advance or break the env
    assert env.time == pytest.approx(env.control_dt)


@FAST
@given(agent=st.one_of(st.text(max_size=8).filter(lambda s: not s.startswith("module_")), st.integers(6, 100)))
def test_unknown_agent_is_named(make_env, agent):
    env = make_env(scenario="random_reach")
    env.reset(seed=0)
    name = agent if isinstance(agent, str) else f"module_{agent}"
    _raises_naming(lambda: env.step({name: np.zeros(2)}), "unknown agent")


@FAST
@given(bad=st.one_of(st.just([0.0] * 12), st.just(np.zeros(12)), st.none(), st.just("go")))
def test_actions_that_are_not_a_dict_raise_type_error_naming_actions(make_env, bad):
    env = make_env(scenario="random_reach")
    env.reset(seed=0)
    with pytest.raises(TypeError, match="actions must be a dict"):
        env.step(bad)


# -- failure schedules -------------------------------------------------------------------------------------------
SCHEDULES = st.one_of(
    st.just("every_at_zero"),
    st.just("every_mid"),
    st.lists(st.tuples(st.integers(0, 5), st.sampled_from([0.0, 0.3, 0.55, 1.0, 5.0])), max_size=8),
)


def _schedule(kind, n: int) -> list[tuple[int, float]]:
    if kind == "every_at_zero":
        return [(i, 0.0) for i in range(n)]
    if kind == "every_mid":
        return [(i, 0.5) for i in range(n)]
    return list(kind)


@SLOW
@given(kind=SCHEDULES, seed=st.integers(0, 1000))
def test_failure_schedules_lock_exactly_the_failed_modules_from_their_failure_time(make_env, kind, seed):
    failures = _schedule(kind, 6)
    env = make_env(scenario="random_reach", failures=failures, max_cycles=15, terminate_on_success=False)
    obs, infos = env.reset(seed=seed)
    first_failure = {}
    for index, time_s in failures:
        first_failure[index] = min(time_s, first_failure.get(index, math.inf))
    previous = np.array([obs[a][OBS["joint_angles"]] for a in env.possible_agents])
    reported_dead = np.array([obs[a][OBS["healthy"]][0] == 0 for a in env.possible_agents])
    for _ in range(15):
        obs, rewards, _, _, infos = env.step({a: np.ones(2) for a in env.agents})
        angles = np.array([obs[a][OBS["joint_angles"]] for a in env.possible_agents])
        # Modules that reported healthy = 0 before this step did not move during it.
        np.testing.assert_allclose(angles[reported_dead], previous[reported_dead], atol=1e-6)
        expected_dead = np.array([first_failure.get(i, math.inf) <= env.time + 1e-9 for i in range(6)])
        reported_dead = np.array([obs[a][OBS["healthy"]][0] == 0 for a in env.possible_agents])
        np.testing.assert_array_equal(reported_dead, expected_dead)
        assert infos["module_0"]["failed_modules"] == int(expected_dead.sum())
        assert all(infos[a]["healthy"] == (not expected_dead[i]) for i, a in enumerate(env.possible_agents))
        assert math.isfinite(rewards["module_0"])
        previous = angles
    if kind == "every_at_zero":
        np.testing.assert_allclose(angles, env.episode.joint_angles, atol=1e-6)  # the arm never moved


# -- options that size a buffer: refused in one line, in bounded time and memory ------------------------------
def _refused_quickly(kwargs: dict, *names: str) -> None:
    """``parallel_env(**kwargs)`` refuses in one line naming ``names``, in a child process capped at 1 GiB
    of address space beyond the interpreter's and 30 s (the measured failures: 23 GB, and no answer in 40 s)."""
    import subprocess
    import sys

    code = (
        "import resource, mdc_env\n"
        "soft, hard = resource.getrlimit(resource.RLIMIT_AS)\n"
        "import os\n"
        "used = int(open('/proc/self/statm').read().split()[0]) * os.sysconf('SC_PAGE_SIZE')\n"
        "resource.setrlimit(resource.RLIMIT_AS, (used + 2**30, hard))\n"
        f"mdc_env.parallel_env(scenario='random_reach', backend='kinematic', **{kwargs!r})\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=30)
    assert done.returncode != 0, "accepted"
    last = done.stderr.strip().splitlines()[-1]
    assert last.startswith("ValueError: "), done.stderr[-500:]
    assert all(name in last for name in names), last


@pytest.mark.parametrize(
    "kwargs, names",
    [
        ({"comms": {"latency_steps": 10**9}}, ("comms.latency_steps", "200 control steps")),
        ({"comms": {"latency_steps": 100_000}}, ("comms.latency_steps",)),
        ({"neighbour_hops": 1_000_000}, ("neighbour_hops", "39")),
        ({"num_modules": 100_000}, ("num_modules", "40")),
    ],
)
def test_options_that_size_a_buffer_beyond_the_episode_or_the_chain_are_refused(kwargs: dict, names) -> None:
    _refused_quickly(kwargs, *names)


@SLOW
@given(latency=st.integers(min_value=201, max_value=10**12))
def test_any_latency_longer_than_the_episode_is_refused(latency: int) -> None:
    _raises_naming(lambda: mdc_env.parallel_env(scenario="random_reach", comms={"latency_steps": latency}),
                   "comms.latency_steps")  # fmt: skip


def test_the_largest_accepted_latency_and_hops_reset_within_bounds() -> None:
    import resource
    import time

    started = time.perf_counter()
    env = mdc_env.parallel_env(
        scenario="random_reach", backend="kinematic", neighbour_hops=5, comms={"latency_steps": 200}
    )
    env.reset(seed=0)
    env.step({a: env.action_space(a).sample() for a in env.agents})
    env.close()
    assert time.perf_counter() - started < 30.0
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss < 4 * 2**20  # kB: under 4 GB


def test_the_batched_env_refuses_a_latency_longer_than_the_episode_too() -> None:
    from mdc_env.vector import BatchedArmEnv

    _raises_naming(
        lambda: BatchedArmEnv(2, scenario="random_reach", comms={"latency_steps": 201}), "comms.latency_steps"
    )
