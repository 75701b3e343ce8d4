"""Our parallel env's step against a bare PyBullet loop of the same arm (goal: ≤ 1.10×).

The bare loop is what a minimal hand-written env would do per control step, written
out here with raw pybullet calls on the same world (built by the same backend, so the
arm, obstacles, solver and time step are identical): one motor command for all
joints, ``k`` physics substeps, joint and link state reads, one closest-points query
per obstacle (the proximity sensors) and a contact query after every substep. It replays exactly the
joint velocities the env commanded, with the solver settings the env used at each step,
so both do the same physics. The env in addition
parses the action dict, applies the actuator limits, computes kinematics, proximity,
observations, reward and infos.

Run: ``python -m benchmarks.env_vs_bare`` (≈ 30 s). Prints µs per step of both, the
ratio and the env's Python overhead, for several substep counts.
"""

from __future__ import annotations

import argparse

import numpy as np
import pybullet

import mdc_env
from benchmarks._timing import interleaved, per_unit, print_machine
from mdc_env.sim.pybullet import _GLOBAL_CFM

SCENARIO = "paper_two_bars"


def _actions(steps: int) -> list[dict[str, np.ndarray]]:
    """A smooth deterministic command sequence (sinusoids per joint), the same for every case."""
    t = np.arange(steps)[:, None, None] * 0.1
    phase = np.arange(12).reshape(1, 6, 2)
    rates = 0.6 * np.sin(0.8 * t + phase)
    return [{f"module_{i}": rates[s, i] for i in range(6)} for s in range(steps)]


def _env(physics_dt: float):
    return mdc_env.parallel_env(scenario=SCENARIO, physics_dt=physics_dt, max_cycles=10**9, terminate_on_success=False)


def _commanded_velocities(physics_dt: float, actions) -> list[tuple[list[float], float]]:
    """Per step, the joint velocities the env's actuator model commanded for ``actions`` and the
    solver's constraint mixing (CFM) it stepped with: what the bare loop replays."""
    env = _env(physics_dt)
    env.reset(seed=0)
    out = []
    for act in actions:
        env.step(act)
        cfm = _GLOBAL_CFM if env._sim._regularized else 0.0  # PyBullet does not report it back
        out.append((env._sim.joint_state()[1].reshape(-1).tolist(), cfm))
    env.close()
    return out


def env_case(physics_dt: float, actions):
    env = _env(physics_dt)

    def run() -> float:
        env.reset(seed=0)
        step = env.step

        def work() -> int:
            for act in actions:
                step(act)
            return len(actions)

        return per_unit(work)

    return run


def bare_case(physics_dt: float, actions):
    env = _env(physics_dt)  # only to build the identical world; stepped by hand below
    env.reset(seed=0)
    sim = env._sim
    cid = sim._cid  # raw pybullet calls with the client id, as the env's hot path makes them
    arm_id, joints, torques = sim._arm_id, sim._joints, sim._torques
    links = list(range(2 * env.arm.num_modules))
    obstacles = sim._obstacle_ids
    sensor_range = float(env.arm.modules[0].sensor_range)
    substeps = sim.substeps
    velocities = _commanded_velocities(physics_dt, actions)
    start = env.episode.joint_angles

    def run() -> float:
        sim.set_joint_state(start, np.zeros_like(start))
        state = {"cfm": None}

        def work() -> int:
            for v, cfm in velocities:
                if cfm != state["cfm"]:  # the same solver settings as the env, changed when the env changed them
                    pybullet.setPhysicsEngineParameter(globalCFM=cfm, physicsClientId=cid)
                    state["cfm"] = cfm
                pybullet.setJointMotorControlArray(
                    arm_id, joints, pybullet.VELOCITY_CONTROL, targetVelocities=v, forces=torques, physicsClientId=cid
                )
                for _ in range(substeps):
                    pybullet.stepSimulation(physicsClientId=cid)
                    # The env collects contacts after every substep (a link can touch and leave within a step).
                    pybullet.getContactPoints(bodyA=arm_id, physicsClientId=cid)
                pybullet.getJointStates(arm_id, joints, physicsClientId=cid)
                pybullet.getLinkStates(arm_id, links, physicsClientId=cid)
                for body in obstacles:
                    pybullet.getClosestPoints(arm_id, body, sensor_range, physicsClientId=cid)
            return len(velocities)

        return per_unit(work)

    return run


def profile(actions, steps: int = 300) -> None:
    """Where an env step's time goes: cProfile over ``steps`` steps at the defaults, as shares of the step."""
    import cProfile
    import pstats

    env = _env(0.01)
    env.reset(seed=0)
    profiler = cProfile.Profile()
    profiler.enable()
    done = 0
    while done < steps:
        for act in actions:
            env.step(act)
        done += len(actions)
    profiler.disable()
    stats = pstats.Stats(profiler).stats  # {(file, line, name): (cc, nc, tt, ct, callers)}
    total = sum(tt for _, _, tt, _, _ in stats.values())
    calls = sum(nc for _, nc, _, _, _ in stats.values())

    def share(file_part: str, name: str) -> float:
        return sum(ct for (f, _, n), (_, _, _, ct, _) in stats.items() if file_part in f and n == name) / total

    parts = [
        ("physics (backend step: motor command + substeps)", "sim/pybullet.py", "step"),
        ("PyBullet joint state read", "sim/pybullet.py", "joint_state"),
        ("PyBullet contact read", "sim/pybullet.py", "contacts"),
        ("readings: kinematics, capsule distances, proximity (core.read)", "mdc_env/core.py", "read"),
        ("observations", "mdc_env/env.py", "_observations"),
        ("actuator limits", "mdc_env/actuators.py", "limit_velocity"),
        ("infos", "mdc_env/env.py", "_infos"),
        ("reward terms", "mdc_env/core.py", "reward_terms"),
        ("action parsing", "mdc_env/env.py", "_parse_actions"),
    ]
    print(f"\ncProfile of {done} env steps at the defaults: {calls / done:.0f} function calls per step")
    print("| part of env.step | share |")
    print("|---|---|")
    for label, file_part, name in parts:
        print(f"| {label} | {share(file_part, name) * 100:.0f} % |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=100, help="control steps per timed block")
    parser.add_argument("--rounds", type=int, default=7, help="interleaved timing rounds (median kept)")
    parser.add_argument("--profile", action="store_true", help="also print where an env step's time goes")
    args = parser.parse_args()
    print_machine()
    actions = _actions(args.steps)
    print(f"{SCENARIO}, 6 modules, 2 obstacles, control_dt 0.1 s; µs per control step, median of {args.rounds}")
    print("| physics_dt (s) | substeps | bare PyBullet loop | our env | ratio | env Python overhead |")
    print("|---|---|---|---|---|---|")
    for physics_dt in (0.01, 0.05, 0.1):
        figures = interleaved(
            {"bare": bare_case(physics_dt, actions), "env": env_case(physics_dt, actions)}, rounds=args.rounds
        )
        bare, ours = figures["bare"] * 1e6, figures["env"] * 1e6
        substeps = round(0.1 / physics_dt)
        print(f"| {physics_dt:g} | {substeps} | {bare:.0f} | {ours:.0f} | {ours / bare:.2f}× | {ours - bare:.0f} µs |")
    if args.profile:
        profile(actions)


if __name__ == "__main__":
    main()
